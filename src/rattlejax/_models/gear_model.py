"""The single-degree-of-freedom gear model, dimensionless form (Eq. 7 of the paper)."""

from __future__ import annotations

import math
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp

from .._kernels.backlash import DAMPING_MODES, backlash, damping_factor
from .._kernels.forcing import harmonic_sum
from .._kernels.load_sharing import PITCH_SHARING, pair_mesh_terms, shared_backlash_force, shared_contact_factor
from .gear_base import _AbstractGear
from .._kernels.pitch import PitchDeviations
from .._kernels.stiffness import AbstractMeshStiffness, ConstantStiffness, SatoStiffness
from .._typing import Array, Float, Harmonics, State1DOF
from .._validation import check_choice, check_fields, check_int, check_width

#: Relative mesh frequency ``f*`` of the paper's Fig. 4 spectrum (cycles per unit ``t*``).
PAPER_MESH_FREQUENCY = 0.01859245
#: First forcing amplitude ``B1 = T1 / T_N`` of the paper's example.
PAPER_B1 = 0.25932
#: Backlash of the paper's Fig. 4, in static deflections.
PAPER_ETA = 16.6666


class GearRattle1DOF(_AbstractGear):
    r"""Eq. 7: ``z'' + 2 zeta z' + k(t*) F(z + e(t*), eta) = B0 + sum_l B_l sin(l (N_e/2) nu t* / z1 + phi_l)``.

    Dimensionless: time ``t* = omega_n t``, displacement ``z = x / x_st`` (static deflection under the nominal
    load ``x_st = P_N / k_gl``), so the dynamic mesh force in units of the nominal load is
    ``k(t*) F(z + e, eta) + 2 zeta z'``. The mesh period is ``T_z = 2 pi / nu``; the first excitation harmonic
    (engine order ``N_e / 2``, i.e. ``2 Omega_e`` for four cylinders) has angular frequency ``(N_e/2) nu / z1``.
    ``F`` is the backlash function (Eq. 5), ``k`` the mesh stiffness (Eq. 8 or constant), ``e`` the transmission
    error from pitch deviations (see :class:`rattlejax.PitchDeviations` for the sign convention).

    State: ``y = (z, z')``.

    Attributes:
        zeta: damping ratio ``zeta >= 0``.
        eta: backlash in static deflections, ``eta > 0``.
        nu: relative mesh frequency ``z1 Omega_e / omega_n > 0``.
        mean_force: ``B0`` (0: idle, no mean load).
        amplitudes: ``B_l``, shape ``(n_harmonics,)``.
        phases: ``phi_l`` [rad], shape ``(n_harmonics,)``.
        stiffness: :class:`SatoStiffness` (default ``eps_alpha`` of the default gear) or :class:`ConstantStiffness`.
        pitch: :class:`PitchDeviations` in units of ``x_st``, or ``None`` (error-free gears).
        backlash_width: smoothing width of the backlash kinks in ``x_st`` (0 = exact, Eq. 5).
        z1: pinion tooth number (static).
        damping_mode: where ``2 zeta z'`` acts (static): ``"always"`` (the paper, default) or ``"contact"``
            (only while a flank is in contact, Kahraman and Singh 1990; smoothed over ``backlash_width``).
        cylinders: ``N_e`` (static, default 4).
        pitch_sharing: how the pitch errors load the double-contact zone (static, one of
            ``rattlejax.PITCH_SHARING``): ``"lumped"`` (the paper, default): ``k(t*)`` carries the incoming
            pair's error over the whole cycle, ``e`` jumps at cycle starts; ``"per_pair"``: each pair its own
            stiffness share and error, ``k_out F(z + e_{n-1}, eta) + k_in F(z + e_n, eta)`` (needs a
            :class:`SatoStiffness`; see :meth:`rattlejax.SatoStiffness.pair_split`). With ``"per_pair"``
            :meth:`transmission_error` is the stiffness-weighted error, the force has no jump (no ``jump_ts``)
            and ``pitch.width`` must be 0 (there is no jump to smooth). :meth:`mesh_deflection` ``z + e_eff`` then
            decides contact for the analysis (impact counts, contact fractions) exactly while both pairs are on
            the same side of a flank; inside the double-contact zone one pair can touch while ``z + e_eff`` is
            still in the gap (by at most ``|e_n - e_{n-1}|``), so those counts are approximate there.

    Reference: the paper's Eqs. 5, 7, 8; our reading in ``shared/notes/model.md``.
    """

    zeta: Float[Array, ""]
    eta: Float[Array, ""]
    nu: Float[Array, ""]
    mean_force: Float[Array, ""]
    amplitudes: Harmonics
    phases: Harmonics
    stiffness: AbstractMeshStiffness
    pitch: PitchDeviations | None
    backlash_width: Float[Array, ""]
    z1: int = eqx.field(static=True)
    cylinders: int = eqx.field(static=True)
    damping_mode: str = eqx.field(static=True)
    pitch_sharing: str = eqx.field(static=True)

    def __init__(
        self,
        *,
        zeta,
        eta,
        nu,
        amplitudes,
        z1: int,
        mean_force=0.0,
        phases=None,
        stiffness: AbstractMeshStiffness | None = None,
        pitch: PitchDeviations | None = None,
        backlash_width=0.0,
        cylinders: int = 4,
        damping_mode: str = "always",
        pitch_sharing: str = "lumped",
    ):
        self.zeta = jnp.asarray(zeta, dtype=float)
        self.eta = jnp.asarray(eta, dtype=float)
        self.nu = jnp.asarray(nu, dtype=float)
        self.mean_force = jnp.asarray(mean_force, dtype=float)
        self.amplitudes = jnp.atleast_1d(jnp.asarray(amplitudes, dtype=float))
        self.phases = jnp.zeros_like(self.amplitudes) if phases is None else jnp.asarray(phases, dtype=float)
        self.stiffness = default_stiffness() if stiffness is None else stiffness
        self.pitch = pitch
        self.backlash_width = jnp.asarray(backlash_width, dtype=float)
        self.z1 = check_int("z1", z1, lower=1)
        self.cylinders = check_int("cylinders", cylinders, lower=1)
        check_choice("damping_mode", damping_mode, DAMPING_MODES)
        self.damping_mode = damping_mode
        check_choice("pitch_sharing", pitch_sharing, PITCH_SHARING)
        self.pitch_sharing = pitch_sharing

    def __check_init__(self):
        check_fields(self, (("zeta", "nonnegative", ""), ("eta", "positive", "x_st"), ("nu", "positive", ""),
                            ("mean_force", "finite", "", "mean_force (B0)"), ("amplitudes", "finite", ""),
                            ("phases", "finite", "")))
        if jnp.shape(self.phases)[-1:] != jnp.shape(self.amplitudes)[-1:]:
            raise ValueError(
                f"phases has shape {jnp.shape(self.phases)}; it needs one phase per amplitude {jnp.shape(self.amplitudes)}"
            )
        check_fields(self, ("backlash_width",), kind="nonnegative", unit="x_st")
        check_width("backlash_width", self.backlash_width, self.eta, unit="x_st")
        if not isinstance(self.stiffness, AbstractMeshStiffness):
            raise ValueError(f"stiffness = {self.stiffness!r} must be a SatoStiffness or ConstantStiffness")
        # the pitch deviations and pitch_sharing are checked by _AbstractGear.__check_init__, after these

    # --- timing --------------------------------------------------------------------------------------------
    @property
    def mesh_period(self):
        return 2.0 * jnp.pi / self.nu

    @property
    def excitation_frequency(self) -> Float[Array, ""]:
        """Angular frequency of the first harmonic, ``(N_e/2) nu / z1`` (rad per unit ``t*``)."""
        return 0.5 * self.cylinders * self.nu / self.z1

    @property
    def excitation_period(self):
        return 2.0 * jnp.pi / self.excitation_frequency

    @property
    def state_names(self):
        return ("z", "dz")

    @property
    def backlash_gap(self):
        return self.eta

    # --- the declared interface (AbstractRattleModel) ------------------------------------------------------
    time_unit: ClassVar[str] = "t*"
    force_average: ClassVar[str] = "samples"

    def natural_frequencies(self):
        # omega_n = 1 in t*: the undamped linear frequency on the cycle-mean stiffness
        return {"f_n": float(jnp.sqrt(self.stiffness.mean())) / (2.0 * math.pi)}

    # --- physics (transmission_error, mesh_deflection, mesh_force: _AbstractGear) -------------------------------
    def forcing(self, t) -> Float[Array, ""]:
        """Right-hand side ``B0 + sum_l B_l sin(...)`` of Eq. 7."""
        return harmonic_sum(t, self.mean_force, self.amplitudes, self.phases, self.excitation_frequency)

    def elastic_force(self, t, y) -> Float[Array, ""]:
        """``k(t*) F(z + e, eta)`` (``"lumped"``) or ``k_out F(z + e_{n-1}, eta) + k_in F(z + e_n, eta)``
        (``"per_pair"``): the elastic mesh force in units of the nominal load."""
        if self.pitch_sharing == "per_pair":
            terms = pair_mesh_terms(self.stiffness, self.pitch, t, self.mesh_period)
            return shared_backlash_force(y[0], *terms, self.eta, self.backlash_width)
        k = self.stiffness(t, self.mesh_period)
        return k * backlash(self.mesh_deflection(t, y), self.eta, self.backlash_width)

    def damping_force(self, t, y) -> Float[Array, ""]:
        """``2 zeta z'`` (the paper's proportional viscous damping, ``damping_mode = "always"``), or
        ``2 zeta z' chi(z + e)`` acting only in contact (``"contact"``, see :func:`rattlejax.contact_indicator`)."""
        if self.pitch_sharing == "per_pair" and self.damping_mode == "contact":
            terms = pair_mesh_terms(self.stiffness, self.pitch, t, self.mesh_period)
            factor = shared_contact_factor(y[0], *terms, self.eta, self.backlash_width)
        else:
            factor = damping_factor(self.damping_mode, self.mesh_deflection(t, y), self.eta, self.backlash_width)
        return 2.0 * self.zeta * y[1] * factor

    def vector_field(self, t, y: State1DOF, args=None) -> State1DOF:
        dz = y[1]
        acc = self.forcing(t) - self.mesh_force(t, y)
        return jnp.stack([dz, acc])

    # --- the paper's case ------------------------------------------------------------------------------------
    @classmethod
    def paper_fig4(
        cls,
        *,
        zeta: float = 1e-3,
        eta: float = PAPER_ETA,
        pitch_errors: bool = True,
        seed: int = 0,
        stiffness: AbstractMeshStiffness | None = None,
        pitch_sharing: str = "lumped",
    ) -> "GearRattle1DOF":
        """The paper's Fig. 4 case.

        ``zeta = 1e-3``, ``eta = 16.6666``, ``B0 = 0`` (idle), ``B1 = 0.25932``, ``B2 = B1 / 4``, zero phases,
        ``z1 = 24`` and ``nu = 2 pi 0.01859245`` (both implied by the paper's spectrum lines), Eq. 8 stiffness for
        the default gear pair (:func:`default_gear_pair`), and, with ``pitch_errors``, uniform pitch deviations
        ``|x_p| < 0.5``, ``|x_w| < 0.6`` drawn from ``jax.random.key(seed)``; ``pitch_sharing`` as in the class.
        """
        gear = default_gear_pair()
        pitch = (
            PitchDeviations.uniform(jax.random.key(seed), gear.z1, gear.z2, 0.5, 0.6) if pitch_errors else None
        )
        return cls(
            zeta=zeta,
            eta=eta,
            nu=2.0 * math.pi * PAPER_MESH_FREQUENCY,
            mean_force=0.0,
            amplitudes=[PAPER_B1, PAPER_B1 / 4.0],
            z1=gear.z1,
            stiffness=default_stiffness() if stiffness is None else stiffness,
            pitch=pitch,
            pitch_sharing=pitch_sharing,
        )


def default_gear_pair():
    """The gear pair used where the paper gives ranges only: ``z1 = 24`` (implied by Fig. 4), ``z2 = 50``,
    module 2 mm, ``x1 = x2 = 0``, 20 deg (inside the paper's ranges z1 = 20..24, z2 = 50..57, x1 = 0..0.28).
    Its contact ratio is ``eps_alpha = 1.678``."""
    from .._kernels.geometry import SpurGearPair

    return SpurGearPair.from_mm(24, 50, 2.0)


def default_stiffness() -> SatoStiffness:
    return default_gear_pair().sato_stiffness()


__all__ = ["GearRattle1DOF", "ConstantStiffness", "default_gear_pair", "default_stiffness"]
