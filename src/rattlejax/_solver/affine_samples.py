"""States sampled ``samples_per_cycle`` times per mesh cycle by the affine engine: the affine counterpart of
:func:`rattlejax._analysis.bifurcation.sample_cycles` (bifurcation diagrams, regime maps).

The engine's steps end on every sample time (:func:`rattlejax._solver.affine_maps.cycle_grid`), so the samples
are its exact step-end states. Members that differ in the engine's shared coefficients (``zeta``, ``nu``, the
forcing; e.g. a bifurcation diagram against ``zeta``) run as separate engine batches
(:func:`rattlejax._solver.affine_engine.shared_groups`).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .affine_engine import engine_setup, shared_groups
from .affine_stream import stream_affine


class SampleObserver(eqx.Module):
    """Keeps the states ``(z, z')``, the transmission error and the stiffness at the samples ``start <= index <
    start + n`` (absolute sample indices ``n_cycle * samples_per_cycle + j``)."""

    start: jax.Array  # scalar int (traced: continuation runs share one compilation)
    n: int = eqx.field(static=True)

    def init(self, b: int) -> dict:
        nan = jnp.full((self.n, b), jnp.nan)
        return dict(z=nan, v=nan, e=nan, k=jnp.full((self.n,), jnp.nan))

    def member_axes(self, acc: dict):
        """Member axes for a run split across devices: the samples ``(n, B)``; ``k`` and ``start`` are shared."""
        return jax.tree_util.tree_map(lambda x: None, self), dict(z=1, v=1, e=1, k=None)

    def __call__(self, acc, z, v, e, k, index, is_sample):
        m = index - self.start
        slot = jnp.where(is_sample & (m >= 0) & (m < self.n), m, self.n)  # out of range: dropped
        return dict(z=acc["z"].at[slot].set(z, mode="drop"), v=acc["v"].at[slot].set(v, mode="drop"),
                    e=acc["e"].at[slot].set(e, mode="drop"), k=acc["k"].at[slot].set(k, mode="drop"))


def _take(models, idx):
    return jax.tree_util.tree_map(lambda x: x[idx] if eqx.is_array(x) else x, models)


def affine_sample_cycles(models, y0, first_cycle: int, transient_cycles: int, n_cycles: int, *,
                         samples_per_cycle: int) -> dict:
    """Integrate stacked members (leading axis ``B``) from ``y0`` (``(B, 2)``) at the start of ``first_cycle``
    over ``transient_cycles`` unsaved cycles, then keep ``samples_per_cycle`` samples per cycle over ``n_cycles``
    cycles plus the final state (``n_cycles * samples_per_cycle + 1`` samples, as ``sample_cycles``).

    Returns host arrays: ``ts`` ``(S,)``, ``ys`` ``(B, S, 2)``, ``deflection`` ``(B, S)`` (``z + e_n``, the cycle
    starting at a sample owns it), ``stiffness`` ``(S,)``, ``code`` ``(B,)`` (the engine's result bit flags)."""
    spc = int(samples_per_cycle)
    b = int(np.shape(models.eta)[0])
    n_keep = n_cycles * spc + 1
    total = transient_cycles + n_cycles
    start = (first_cycle + transient_cycles) * spc
    y0 = np.broadcast_to(np.asarray(y0, dtype=np.float64), (b, 2))
    ys = np.full((b, n_keep, 2), np.nan)
    defl = np.full((b, n_keep), np.nan)
    k_all = np.full(n_keep, np.nan)
    code = np.zeros(b, np.int32)
    period = None
    for idx in shared_groups(models):
        part = _take(models, jnp.asarray(idx))
        st = engine_setup(part)
        period = st.period
        obs = SampleObserver(jnp.asarray(start, jnp.int32), n_keep)
        carry, acc = stream_affine(st, y0[idx], total, obs, obs.init(idx.size), samples_per_cycle=spc,
                                   first_cycle=first_cycle)
        z, v, e, k = (np.asarray(acc[n]) for n in ("z", "v", "e", "k"))
        if transient_cycles == 0:  # the first sample is the initial state (no step ends there)
            z[0], v[0] = y0[idx, 0], y0[idx, 1]
            e[0] = st.errors(first_cycle + 1)[first_cycle]
        ys[idx] = np.stack([z.T, v.T], -1)
        defl[idx] = (z + e).T
        k_all = k
        code[idx] = np.asarray(carry[2])
    ts = (first_cycle + transient_cycles + np.arange(n_keep) / spc) * period
    if transient_cycles == 0:
        k_all = k_all.copy()
        k_all[0] = k_all[-1]  # Eq. 8 at a cycle start equals its value at the cycle end
    return dict(ts=ts, ys=ys, deflection=defl, stiffness=k_all, code=code)


__all__ = ["SampleObserver", "affine_sample_cycles"]
