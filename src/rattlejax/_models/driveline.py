"""Torsional driveline models: 4-DOF in absolute angles (Eq. 1) and 3-DOF in relative angles (Eq. 3)."""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp

from .._kernels.backlash import DAMPING_MODES, backlash, damping_factor
from .._kernels.clutch import DualStageClutch
from .._kernels.forcing import EngineTorque
from .model_base import AbstractRattleModel, transmission_error
from .modes import linear_modes
from .._kernels.pitch import PitchDeviations
from .._kernels.smoothing import smooth_ramp
from .._kernels.stiffness import AbstractMeshStiffness
from .._typing import Array, Float
from .._validation import check_backlash_below_pitch, check_choice, check_fields, check_int, check_width, is_concrete


class DrivelineParameters(eqx.Module):
    """Physical data of the four-inertia driveline of the paper's Fig. 1 (SI units).

    Inertias: flywheel ``I1``, clutch hub ``I2``, input gear ``I3`` (the equivalent ``I3'`` that includes the
    gears behind it, see :func:`equivalent_input_inertia`), output gear ``I4`` [kg m^2]. The input shaft
    (``k_s`` [N m/rad], ``c_s`` [N m s/rad]) joins hub and input gear; the clutch joins flywheel and hub; the
    mesh joins the gears along the line of action through the base radii ``r3``, ``r4`` [m], with single-pair
    stiffness ``k_gl`` [N/m] shaped by ``stiffness`` (Eq. 8), damping ``c_g`` [N s/m], backlash [m] and
    pitch deviations [m]. The pinion turns at the engine speed (neutral gear, idle), which sets the mesh period
    ``2 pi / (z1 Omega_e)``.

    Mesh damping ``damping_mode`` (static): ``"always"`` (the paper's ``c_g x'``, also inside the gap, where it
    drags the loose wheel along) or ``"contact"`` (only while a flank is in contact, Kahraman and Singh 1990).

    Drag on the output gear (the paper's section 2 cites the speed-dependent drag torques of Singh, Xie and
    Comparin 1989, which it leaves out): ``T_D = T_D0 + c_D phi4'`` resisting the wheel's rotation, linearised
    about the idle speed: ``drag_torque`` ``T_D0`` [N m] (its mean, >= 0) and ``drag_damping`` ``c_D``
    [N m s/rad] on the wheel's vibratory rate (Eq. 1 only: Eq. 3 has eliminated the absolute rates). A mean
    drag loads the drive flanks on average, which is what makes single-sided rattle possible; at a steady idle
    speed the engine's mean torque balances it, ``T_e0 = T_D0 r3 / r4`` (see :func:`default_driveline_parameters`).
    """

    inertia1: Float[Array, ""]
    inertia2: Float[Array, ""]
    inertia3: Float[Array, ""]
    inertia4: Float[Array, ""]
    shaft_stiffness: Float[Array, ""]
    shaft_damping: Float[Array, ""]
    clutch: DualStageClutch
    pair_stiffness: Float[Array, ""]
    mesh_damping: Float[Array, ""]
    backlash: Float[Array, ""]
    base_radius3: Float[Array, ""]
    base_radius4: Float[Array, ""]
    stiffness: AbstractMeshStiffness
    pitch: PitchDeviations | None
    engine: EngineTorque
    backlash_width: Float[Array, ""]
    drag_torque: Float[Array, ""]
    drag_damping: Float[Array, ""]
    z1: int = eqx.field(static=True)
    z2: int = eqx.field(static=True)
    damping_mode: str = eqx.field(static=True)

    def __init__(
        self, *, inertia1, inertia2, inertia3, inertia4, shaft_stiffness, shaft_damping, clutch, pair_stiffness,
        mesh_damping, backlash, base_radius3, base_radius4, stiffness, engine, z1, z2, pitch=None,
        backlash_width=0.0, drag_torque=0.0, drag_damping=0.0, damping_mode="always",
    ):
        f = lambda v: jnp.asarray(v, dtype=float)
        self.inertia1, self.inertia2, self.inertia3, self.inertia4 = f(inertia1), f(inertia2), f(inertia3), f(inertia4)
        self.shaft_stiffness, self.shaft_damping = f(shaft_stiffness), f(shaft_damping)
        self.clutch = clutch
        self.pair_stiffness, self.mesh_damping, self.backlash = f(pair_stiffness), f(mesh_damping), f(backlash)
        self.base_radius3, self.base_radius4 = f(base_radius3), f(base_radius4)
        self.stiffness, self.pitch, self.engine = stiffness, pitch, engine
        self.backlash_width = f(backlash_width)
        self.drag_torque, self.drag_damping = f(drag_torque), f(drag_damping)
        self.z1 = check_int("z1", z1, lower=1)
        self.z2 = check_int("z2", z2, lower=1)
        check_choice("damping_mode", damping_mode, DAMPING_MODES)
        self.damping_mode = damping_mode

    def __check_init__(self):
        check_fields(self, ("inertia1", "inertia2", "inertia3", "inertia4"), kind="positive", unit="kg m^2")
        check_fields(self, (("shaft_stiffness", "positive", "N m/rad"), ("shaft_damping", "nonnegative", "N m s/rad"),
                            ("pair_stiffness", "positive", "N/m"), ("mesh_damping", "nonnegative", "N s/m"),
                            ("backlash", "positive", "m"), ("base_radius3", "positive", "m"),
                            ("base_radius4", "positive", "m"), ("backlash_width", "nonnegative", "m"),
                            ("drag_torque", "nonnegative", "N m"), ("drag_damping", "nonnegative", "N m s/rad")))
        check_width("backlash_width", self.backlash_width, self.backlash, unit="m")
        check_backlash_below_pitch("backlash", self.backlash, self.base_radius3, self.z1, "base_radius3")
        if not isinstance(self.clutch, DualStageClutch):
            raise ValueError(f"clutch = {self.clutch!r} must be a DualStageClutch")
        if not isinstance(self.engine, EngineTorque):
            raise ValueError(f"engine = {self.engine!r} must be an EngineTorque")
        if self.pitch is not None and (self.pitch.z1 != self.z1 or self.pitch.z2 != self.z2):
            raise ValueError(f"pitch has {self.pitch.z1}/{self.pitch.z2} teeth but z1/z2 = {self.z1}/{self.z2}")

    @property
    def ratio(self) -> Float[Array, ""]:
        """``u = r4 / r3`` (= z2 / z1): ``psi3 = phi3 - u phi4`` makes ``r3 psi3`` the mesh displacement."""
        return self.base_radius4 / self.base_radius3

    @property
    def mesh_period(self):
        return 2.0 * jnp.pi / (self.z1 * self.engine.speed)

    def transmission_error(self, t):
        return transmission_error(self.pitch, t, self.mesh_period)

    def elastic_force(self, t, x):
        """``k_gl k(t) F(x + e(t), backlash)`` [N]: the tooth (impact) force along the line of action."""
        k = self.stiffness(t, self.mesh_period)
        return self.pair_stiffness * k * backlash(x + self.transmission_error(t), self.backlash, self.backlash_width)

    def damping_force(self, t, x, dx):
        """``c_g x'`` [N] (``damping_mode = "always"``) or ``c_g x' chi(x + e)`` in contact only."""
        d = x + self.transmission_error(t)
        return self.mesh_damping * dx * damping_factor(self.damping_mode, d, self.backlash, self.backlash_width)

    def mesh_force(self, t, x, dx):
        """Mesh force ``P = c_g x' + k_gl k(t) F(x + e(t), backlash)`` [N] along the line of action."""
        return self.damping_force(t, x, dx) + self.elastic_force(t, x)

    def wheel_drag(self, rate4):
        """Drag torque on the output gear ``T_D0 + c_D phi4'`` [N m] (resisting its rotation)."""
        return self.drag_torque + self.drag_damping * rate4

    def mesh_potential(self, t, x):
        """Elastic mesh energy ``k_gl k(t) G(x + e)``, ``G' = F`` (exact form) [J]."""
        d = x + self.transmission_error(t)
        g = 0.5 * smooth_ramp(d) ** 2 + 0.5 * smooth_ramp(-d - self.backlash) ** 2
        return self.pair_stiffness * self.stiffness(t, self.mesh_period) * g


class _AbstractDriveline(AbstractRattleModel):
    params: eqx.AbstractVar[DrivelineParameters]

    @property
    def stiffness(self):
        return self.params.stiffness

    @property
    def pitch(self):
        return self.params.pitch

    @property
    def mesh_period(self):
        return self.params.mesh_period

    @property
    def excitation_period(self):
        return 2.0 * jnp.pi / self.params.engine.fundamental

    @property
    def backlash_gap(self):
        return self.params.backlash

    time_unit: ClassVar[str] = "s"
    #: Eq. 1 / Eq. 3 carry the paper's lumped pitch errors (one stiffness, the incoming pair's error per cycle).
    pitch_sharing: ClassVar[str] = "lumped"
    force_average: ClassVar[str] = "time"

    @property
    def tooth_counts(self):
        return self.params.z1, self.params.z2

    def with_pitch(self, pitch):
        return eqx.tree_at(lambda m: m.params.pitch, self, pitch, is_leaf=lambda x: x is None)

    def natural_frequencies(self):
        return {f"mode{i}": float(f) for i, f in enumerate(linear_modes(self.params).frequencies_hz, 1)}


class Driveline4DOF(_AbstractDriveline):
    r"""Eq. 1: flywheel, clutch hub, input gear, output gear in absolute (vibratory) angles.

    ``I1 phi1'' = T_e - T_cl``, ``I2 phi2'' = T_cl - S``, ``I3 phi3'' = S - r3 P``, ``I4 phi4'' = r4 P`` with the
    clutch torque ``T_cl = T_c + T_cv`` of Eq. 2 at ``psi1 = phi1 - phi2``, the shaft torque
    ``S = c_s (phi2' - phi3') + k_s (phi2 - phi3)`` and the mesh force ``P`` at ``x = r3 phi3 - r4 phi4``; with a
    drag ``T_D`` on the wheel (see :class:`DrivelineParameters`), ``I4 phi4'' = r4 P - T_D``.

    State ``(phi1, phi2, phi3, phi4, phi1', phi2', phi3', phi4')`` [rad, rad/s]; time in seconds.
    """

    params: DrivelineParameters

    @property
    def state_names(self):
        return ("phi1", "phi2", "phi3", "phi4", "dphi1", "dphi2", "dphi3", "dphi4")

    def mesh_displacement(self, y):
        p = self.params
        return p.base_radius3 * y[2] - p.base_radius4 * y[3], p.base_radius3 * y[6] - p.base_radius4 * y[7]

    def mesh_deflection(self, t, y):
        return self.mesh_displacement(y)[0] + self.params.transmission_error(t)

    def mesh_force(self, t, y):
        x, dx = self.mesh_displacement(y)
        return self.params.mesh_force(t, x, dx)

    def mesh_rate(self, t, y):
        return self.mesh_displacement(y)[1]

    def elastic_force(self, t, y):
        return self.params.elastic_force(t, self.mesh_displacement(y)[0])

    def damping_force(self, t, y):
        x, dx = self.mesh_displacement(y)
        return self.params.damping_force(t, x, dx)

    def vector_field(self, t, y, args=None):
        p = self.params
        phi, rate = y[:4], y[4:]
        t_cl = p.clutch.torque(phi[0] - phi[1], rate[0] - rate[1])
        s = p.shaft_damping * (rate[1] - rate[2]) + p.shaft_stiffness * (phi[1] - phi[2])
        force = self.mesh_force(t, y)
        acc = jnp.stack([
            (p.engine(t) - t_cl) / p.inertia1,
            (t_cl - s) / p.inertia2,
            (s - p.base_radius3 * force) / p.inertia3,
            (p.base_radius4 * force - p.wheel_drag(rate[3])) / p.inertia4,
        ])
        return jnp.concatenate([rate, acc])

    def energy(self, t, y):
        """Kinetic + clutch spring + shaft + mesh energy [J] (clutch spring and mesh in exact form)."""
        p = self.params
        inertias = jnp.stack([p.inertia1, p.inertia2, p.inertia3, p.inertia4])
        kinetic = 0.5 * jnp.sum(inertias * y[4:] ** 2)
        shaft = 0.5 * p.shaft_stiffness * (y[1] - y[2]) ** 2
        return kinetic + p.clutch.potential(y[0] - y[1]) + shaft + p.mesh_potential(t, self.mesh_displacement(y)[0])

    def to_relative(self, y):
        """Eq. 1 state -> Eq. 3 state ``(psi1, psi2, psi3, psi1', psi2', psi3')``."""
        u = self.params.ratio
        psi = jnp.stack([y[0] - y[1], y[1] - y[2], y[2] - u * y[3]])
        dpsi = jnp.stack([y[4] - y[5], y[5] - y[6], y[6] - u * y[7]])
        return jnp.concatenate([psi, dpsi])


class Driveline3DOF(_AbstractDriveline):
    r"""Eq. 3: the driveline in relative angles ``psi1 = phi1 - phi2``, ``psi2 = phi2 - phi3``,
    ``psi3 = phi3 - u phi4`` (the rigid-body rotation eliminated), written with the paper's equivalent inertias

    ``J1 = I1 I2 / (I1 + I2)``, ``J2 = I2 I3 / (I2 + I3)``, ``J3 = I3 I4 / (I4 + u^2 I3)``:

    - ``J1 psi1'' + T_cl - (I1/(I1+I2)) S = (I2/(I1+I2)) T_e``
    - ``J2 psi2'' + S - (I3/(I2+I3)) T_cl - (I2/(I2+I3)) r3 P = 0``
    - ``J3 psi3'' - (I4/(I3 u^2 + I4)) S + r3 P = (u I3/(I3 u^2 + I4)) T_D0``

    with ``S = c_s psi2' + k_s psi2`` and the mesh force ``P`` at ``x = r3 psi3``. The right-hand side of the last
    line is the mean wheel drag (zero in the paper), derived from Eq. 1 with ``-T_D0`` on ``I4`` as the paper
    derives Eq. 3; the speed-dependent drag ``c_D phi4'`` needs the absolute rate and is refused here (use
    :class:`Driveline4DOF`). This is Eq. 1 exactly (no
    approximation): the same physics in other coordinates, which the tests check. State
    ``(psi1, psi2, psi3, psi1', psi2', psi3')`` [rad, rad/s]; time in seconds.
    """

    params: DrivelineParameters

    def __check_init__(self):
        if is_concrete(self.params.drag_damping) and float(jnp.max(self.params.drag_damping)) != 0.0:
            raise ValueError(
                f"drag_damping = {float(jnp.max(self.params.drag_damping))} is not allowed in Eq. 3: allowed 0 (the "
                "speed-dependent drag needs the wheel's absolute rate; use Driveline4DOF, or drag_torque alone)"
            )

    @property
    def state_names(self):
        return ("psi1", "psi2", "psi3", "dpsi1", "dpsi2", "dpsi3")

    @property
    def equivalent_inertias(self):
        """``(J1, J2, J3)`` [kg m^2]."""
        p = self.params
        i1, i2, i3, i4, u = p.inertia1, p.inertia2, p.inertia3, p.inertia4, p.ratio
        return i1 * i2 / (i1 + i2), i2 * i3 / (i2 + i3), i3 * i4 / (i4 + u**2 * i3)

    def mesh_deflection(self, t, y):
        return self.params.base_radius3 * y[2] + self.params.transmission_error(t)

    def mesh_force(self, t, y):
        r3 = self.params.base_radius3
        return self.params.mesh_force(t, r3 * y[2], r3 * y[5])

    def mesh_rate(self, t, y):
        return self.params.base_radius3 * y[5]

    def elastic_force(self, t, y):
        return self.params.elastic_force(t, self.params.base_radius3 * y[2])

    def damping_force(self, t, y):
        r3 = self.params.base_radius3
        return self.params.damping_force(t, r3 * y[2], r3 * y[5])

    def vector_field(self, t, y, args=None):
        p = self.params
        i1, i2, i3, i4, u = p.inertia1, p.inertia2, p.inertia3, p.inertia4, p.ratio
        j1, j2, j3 = self.equivalent_inertias
        t_cl = p.clutch.torque(y[0], y[3])
        s = p.shaft_damping * y[4] + p.shaft_stiffness * y[1]
        rp = p.base_radius3 * self.mesh_force(t, y)
        acc = jnp.stack([
            (i2 / (i1 + i2) * p.engine(t) - t_cl + i1 / (i1 + i2) * s) / j1,
            (-s + i3 / (i2 + i3) * t_cl + i2 / (i2 + i3) * rp) / j2,
            (i4 / (i3 * u**2 + i4) * s - rp + u * i3 / (i3 * u**2 + i4) * p.drag_torque) / j3,
        ])
        return jnp.concatenate([y[3:], acc])


def equivalent_input_inertia(i3, i5, i6, i7, i8, r5, r6, r7, r8):
    """The paper's ``I3' = I3 + I5 + I7 + I6 (r5/r6)^2 + I8 (r7/r8)^2`` (three gear pairs behind the input gear)."""
    return i3 + i5 + i7 + i6 * (r5 / r6) ** 2 + i8 * (r7 / r8) ** 2
