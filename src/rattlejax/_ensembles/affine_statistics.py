"""The ensemble statistics of :func:`rattlejax.member_statistics`, computed by the affine engine.

Same definitions, same samples: the statistics of ``member_statistics`` are taken over ``SAMPLES_PER_CYCLE``
states per mesh cycle, from the start of cycle ``transient_cycles + 1`` over ``n_segments * cycles_per_segment``
cycles (the last sample, the end of the window, excluded); the Poincare samples are the states at the cycle
starts of that window. The affine engine's grid ends a step on every one of those sample times
(:func:`rattlejax._solver.affine_maps.cycle_grid`), so its samples are the exact states there, and the
statistics below are those of the same samples: deflection ``d = z + e_n`` (the cycle starting at a sample's
time owns it), force ``k(t) F(d) + 2 zeta z' chi`` (``chi = 1``, or the contact indicator for
``damping_mode = "contact"``), impacts and losses as transitions between consecutive samples (the first sample
compared with a virtual previous one in drive contact, as ``member_statistics`` does). Differences to the
diffrax path are the diffrax path's own integration error (and, for chaotic members, its amplification).

Result codes: ``result = AFFINE_RESULT_BASE + code`` for a member the engine flags (``code`` the bit flags of
:mod:`rattlejax._solver.affine_engine`), 0 otherwise; the diffrax path's codes stay below ``AFFINE_RESULT_BASE``.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._solver.affine_engine import (CODE_NONFINITE, CODE_OVERFLOW, CODE_UNRESOLVED, engine_setup, shared_groups)
from .._solver.affine_stream import stream_affine
from .._solver.member_devices import leaf_member_axes
from .._solver.member_engine import run_members
from .._solver.member_setup import member_setup
from .._kernels.stiffness import SatoStiffness
from .sample_statistics import (accumulate, flag_message, init_sums, outputs, run_padded,
                                stiffness_between)

#: padding factor of the shared engine's groups above which :func:`affine_chunk` uses the per-member engine
PER_MEMBER_PADDING = 4

#: offset of the affine engine's result codes in an ensemble's ``result`` variable
AFFINE_RESULT_BASE = 64


def affine_result_message(result: int) -> str:
    """The reason of an ensemble ``result`` code at or above ``AFFINE_RESULT_BASE``."""
    return flag_message(int(result) - AFFINE_RESULT_BASE, "affine", {
        CODE_OVERFLOW: "crossing buffer full after max_passes (raise capacity)",
        CODE_UNRESOLVED: "more crossings in one step than max_iterations", CODE_NONFINITE: "non-finite state"})


class StatisticsObserver(eqx.Module):
    """Accumulates the ``member_statistics`` sums over the samples ``start <= index < stop`` and keeps the
    states at the cycle starts ``start, start + spc, ...`` (the first ``n_poincare``)."""

    eta: jax.Array  # (B,)
    zeta: jax.Array  # scalar
    h: jax.Array  # the sample spacing T_z / spc: scalar, or (B,) for the per-member engine
    stiffness: object  # the members' shared Eq. 8 (or constant) stiffness kernel
    contact_damping: bool = eqx.field(static=True)
    # the window, traced (int32 scalars): a run with another transient or duration does not recompile
    start: jax.Array
    stop: jax.Array
    spc: int = eqx.field(static=True)
    n_poincare: int = eqx.field(static=True)

    def init(self, b: int) -> dict:
        return init_sums(b, self.n_poincare, 2)

    def member_axes(self, acc: dict):
        """The member axis of this observer's array leaves (``eta``; ``zeta`` when per member) and of ``acc``'s,
        for splitting a run across devices (:mod:`rattlejax._solver.member_devices`)."""
        mine = leaf_member_axes(self)
        return mine, {k: (1 if k == "poincare" else 0) for k in acc}

    def __call__(self, acc, z, v, e, k, index, is_sample):
        count = is_sample & (index >= self.start) & (index < self.stop)
        d = z + e
        drive = d > 0
        back = d < -self.eta
        chi = (drive | back).astype(d.dtype) if self.contact_damping else 1.0
        f = self._elastic(d, k) + 2.0 * self.zeta * v * chi
        # between samples too (sample_statistics.accumulate): z and z' are continuous, e_n constant over a cycle
        k_at = stiffness_between(self.stiffness, index, self.h, self.spc)
        return accumulate(acc, d, f, self.eta, jnp.stack([z, v], -1), count, index, start=self.start, spc=self.spc,
                          n_poincare=self.n_poincare, between=(z, v, e, k_at, self.h, self._elastic),
                          is_sample=is_sample)

    def _elastic(self, d, k):
        return k * jnp.where(d > 0, d, jnp.where(d < -self.eta, d + self.eta, 0.0))


def affine_member_statistics(models, transient_cycles: int, n_segments: int, cycles_per_segment: int, *,
                             samples_per_cycle: int, n_poincare: int = 0, capacity: int | None = None,
                             max_passes: int = 8, devices: int | None = None) -> dict:
    """The outputs of :func:`rattlejax.member_statistics` (``STAT_NAMES``, ``result``, ``finite``, ``poincare``)
    for a batch of ``B`` members (stacked, sharing the affine engine's shared coefficients), from rest, by the
    affine engine, split across ``devices`` local devices (default all; :mod:`rattlejax._solver.member_devices`).
    Host arrays ``(B,)`` (``poincare`` ``(B, n_poincare, 2)``)."""
    st = engine_setup(models)
    b, spc = st.b, int(samples_per_cycle)
    obs, n_cycles = _observer(st, transient_cycles, n_segments * cycles_per_segment, spc, n_poincare)
    carry, acc = stream_affine(st, np.zeros((b, 2)), n_cycles, obs, obs.init(b), samples_per_cycle=spc,
                               capacity=capacity, max_passes=max_passes, devices=devices)
    return _outputs(carry, acc, n_segments * cycles_per_segment * spc, n_poincare)


def _observer(st, transient_cycles: int, window_cycles: int, spc: int, n_poincare: int):
    """The statistics observer of a run from rest (the transient, one spare cycle, then ``window_cycles`` averaged)
    for either engine's setup (``eta``, ``zeta`` per member or shared, ``gap_damping``), and the run's cycles."""
    n_cycles = transient_cycles + 1 + window_cycles
    obs = StatisticsObserver(jnp.asarray(st.eta), jnp.asarray(st.zeta), jnp.asarray(st.period) / spc, st.stiffness,
                             not st.gap_damping,
                             jnp.asarray((transient_cycles + 1) * spc, jnp.int32),
                             jnp.asarray(n_cycles * spc, jnp.int32), spc, int(n_poincare))
    return obs, n_cycles


def _outputs(carry, acc, n_samples: int, n_poincare: int) -> dict:
    """The statistics dictionary from the engine carry and the observer's sums."""
    # carry = (z, v, code, crossings, multi, grazing, buffered, passes_max), both affine engines
    return outputs(acc, carry[2], n_samples, n_poincare, result_base=AFFINE_RESULT_BASE, nonfinite=CODE_NONFINITE,
                   counters={"engine_crossings": carry[3], "engine_grazing": carry[5]})


def member_engine_statistics(models, transient_cycles: int, n_segments: int, cycles_per_segment: int, *,
                             samples_per_cycle: int, n_poincare: int = 0, capacity: int | None = None,
                             max_passes: int = 8, devices: int | None = None) -> dict:
    """:func:`affine_member_statistics` for members that may each have their own ``zeta``, ``nu``, ``mean_force``
    and forcing (sharing the stiffness), in one batch of the per-member engine
    (:mod:`rattlejax._solver.member_engine`): the same samples (each member's own mesh cycles, ``samples_per_cycle``
    per cycle, every one a step end), the same statistics and result codes."""
    st = member_setup(models)
    b, spc = st.b, int(samples_per_cycle)
    obs, n_cycles = _observer(st, transient_cycles, n_segments * cycles_per_segment, spc, n_poincare)
    carry, acc = run_members(st, np.zeros((b, 2)), n_cycles, steps_per_mesh=spc, samples_per_cycle=spc,
                             observer=obs, obs0=obs.init(b), capacity=capacity, max_passes=max_passes,
                             devices=devices)
    return _outputs(carry, acc, n_segments * cycles_per_segment * spc, n_poincare)


def _stiffness_groups(models) -> list:
    """Index arrays of the members that share the stiffness (the per-member engine's one shared coefficient)."""
    st = models.stiffness
    leaf = st.eps_alpha if isinstance(st, SatoStiffness) else st.value
    b = int(np.shape(models.eta)[0])
    vals = np.broadcast_to(np.asarray(leaf, dtype=np.float64).reshape(-1), (b,))
    _, inverse = np.unique(vals, return_inverse=True)
    inverse = inverse.reshape(-1)
    return [np.flatnonzero(inverse == g) for g in range(int(inverse.max()) + 1)]


def affine_chunk(models, transient_cycles: int, n_segments: int, cycles_per_segment: int, *,
                 samples_per_cycle: int, n_poincare: int, width: int, on_group=None,
                 per_member: bool | None = None, devices: int | None = None) -> dict:
    """:func:`affine_member_statistics` for stacked members (leading axis ``B``) that may differ in the engine's
    shared coefficients (a grid over ``zeta``, ``nu``, forcing). Members sharing every coefficient run in the shared
    engine, in batches padded to ``width`` members (one compiled shape per run). When the coefficients split the
    members into groups smaller than ``width`` (a Monte Carlo or a grid over ``zeta``, ``nu``, forcing: each group
    would be a padded batch of its own), the members sharing the stiffness run instead in batches of ``width`` of
    the per-member engine (:func:`member_engine_statistics`), when the padded groups would cost more than
    ``PER_MEMBER_PADDING`` times the members. ``per_member`` forces the choice (None: as described). ``devices``:
    local devices either engine splits each batch across (default all).
    Returns host arrays in the members' order."""
    b = int(np.shape(models.eta)[0])
    out: dict = {}

    def run(idx, fn, **kw):
        run_padded(models, idx, width, lambda batch: fn(batch, transient_cycles, n_segments, cycles_per_segment,
                                                        samples_per_cycle=samples_per_cycle, n_poincare=n_poincare,
                                                        **kw), out, on_group=on_group)

    groups = shared_groups(models)
    # the shared engine's work with the padding of every group, against one padded set of batches: the per-member
    # engine costs a few times the shared engine per member-step (its tables are per member, measured in
    # benchmarks/peers_members.py), so it takes over only where the padding wastes more than that
    padded = sum(-(-g.size // width) * width for g in groups)
    use_members = per_member if per_member is not None else padded > PER_MEMBER_PADDING * max(b, width)
    for idx in (_stiffness_groups(models) if use_members else groups):
        run(idx, member_engine_statistics if use_members else affine_member_statistics, devices=devices)
    return out


__all__ = ["affine_chunk", "AFFINE_RESULT_BASE", "StatisticsObserver", "affine_member_statistics", "affine_result_message",
           "member_engine_statistics"]
