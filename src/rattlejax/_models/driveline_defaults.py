"""Default neutral-gear idle driveline: where every number comes from.

The paper takes its driveline data from Singh, Xie and Comparin (J. Sound Vib. 131 (1989) 177-196) without
printing them. What it does state, and what we use as given:

- clutch: ``k_c`` in 5-10 N m/rad, ``H_c = 0.15`` N m;
- gears: ``z1 = 20..24``, ``z2 = 50..57``, module 2 mm, ``x1 = 0..0.28``, ``x2 = 0``, 20 deg -> we take
  ``z1 = 24`` (implied by the Fig. 4 spectrum, see ``shared/notes/model.md``), ``z2 = 50``, ``x1 = x2 = 0``:
  base radii 22.553 mm and 46.985 mm, ``eps_alpha = 1.678`` (computed, :class:`SpurGearPair`);
- backlash 0.08-0.24 mm -> 0.10 mm;
- mesh frequency 360 Hz -> with ``z1 = 24`` the pinion (on the input shaft, neutral gear) turns at 15 Hz:
  engine idle speed ``Omega_e = 2 pi 15`` rad/s (900 rpm); four cylinders fire at 30 Hz;
- linearised natural frequencies near 10 Hz and 470 Hz.

What we chose (typical passenger-car values, not from the paper), and what we derived:

- inertias: flywheel ``I1 = 0.15``, clutch hub/disc ``I2 = 1.0e-3``, input gear with the gears behind it
  ``I3' = 1.2e-3``, output gear ``I4 = 2.0e-4`` kg m^2 (chosen);
- single-pair mesh stiffness ``k_gl = 1e8`` N/m (a low-load value; the paper notes it is below the nominal);
- clutch friction sign smoothed over ``|psi1'| < 0.5e-3`` rad/s (``DEFAULT_RATE_WIDTH``, see there);
- clutch second stage ``k_c2 = 300`` N m/rad, transition ``Psi_lim = 0.05`` rad (2.9 deg), ``c_c1 = 0.01``,
  ``c_c2 = 0.05`` N m s/rad (chosen);
- ``k_c1 = 8.741`` N m/rad and ``k_s = 4836`` N m/rad are **derived**: the values for which the linearised Eq. 3
  (clutch stage 1, mean Eq. 8 mesh stiffness) has its first two natural frequencies at exactly 10 Hz and 470 Hz
  (solved with :func:`rattlejax.linear_modes`; the third, the mesh mode, is at 6.39 kHz, far above the 360 Hz
  mesh frequency, consistent with the paper's spectrum showing no mesh line);
- shaft damping ``c_s = 0.066`` N m s/rad: about 2 % of critical for the shaft mode (chosen);
- mesh damping ``c_g = 29.54`` N s/m is **derived** from the chosen equivalent damping ratio
  ``zeta = 5e-3`` on the Eq. 7 scale of the version-2 reduction (:func:`rattlejax.reduce_to_single_dof`,
  input gear ``I3'`` against the wheel ``I4``): ``c_g = 2 zeta sqrt(k_gl M_z)``, ``M_z = m1 m2 / (m1 + m2)``,
  ``m1 = I3' / r3^2``, ``m2 = I4 / r4^2``. The paper finds rattle for ``zeta`` between 1e-3 and 1e-2; 5e-3 lies
  inside. (The first build used 177 N s/m, ``zeta = 0.03``: the damper, which acts in the gap too, dragged the
  wheel along inside the backlash and the teeth never touched after two excitation periods.)
- engine torque: ``T1 = 94.89`` N m at the firing frequency is **derived** so that the version-2 reduction gives
  the paper's forcing ``B1 = (T1 / r3) / P_N * M_z / m1 = 0.25932`` (the paper's ``T1/T_N``); ``T2 = T1 / 4`` (the
  paper's ratio); zero mean (idle) and zero phases (chosen). So the paper's Eq. 7 example (Fig. 4: ``B1``,
  ``eta``) is the version-2 reduction of this driveline, with the Eq. 7 ``zeta`` chosen in the paper's rattle
  range. (The reduction does not reproduce the paper's ``nu``: ours is ``z1 Omega_e / omega_n = 0.0668``, the
  paper's ``2 pi 0.01859 = 0.117``; the paper's ``k_gl`` and masses are not printed.)
- nominal mesh load ``P_N = 600`` N (used by the single-DOF reduction for ``x_st = P_N / k_gl = 6 um``) is
  **derived** so that the 0.10 mm backlash is ``eta = 16.6667`` static deflections, the paper's Fig. 4 value.
- drag on the output gear (``drag_torque``, ``drag_damping``) and in-contact-only mesh damping
  (``damping_mode = "contact"``) are off by default, as in the paper's Eq. 1/3; see
  :class:`rattlejax.DrivelineParameters`. With ``drag_torque=T_D0`` the engine's mean torque is set to balance it
  (``T_e0 = T_D0 r3 / r4``, a steady idle speed) unless ``engine`` is given.

What the default does (measured, ``tests/test_driveline.py``): from rest, after a transient of about 10
excitation periods, the loose wheel leaves the drive flank, crosses the 0.1 mm backlash and hits the back flank
every excitation period: **double-sided rattle**, aperiodic (the impacts keep the lightly damped 10 Hz clutch
mode, a third of the 30 Hz firing frequency, oscillating).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp

from .._kernels.clutch import DualStageClutch
from .driveline import DrivelineParameters, Driveline3DOF, Driveline4DOF
from .._kernels.forcing import EngineTorque
from .gear_model import PAPER_B1
from .._kernels.geometry import SpurGearPair

DEFAULT_NOMINAL_LOAD = 600.0  # N, see the module docstring
#: Equivalent mesh damping ratio of the default on the Eq. 7 scale (version-2 reduction), see the docstring.
DEFAULT_MESH_ZETA = 5e-3
#: Smoothing width of the clutch friction sign [rad/s]. With the exact sign (0) an explicit adaptive solver
#: chatters around zero relative rate and runs into its step limit (200 000 steps for 8 excitation periods,
#: against 15 000 smoothed). The RMS clutch rate and mesh force change linearly with the width; at 1e-3 rad/s
#: (1/4000 of the clutch rate amplitude at idle) they differ from the 1e-4 rad/s result by < 5e-5 relative
#: (``benchmarks/clutch_smoothing.py``, results/clutch_smoothing.json), so 1e-3 rad/s is the default.
DEFAULT_RATE_WIDTH = 1e-3


def default_gear_pair_driveline() -> SpurGearPair:
    return SpurGearPair.from_mm(24, 50, 2.0)


def default_driveline_parameters(**overrides) -> DrivelineParameters:
    """The default neutral-gear idle driveline (see this module's docstring for every source).

    Keyword overrides replace any field of :class:`DrivelineParameters`, e.g. ``clutch=...``, ``pitch=...``,
    ``damping_mode="contact"``, ``drag_torque=0.01`` (then the engine's mean torque balances the drag, unless
    ``engine=`` is given too).
    """
    gear = default_gear_pair_driveline()
    inertia3, inertia4, pair_stiffness = 1.2e-3, 2.0e-4, 1.0e8
    m1 = inertia3 / gear.base_radius1**2
    m2 = inertia4 / gear.base_radius2**2
    mass = m1 * m2 / (m1 + m2)
    t1 = PAPER_B1 * DEFAULT_NOMINAL_LOAD * gear.base_radius1 * m1 / mass
    drag = overrides.get("drag_torque", 0.0)
    values = dict(
        inertia1=0.15,
        inertia2=1.0e-3,
        inertia3=inertia3,
        inertia4=inertia4,
        shaft_stiffness=4836.0,
        shaft_damping=0.066,
        clutch=DualStageClutch(
            k1=8.741, k2=300.0, psi_lim=0.05, hysteresis=0.15, c1=0.01, c2=0.05, rate_width=DEFAULT_RATE_WIDTH
        ),
        pair_stiffness=pair_stiffness,
        mesh_damping=2.0 * DEFAULT_MESH_ZETA * math.sqrt(pair_stiffness * mass),
        backlash=1.0e-4,
        base_radius3=gear.base_radius1,
        base_radius4=gear.base_radius2,
        stiffness=gear.sato_stiffness(),
        engine=EngineTorque(speed=2.0 * math.pi * 15.0, amplitudes=[t1, t1 / 4.0],
                            mean=drag * gear.base_radius1 / gear.base_radius2),
        z1=gear.z1,
        z2=gear.z2,
    )
    values.update(overrides)
    return DrivelineParameters(**values)


def default_driveline(relative: bool = True, **overrides):
    """The default driveline as an Eq. 3 (``relative=True``) or Eq. 1 model."""
    params = default_driveline_parameters(**overrides)
    return Driveline3DOF(params) if relative else Driveline4DOF(params)


#: The periodic impacting variant (see :func:`periodic_rattle_driveline`).
PERIODIC_RATTLE = dict(drag_torque=0.002, clutch_c1=0.1, backlash_width=2e-7)


def periodic_rattle_driveline(relative: bool = True, **overrides):
    """The default driveline in a **periodic** impacting regime, for gradients that are meant to agree with
    central differences (single-trajectory gradients of time averages are meaningful only there).

    Changes against :func:`default_driveline` (chosen, then measured): a small mean drag on the wheel,
    ``drag_torque = 0.002`` N m (balanced by the engine's mean torque; about 1 % of what would hold the wheel on
    the drive flank against the pinion's acceleration), ten times the clutch's stage-1 viscous damping,
    ``c_c1 = 0.1`` N m s/rad (which damps the impact-fed 10 Hz clutch oscillation that keeps the default
    aperiodic), and backlash kinks smoothed over 0.2 um (of the 100 um gap; the drive-flank impacts here
    compress the teeth by about 0.3 um, so a 2 um band would soften them away) so that AD gradients converge.
    Measured (``tests/test_sensitivity.py``): double-sided rattle, two drive-flank and one back-flank impact per
    excitation period, the same every period from about 20 periods after rest; AD and central differences of
    the rattle intensity over periods 20-24 agree to 6e-5 (k_c1), 1.5e-5 (H_c), 1.7e-4 (c_c1) at rtol 1e-10.
    On the command line: the built-in study ``driveline_periodic`` (``rattlejax simulate driveline_periodic``).
    """
    base = default_driveline_parameters()
    values = dict(
        drag_torque=PERIODIC_RATTLE["drag_torque"],
        clutch=eqx.tree_at(lambda c: c.c1, base.clutch, jnp.asarray(PERIODIC_RATTLE["clutch_c1"], dtype=float)),
        backlash_width=PERIODIC_RATTLE["backlash_width"],
    )
    values.update(overrides)
    return default_driveline(relative=relative, **values)
