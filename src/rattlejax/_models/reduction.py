"""Reduction of the driveline to the single-DOF gear model (Eq. 6 / Eq. 7), the paper's three inertia versions."""

from __future__ import annotations

import jax.numpy as jnp

from .driveline import DrivelineParameters
from .gear_dimensional import GearRattle1DOFDimensional

VERSIONS = {
    1: "equivalent inertia of everything on the input shaft and the whole system (I1 + I2 + I3')",
    2: "the inertias behind the gear on the input shaft (I3')",
    3: "the isolated gear with only its own inertia (I3, without the gears behind it)",
}


def reduce_to_single_dof(
    params: DrivelineParameters,
    version: int,
    *,
    nominal_load: float,
    bare_gear_inertia: float | None = None,
) -> GearRattle1DOFDimensional:
    r"""Eq. 6 model of the gear mesh of ``params`` for one of the paper's three inertia versions.

    The pinion side is a rigid inertia ``I_in`` driven by the engine torque, the wheel ``I4`` is free:
    ``x = r3 phi3 - r4 phi4`` obeys Eq. 6 with the pinion's reduced mass ``m1 = I_in / r3^2``, the wheel's
    ``m2 = I4 / r4^2`` and the equivalent mass ``M_z = m1 m2 / (m1 + m2)``; the torque harmonics drive through
    ``m1`` (``(T_l / r3) / m1`` in Eq. 6). Versions (the paper, section 3):

    1. ``I_in = I1 + I2 + I3'`` (flywheel, hub and input gear move together),
    2. ``I_in = I3'`` (the input gear with the gears behind it),
    3. ``I_in = I3`` (the isolated gear: ``bare_gear_inertia``, required), which the paper finds unrealistic.

    Mesh stiffness, damping ``c_g`` and its ``damping_mode``, backlash, stiffness shape and pitch deviations are
    those of ``params``. The constant mesh load is what the mean torques put on the mesh: the wheel drag
    ``T_D0`` through ``m2`` and the mean engine torque ``T_e0`` through ``m1``,
    ``P = (T_D0 / r4) M_z / m2 + (T_e0 / r3) M_z / m1`` (zero at the paper's idle; ``T_D0 / r4`` when the
    engine balances the drag, ``T_e0 = T_D0 r3 / r4``); in Eq. 7 it is ``B0 = P / P_N``. The speed-dependent
    drag ``c_D`` has no counterpart in Eq. 6 (it acts on the wheel's absolute rate) and is dropped.
    ``nominal_load`` ``P_N`` [N] defines the static deflection of Eq. 7.

    The Eq. 7 forcing is then ``B_l = (T_l / r3) / P_N * M_z / m1``: the paper's ``T1/T_N = (T1/r1)/P_N`` with
    the factor ``M_z / m1`` that the reduction through the pinion mass adds.
    """
    if version not in VERSIONS:
        raise ValueError(f"version = {version!r} is not allowed: choose 1, 2 or 3 ({VERSIONS})")
    p = params
    if version == 1:
        i_in = p.inertia1 + p.inertia2 + p.inertia3
    elif version == 2:
        i_in = p.inertia3
    else:
        if bare_gear_inertia is None:
            raise ValueError("version 3 needs bare_gear_inertia: the input gear's own inertia I3 [kg m^2] (> 0)")
        if not float(bare_gear_inertia) > 0:
            raise ValueError(f"bare_gear_inertia = {bare_gear_inertia!r} is out of range: allowed > 0 [kg m^2]")
        i_in = jnp.asarray(bare_gear_inertia, dtype=float)
    m1 = i_in / p.base_radius3**2
    m2 = p.inertia4 / p.base_radius4**2
    mass = m1 * m2 / (m1 + m2)
    return GearRattle1DOFDimensional(
        mass=mass,
        forcing_mass=m1,
        damping=p.mesh_damping,
        pair_stiffness=p.pair_stiffness,
        nominal_load=nominal_load,
        load=p.drag_torque / p.base_radius4 * mass / m2 + p.engine.mean / p.base_radius3 * mass / m1,
        torque=p.engine,
        base_radius=p.base_radius3,
        backlash=p.backlash,
        z1=p.z1,
        stiffness=p.stiffness,
        pitch=p.pitch,
        backlash_width=p.backlash_width,
        damping_mode=p.damping_mode,
    )
