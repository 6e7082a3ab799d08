"""The interface every rattlejax model implements, and what the solver needs from it.

(No ``from __future__ import annotations`` here: equinox reads the ``AbstractVar`` annotations as objects.)
"""


import abc
import math

import equinox as eqx
import jax.numpy as jnp

from .._kernels.load_sharing import pair_mesh_terms, shared_error
from .._kernels.pitch import PitchDeviations
from .._kernels.stiffness import AbstractMeshStiffness
from .._typing import Array, ArrayLike, Float, State

#: The time units a model can integrate in: the paper's dimensionless ``t* = omega_n t`` (Eq. 7) or seconds.
TIME_UNITS = ("t*", "s")
#: What a span or a save time may be measured in (see :meth:`AbstractRattleModel.time_scale`).
SPAN_UNITS = ("time", "mesh", "excitation")


def transmission_error(pitch: PitchDeviations | None, t: Float[ArrayLike, "*t"], period, sharing: str = "lumped",
                       stiffness: AbstractMeshStiffness | None = None) -> Float[Array, "*t"]:
    """The transmission error ``e(t)`` of ``pitch`` over mesh cycles of ``period`` (0 for error-free gears):
    the one definition that every model's mesh deflection uses.

    ``sharing = "lumped"`` (default, the paper): the cycle's pair error ``pitch(t)``, jumping at cycle starts;
    ``"per_pair"``: the stiffness-weighted error of the two pairs in contact
    (:func:`rattlejax._kernels.load_sharing.shared_error`; needs the Eq. 8 ``stiffness``)."""
    if pitch is None:
        return jnp.zeros_like(jnp.asarray(t, dtype=float))
    if sharing == "per_pair":
        return shared_error(*pair_mesh_terms(stiffness, pitch, t, period))
    return pitch(t, period)


class AbstractRattleModel(eqx.Module):
    """A gear-rattle model: an ODE ``dy/dt = f(t, y)`` with a periodic mesh and a periodic excitation.

    Subclasses define the vector field, their time unit (dimensionless ``t*`` or seconds) and the mesh force.
    The solver asks a model for its mesh period (to place stiffness breakpoints and mesh-cycle boundaries as
    ``step_ts`` / ``jump_ts``) and its excitation period (to express spans in excitation periods).
    """

    # What every consumer (solver, analysis, plots, spectra, paths) may read, declared here so that nothing
    # dispatches on hasattr. Fields or properties of the subclasses provide them (equinox's AbstractVar).
    #: Mesh stiffness shape (Eq. 8 or constant): the solver places its kinks as ``step_ts``.
    stiffness: eqx.AbstractVar[AbstractMeshStiffness]
    #: Pitch deviations (``None`` for error-free gears): their cycle starts are the ``jump_ts``.
    pitch: eqx.AbstractVar[PitchDeviations | None]
    #: ``"t*"`` (dimensionless Eq. 7: lengths in ``x_st``, forces in ``P_N``) or ``"s"`` (SI: m, N, rad).
    time_unit: eqx.AbstractClassVar[str]
    #: How the pitch errors load the double-contact zone (one of ``rattlejax.PITCH_SHARING``): ``"lumped"`` (the
    #: paper; the drivelines) or ``"per_pair"``; it decides :meth:`transmission_error` and :attr:`has_jumps`.
    pitch_sharing: eqx.AbstractVar[str]
    #: How an ensemble's ``force_mean`` and ``force_rms`` average the mesh force: ``"time"`` (integrals over the
    #: window, integrated with the state: the drivelines, whose drive-flank impacts last less than a sample spacing,
    #: so that samples alias them) or ``"samples"`` (the statistics' samples, ``SAMPLES_PER_CYCLE`` per mesh cycle:
    #: the single-DOF gears, three samples per contact oscillation; within 1-2.4 % of the time average on the paper's
    #: Fig. 4 members).
    force_average: eqx.AbstractClassVar[str]

    @abc.abstractmethod
    def vector_field(self, t: Float[ArrayLike, ""], y: State, args=None) -> State:
        """Right-hand side of the first-order system."""

    @property
    @abc.abstractmethod
    def mesh_period(self) -> Float[Array, ""]:
        """Mesh period ``T_z`` in the model's time unit."""

    @property
    @abc.abstractmethod
    def excitation_period(self) -> Float[Array, ""]:
        """Period of the first excitation harmonic in the model's time unit."""

    @property
    @abc.abstractmethod
    def state_names(self) -> tuple[str, ...]:
        """Names of the state components, in order."""

    @abc.abstractmethod
    def mesh_force(self, t: Float[ArrayLike, ""], y: State) -> Float[Array, ""]:
        """Dynamic mesh force (elastic + damping) at ``(t, y)``."""

    @abc.abstractmethod
    def elastic_force(self, t: Float[ArrayLike, ""], y: State) -> Float[Array, ""]:
        """Elastic (tooth contact) part of :meth:`mesh_force`: zero while the teeth are apart."""

    @abc.abstractmethod
    def damping_force(self, t: Float[ArrayLike, ""], y: State) -> Float[Array, ""]:
        """Mesh damping part of :meth:`mesh_force` (acting at all times or in contact only, ``damping_mode``)."""

    @abc.abstractmethod
    def mesh_deflection(self, t: Float[ArrayLike, ""], y: State) -> Float[Array, ""]:
        """Mesh deflection ``x + e(t)`` whose sign decides contact: > 0 drive flank, < -backlash back flank."""

    @abc.abstractmethod
    def mesh_rate(self, t: Float[ArrayLike, ""], y: State) -> Float[Array, ""]:
        """Relative velocity of the flanks along the line of action, ``d/dt`` of :meth:`mesh_deflection` between
        the pitch-error jumps (the one definition that impact speeds and energies use)."""

    @property
    @abc.abstractmethod
    def backlash_gap(self) -> Float[Array, ""]:
        """Backlash in the unit of :meth:`mesh_deflection`."""

    @property
    @abc.abstractmethod
    def tooth_counts(self) -> tuple[int, int | None]:
        """``(z1, z2)``: pinion and wheel tooth numbers (``z2`` is ``None`` where the model does not carry the
        wheel, Eq. 6 / Eq. 7)."""

    @abc.abstractmethod
    def natural_frequencies(self) -> dict[str, float]:
        """Linear natural frequencies in cycles per model time unit (``f*`` for Eq. 7, Hz otherwise), labelled
        (``"f_n"`` for the single-DOF models, ``"mode1".."modeN"`` for the drivelines): the lines a spectrum
        is read against (:func:`rattlejax.reference_lines`)."""

    @abc.abstractmethod
    def with_pitch(self, pitch: PitchDeviations | None) -> "AbstractRattleModel":
        """A copy with the pitch deviations replaced (``None`` for error-free gears)."""

    # --- derived, final ---------------------------------------------------------------------------------------
    @property
    def is_dimensionless(self) -> bool:
        """Whether the model integrates in the paper's dimensionless time ``t*`` (Eq. 7)."""
        return self.time_unit == "t*"

    def transmission_error(self, t: Float[ArrayLike, "*t"]) -> Float[Array, "*t"]:
        """Transmission error ``e(t)`` of the pitch deviations, in the unit of :meth:`mesh_deflection`: the cycle's
        pair error (``pitch_sharing = "lumped"``) or the stiffness-weighted error of the pairs in contact
        (``"per_pair"``, :func:`rattlejax._kernels.load_sharing.shared_error`)."""
        return transmission_error(self.pitch, t, self.mesh_period, self.pitch_sharing, self.stiffness)

    def time_scale(self, unit: str) -> float:
        """Model time units per ``unit``: 1 for ``"time"``, the mesh period for ``"mesh"``, the excitation
        period for ``"excitation"`` (the one conversion every entry point uses for spans given in periods)."""
        if unit not in SPAN_UNITS:
            raise ValueError(f"unit = {unit!r} is not allowed: choose one of {SPAN_UNITS}")
        if unit == "time":
            return 1.0
        return float(self.mesh_period if unit == "mesh" else self.excitation_period)

    def cycles_spanned(self, t0: float, t1: float, spare: int = 2) -> int:
        """Number of mesh cycles whose breakpoints a solve over ``[t0, t1]`` needs (static): the cycles
        touched plus ``spare`` (the cycle of ``t0`` itself and one past ``t1``, where the stopping step ends)."""
        period = float(self.mesh_period)
        return int(math.floor(t1 / period) - math.floor(t0 / period)) + spare

    def rest_state(self) -> State:
        """State at rest in the contact position (all displacements and rates 0)."""
        return jnp.zeros((len(self.state_names),))

    @property
    def has_jumps(self) -> bool:
        """Whether the vector field jumps at mesh-cycle boundaries: exact pitch deviations, lumped (with
        ``"per_pair"`` a pair enters and leaves mesh with zero stiffness, so the force is continuous in time)."""
        return self.pitch is not None and self.pitch_sharing == "lumped"

    def breakpoint_times(self, first_cycle, n_cycles: int):
        """Kink and jump times of cycles ``first_cycle .. first_cycle + n_cycles - 1`` (traced, static count).

        Returns ``(kinks, jumps)``: ``kinks`` of shape ``(n_cycles * n_kinks,)`` (stiffness breakpoints inside
        the cycles) and ``jumps`` of shape ``(n_cycles,)`` (cycle starts ``n T_z``, exactly as
        :func:`rattlejax._kernels.mesh_cycle.cycle_index` compares them).
        """
        period = self.mesh_period
        n = first_cycle + jnp.arange(n_cycles, dtype=jnp.result_type(period))
        starts = n * period
        phases = self.stiffness.kink_phases()
        kinks = (starts[:, None] + phases[None, :] * period).reshape(-1)
        return kinks, starts
