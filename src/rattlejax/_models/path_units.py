"""The unit of every settable parameter path of the built-in model types, as ``rattlejax studies --paths`` lists
them (the models' docstrings are the source: :class:`rattlejax.GearRattle1DOF`, :class:`rattlejax.Driveline3DOF`
and its :class:`rattlejax.DrivelineParameters`, :class:`rattlejax.DualStageClutch`, :class:`rattlejax.EngineTorque`,
:class:`rattlejax.SatoStiffness`, :class:`rattlejax.PitchDeviations`)."""

from __future__ import annotations

#: Eq. 7 is dimensionless: lengths in static deflections x_st, forces in the nominal load P_N
GEAR1DOF = {
    "zeta": "1 (damping ratio)", "eta": "x_st (backlash)", "nu": "1 (z1 Omega_e / omega_n)",
    "mean_force": "P_N (B0)", "stiffness.eps_alpha": "1 (contact ratio)",
    "stiffness.width": "mesh periods (kink rounding)", "pitch.width": "mesh periods (jump rounding)",
    "backlash_width": "x_st (kink rounding)",
}

#: the drivelines are in SI units; angles in rad, so speeds in rad/s (rpm x 2 pi / 60)
DRIVELINE = {
    "inertia1": "kg m^2", "inertia2": "kg m^2", "inertia3": "kg m^2", "inertia4": "kg m^2",
    "shaft_stiffness": "N m/rad", "shaft_damping": "N m s/rad",
    "clutch.k1": "N m/rad", "clutch.k2": "N m/rad", "clutch.psi_lim": "rad", "clutch.hysteresis": "N m (H_c)",
    "clutch.c1": "N m s/rad", "clutch.c2": "N m s/rad", "clutch.angle_width": "rad (stage rounding)",
    "clutch.rate_width": "rad/s (friction-sign rounding)", "pair_stiffness": "N/m", "mesh_damping": "N s/m",
    "backlash": "m", "base_radius3": "m", "base_radius4": "m", "stiffness.eps_alpha": "1 (contact ratio)",
    "stiffness.width": "mesh periods (kink rounding)", "pitch.width": "mesh periods (jump rounding)",
    "engine.speed": "rad/s (not rpm: 900 rpm = 94.25 rad/s)", "engine.mean": "N m (T_e0)",
    "backlash_width": "m (kink rounding)", "drag_torque": "N m", "drag_damping": "N m s/rad",
}

UNITS = {"gear1dof": GEAR1DOF, "driveline3dof": DRIVELINE, "driveline4dof": DRIVELINE}


def unit_of(path: str, dimensionless: bool) -> str:
    """The unit of ``path`` without its note, ``""`` for a pure number or an unknown path, by the model's kind:
    Eq. 7 (``dimensionless``) or SI."""
    unit = (GEAR1DOF if dimensionless else DRIVELINE).get(path, "").split(" (")[0]
    return "" if unit == "1" else unit


def axis_label(path: str, dimensionless: bool) -> str:
    """``path [unit]`` for a figure axis (:func:`unit_of`; ``path`` alone when it has none)."""
    unit = unit_of(path, dimensionless)
    return f"{path} [{unit}]" if unit else path
