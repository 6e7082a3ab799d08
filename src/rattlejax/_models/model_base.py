"""The interface every rattlejax model implements, and what the solver needs from it."""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp

from .._typing import Array, ArrayLike, Float, State


class AbstractRattleModel(eqx.Module):
    """A gear-rattle model: an ODE ``dy/dt = f(t, y)`` with a periodic mesh and a periodic excitation.

    Subclasses define the vector field, their time unit (dimensionless ``t*`` or seconds) and the mesh force.
    The solver asks a model for its mesh period (to place stiffness breakpoints and mesh-cycle boundaries as
    ``step_ts`` / ``jump_ts``) and its excitation period (to express spans in excitation periods).
    """

    # Subclasses provide ``stiffness`` (an AbstractMeshStiffness) and ``pitch`` (PitchDeviations or None),
    # as fields or properties: the solver reads them to place breakpoints.
    # (no annotations here: they would make fields, and the drivelines provide both as properties)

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

    def rest_state(self) -> State:
        """State at rest in the contact position (all displacements and rates 0)."""
        return jnp.zeros((len(self.state_names),))

    @property
    def has_jumps(self) -> bool:
        """Whether the vector field jumps at mesh-cycle boundaries (exact pitch deviations)."""
        return self.pitch is not None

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
