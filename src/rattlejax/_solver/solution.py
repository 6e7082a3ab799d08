"""The result of a solve: saved states, per-member solver status, and derived quantities."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._models.model_base import AbstractRattleModel
from .._typing import Array, Bool, Float, Int


class Solution(eqx.Module):
    """Saved trajectory of one model (or of a batch: every array then has the batch as leading axes).

    Attributes:
        ts: save times, shape ``(..., n_save)``, in the model's time unit.
        ys: saved states, shape ``(..., n_save, n_state)``; entries after a failure are ``inf``/``nan``.
        model: the model that was solved.
        result: diffrax ``RESULTS`` code per member (0 = success), shape ``(...)``.
        num_steps, num_accepted_steps, num_rejected_steps: step counts per member.
        solver: the solver's name.
    """

    ts: Float[Array, "... n_save"]
    ys: Float[Array, "... n_save n_state"]
    model: AbstractRattleModel
    result: Int[Array, "..."]
    num_steps: Int[Array, "..."]
    num_accepted_steps: Int[Array, "..."]
    num_rejected_steps: Int[Array, "..."]
    solver: str = eqx.field(static=True)

    @property
    def finite(self) -> Bool[Array, "..."]:
        """Whether every saved value of the member is finite."""
        return jnp.all(jnp.isfinite(self.ys), axis=(-2, -1))

    @property
    def success(self) -> Bool[Array, "..."]:
        """Solver reported success and every saved value is finite."""
        return (self.result == 0) & self.finite

    def messages(self) -> list[str]:
        """One human-readable status line per failed member (empty when all succeeded)."""
        codes = np.atleast_1d(np.asarray(self.result))
        finite = np.atleast_1d(np.asarray(self.finite))
        out = []
        bad = None
        for idx in np.ndindex(codes.shape):
            code, ok = int(codes[idx]), bool(finite[idx])
            if code != 0:
                bad = self.nonfinite_parameters() if bad is None else bad
                # a NaN parameter makes every error estimate NaN: the controller rejects every step and the solve
                # ends at the step limit, whose advice (raise max_steps) would be wrong
                why = (f"non-finite model parameter(s) {', '.join(bad)}; the solver could not take a step"
                       if bad else _result_message(code))
                out.append(f"member {idx if codes.ndim > 1 else idx[0]}: {why}")
            elif not ok:
                out.append(f"member {idx if codes.ndim > 1 else idx[0]}: non-finite values in the solution")
        return out

    def nonfinite_parameters(self) -> list[str]:
        """The model's parameter paths (as ``jax.tree_util.keystr`` writes them) holding a NaN or infinite value,
        in any member."""
        out = []
        for path, leaf in jax.tree_util.tree_flatten_with_path(self.model)[0]:
            if eqx.is_inexact_array(leaf) and not bool(jnp.all(jnp.isfinite(leaf))):
                out.append(jax.tree_util.keystr(path))
        return out

    def mesh_force(self) -> Float[Array, "... n_save"]:
        """Dynamic mesh force at the save times (units of the model: ``P_N`` for Eq. 7, N for Eq. 6)."""
        return self._map(lambda m, t, y: m.mesh_force(t, y))

    def mesh_deflection(self) -> Float[Array, "... n_save"]:
        """Mesh deflection ``x + e(t)`` at the save times."""
        return self._map(lambda m, t, y: m.mesh_deflection(t, y))

    def mesh_rate(self) -> Float[Array, "... n_save"]:
        """Relative flank velocity along the line of action at the save times (the model's ``mesh_rate``)."""
        return self._map(lambda m, t, y: m.mesh_rate(t, y))

    def elastic_force(self) -> Float[Array, "... n_save"]:
        """Elastic (tooth contact) part of the mesh force at the save times."""
        return self._map(lambda m, t, y: m.elastic_force(t, y))

    def damping_force(self) -> Float[Array, "... n_save"]:
        """Mesh damping part of the mesh force at the save times."""
        return self._map(lambda m, t, y: m.damping_force(t, y))

    def _map(self, fn):
        per_time = jax.vmap(fn, in_axes=(None, 0, 0))
        batch_ndim = self.ts.ndim - 1
        f = per_time
        for _ in range(batch_ndim):
            f = eqx.filter_vmap(f)
        return f(self.model, self.ts, self.ys)


def _result_message(code: int) -> str:
    import diffrax

    try:
        return str(diffrax.RESULTS._index_to_message[code])
    except (AttributeError, IndexError, KeyError):
        return f"solver failed with diffrax result code {code}"
