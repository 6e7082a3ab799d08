"""The single-degree-of-freedom gear model in physical units (Eq. 6) and its reduction to Eq. 7."""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp

from .._kernels.backlash import DAMPING_MODES, backlash, damping_factor
from .._kernels.forcing import EngineTorque
from .._kernels.load_sharing import PITCH_SHARING, pair_mesh_terms, shared_backlash_force, shared_contact_factor
from .gear_base import _AbstractGear
from .gear_model import GearRattle1DOF, default_stiffness
from .._kernels.pitch import PitchDeviations
from .._kernels.stiffness import AbstractMeshStiffness
from .._typing import Array, Float, State1DOF
from .._validation import check_backlash_below_pitch, check_choice, check_fields, check_int, check_width


class GearRattle1DOFDimensional(_AbstractGear):
    r"""Eq. 6 in SI units, displacement ``x`` [m] along the line of action, time ``t`` [s]:

    ``x'' + (c_g / M_z) x' + (k_gl / M_z) k(t) F(x + e(t), x_eta) = P / M_z + (T_e(t) - T_e0) / (r_1 m_1)``

    ``k(t)`` is the dimensionless Eq. 8 stiffness (single pair = 1), ``F`` the backlash function (Eq. 5),
    ``e`` the transmission error [m] from pitch deviations, ``T_e`` the engine torque (Eq. 4) whose alternating
    part drives the pinion of base radius ``r_1`` through the mass ``m_1``; the mean load enters as the constant
    mesh force ``P``. The pinion runs at the engine speed (neutral-gear idle: pinion on the input shaft), so
    the mesh period is ``2 pi / (z1 Omega_e)``.

    :meth:`to_dimensionless` gives the Eq. 7 model with ``x_st = P_N / k_gl``, ``omega_n = sqrt(k_gl / M_z)``,
    ``zeta = c_g / (2 sqrt(k_gl M_z))``, ``nu = z1 Omega_e / omega_n``, ``B0 = P / P_N``,
    ``B_l = T_l M_z / (r_1 m_1 P_N)``, ``eta = x_eta / x_st``.

    Attributes:
        mass: equivalent mass ``M_z`` [kg] reduced on the line of action.
        forcing_mass: ``m_1`` [kg] of Eq. 6 (defaults to ``mass``; then ``B_l = (T_l / r_1) / P_N``).
        damping: ``c_g`` [N s/m].
        pair_stiffness: single-pair mesh stiffness ``k_gl`` [N/m].
        load: constant mesh force ``P`` [N] (0 at idle).
        nominal_load: ``P_N`` [N], the load that defines the static deflection ``x_st``.
        torque: :class:`EngineTorque` (speed ``Omega_e`` [rad/s], amplitudes ``T_l`` [N m]).
        base_radius: pinion base radius ``r_1`` [m].
        backlash: ``x_eta`` [m].
        stiffness: dimensionless Eq. 8 shape (single pair = 1), :class:`SatoStiffness` or :class:`ConstantStiffness`.
        pitch: :class:`PitchDeviations` in metres, or ``None``.
        backlash_width: smoothing width of the backlash kinks [m] (0 = exact).
        z1: pinion tooth number (static).
        damping_mode: ``"always"`` (the paper) or ``"contact"`` (static; see :class:`GearRattle1DOF`).
        pitch_sharing: ``"lumped"`` (the paper, default) or ``"per_pair"`` (static): how the pitch errors load the
            double-contact zone, as in :class:`GearRattle1DOF` (per pair ``k_gl (k_out F(x + e_{n-1}, x_eta) +
            k_in F(x + e_n, x_eta))``).
    """

    mass: Float[Array, ""]
    forcing_mass: Float[Array, ""]
    damping: Float[Array, ""]
    pair_stiffness: Float[Array, ""]
    load: Float[Array, ""]
    nominal_load: Float[Array, ""]
    torque: EngineTorque
    base_radius: Float[Array, ""]
    backlash: Float[Array, ""]
    stiffness: AbstractMeshStiffness
    pitch: PitchDeviations | None
    backlash_width: Float[Array, ""]
    z1: int = eqx.field(static=True)
    damping_mode: str = eqx.field(static=True)
    pitch_sharing: str = eqx.field(static=True)

    def __init__(
        self,
        *,
        mass,
        damping,
        pair_stiffness,
        nominal_load,
        torque: EngineTorque,
        base_radius,
        backlash,
        z1: int,
        load=0.0,
        forcing_mass=None,
        stiffness: AbstractMeshStiffness | None = None,
        pitch: PitchDeviations | None = None,
        backlash_width=0.0,
        damping_mode: str = "always",
        pitch_sharing: str = "lumped",
    ):
        f = lambda v: jnp.asarray(v, dtype=float)
        self.mass = f(mass)
        self.forcing_mass = self.mass if forcing_mass is None else f(forcing_mass)
        self.damping = f(damping)
        self.pair_stiffness = f(pair_stiffness)
        self.load = f(load)
        self.nominal_load = f(nominal_load)
        self.torque = torque
        self.base_radius = f(base_radius)
        self.backlash = f(backlash)
        self.stiffness = default_stiffness() if stiffness is None else stiffness
        self.pitch = pitch
        self.backlash_width = f(backlash_width)
        self.z1 = check_int("z1", z1, lower=1)
        check_choice("damping_mode", damping_mode, DAMPING_MODES)
        self.damping_mode = damping_mode
        check_choice("pitch_sharing", pitch_sharing, PITCH_SHARING)
        self.pitch_sharing = pitch_sharing

    def __check_init__(self):
        check_fields(self, (("mass", "positive", "kg"), ("forcing_mass", "positive", "kg"),
                            ("damping", "nonnegative", "N s/m"), ("pair_stiffness", "positive", "N/m"),
                            ("load", "finite", ""), ("nominal_load", "positive", "N"), ("base_radius", "positive", "m"),
                            ("backlash", "positive", "m"), ("backlash_width", "nonnegative", "m")))
        check_width("backlash_width", self.backlash_width, self.backlash, unit="m")
        check_backlash_below_pitch("backlash", self.backlash, self.base_radius, self.z1, "base_radius")
        if not isinstance(self.torque, EngineTorque):
            raise ValueError(f"torque = {self.torque!r} must be an EngineTorque")
        # the pitch deviations and pitch_sharing are checked by _AbstractGear.__check_init__, after these

    # --- scales --------------------------------------------------------------------------------------------
    @property
    def static_deflection(self) -> Float[Array, ""]:
        """``x_st = P_N / k_gl`` [m]."""
        return self.nominal_load / self.pair_stiffness

    @property
    def natural_frequency(self) -> Float[Array, ""]:
        """``omega_n = sqrt(k_gl / M_z)`` [rad/s]."""
        return jnp.sqrt(self.pair_stiffness / self.mass)

    @property
    def zeta(self) -> Float[Array, ""]:
        return self.damping / (2.0 * jnp.sqrt(self.pair_stiffness * self.mass))

    @property
    def mesh_period(self):
        return 2.0 * jnp.pi / (self.z1 * self.torque.speed)

    @property
    def excitation_period(self):
        return 2.0 * jnp.pi / self.torque.fundamental

    @property
    def state_names(self):
        return ("x", "dx")

    @property
    def backlash_gap(self):
        return self.backlash

    # --- the declared interface (AbstractRattleModel) ------------------------------------------------------
    time_unit: ClassVar[str] = "s"
    force_average: ClassVar[str] = "samples"

    def natural_frequencies(self):
        # undamped linear frequency on the cycle-mean mesh stiffness k_gl <k>
        return {"f_n": float(jnp.sqrt(self.pair_stiffness * self.stiffness.mean() / self.mass)) / (2.0 * jnp.pi)}

    # --- physics (transmission_error [m], mesh_deflection, mesh_force [N]: _AbstractGear) ------------------------
    def elastic_force(self, t, y):
        """``k_gl k(t) F(x + e, x_eta)`` [N]."""
        if self.pitch_sharing == "per_pair":
            terms = pair_mesh_terms(self.stiffness, self.pitch, t, self.mesh_period)
            return self.pair_stiffness * shared_backlash_force(y[0], *terms, self.backlash, self.backlash_width)
        k = self.stiffness(t, self.mesh_period)
        return self.pair_stiffness * k * backlash(self.mesh_deflection(t, y), self.backlash, self.backlash_width)

    def damping_force(self, t, y):
        """``c_g x'`` [N] (``damping_mode = "always"``), or ``c_g x' chi(x + e)`` in contact only."""
        if self.pitch_sharing == "per_pair" and self.damping_mode == "contact":
            terms = pair_mesh_terms(self.stiffness, self.pitch, t, self.mesh_period)
            factor = shared_contact_factor(y[0], *terms, self.backlash, self.backlash_width)
        else:
            factor = damping_factor(self.damping_mode, self.mesh_deflection(t, y), self.backlash, self.backlash_width)
        return self.damping * y[1] * factor

    def vector_field(self, t, y: State1DOF, args=None) -> State1DOF:
        alternating = self.torque(t) - self.torque.mean
        acc = (self.load - self.mesh_force(t, y)) / self.mass + alternating / (self.base_radius * self.forcing_mass)
        return jnp.stack([y[1], acc])

    # --- reduction -----------------------------------------------------------------------------------------
    def to_dimensionless(self) -> GearRattle1DOF:
        """The equivalent Eq. 7 model (see the class docstring for the scalings)."""
        x_st = self.static_deflection
        wn = self.natural_frequency
        pitch = None
        if self.pitch is not None:
            pitch = PitchDeviations(self.pitch.pinion / x_st, self.pitch.wheel / x_st, self.pitch.width)
        return GearRattle1DOF(
            zeta=self.zeta,
            eta=self.backlash / x_st,
            nu=self.z1 * self.torque.speed / wn,
            mean_force=self.load / self.nominal_load,
            amplitudes=self.torque.amplitudes * self.mass / (self.base_radius * self.forcing_mass * self.nominal_load),
            phases=self.torque.phases,
            stiffness=self.stiffness,
            pitch=pitch,
            backlash_width=self.backlash_width / x_st,
            z1=self.z1,
            cylinders=self.torque.cylinders,
            damping_mode=self.damping_mode,
            pitch_sharing=self.pitch_sharing,
        )
