"""Ensembles: parameter grids times random pitch-deviation realisations, chunked, streamed, resumable.

Layers: :func:`run_ensemble` validates on the host, lays out the members, and runs them chunk by chunk; each
chunk is one jitted, vmapped call of :func:`member_statistics` (sharded over the local devices with
``jax.shard_map`` when there are several). Each finished chunk is written to the store at once, so an
interrupted run resumes and computes only the chunks that are missing.

Memory: the statistics are accumulated over segments of mesh cycles (a ``lax.scan``), so a member's memory does
not grow with the simulated horizon; Poincare samples, when asked for, are kept up to a bound.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
import socket
import sys
import threading
import time
import uuid
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._analysis.bifurcation import SAMPLES_PER_CYCLE, sample_cycles
from .affine_statistics import AFFINE_RESULT_BASE, affine_chunk, affine_result_message
from .sample_statistics import hermite, hermite_extremes
from .driveline_statistics import DRIVELINE_RESULT_BASE, driveline_chunk, driveline_result_message
from .._solver.affine_engine import resolve_engine
from .._solver.batching import stack_trees
from .._solver.driveline_engine import REDO_TOLERANCE_FACTOR
from .._models.model_base import AbstractRattleModel
from .._paths import check_points, setter, tooth_counts, with_pitch
from .._kernels.pitch import PitchDeviations
from .._solver.solve import SolverSettings, check_model, solver_settings
from .._validation import (check_choice, check_int, check_nonnegative, check_positive, check_writable_folder,
                           finite_float, host_memory_bytes)

STAT_NAMES = (
    "deflection_min", "deflection_max", "deflection_mean", "deflection_rms",
    "force_min", "force_max", "force_mean", "force_rms",
    "drive_losses", "drive_impacts", "back_impacts", "fraction_gap", "fraction_back",
)
#: what each statistic is (the dataset variable's ``units`` follow from the kind and the model: x_st and P_N for
#: Eq. 7, m and N for the SI models): over the averaging window, from 32 samples per mesh cycle; the extremes and
#: impacts also between the samples (sample_statistics.accumulate: measured 3.6 % low on average on the paper's
#: chaotic Fig. 4 members, 6.1 % from the samples alone; benchmarks/peak_sampling.py)
STAT_MEANINGS = {
    "deflection_min": ("length", "smallest mesh deflection x + e"),
    "deflection_max": ("length", "largest mesh deflection x + e"),
    "deflection_mean": ("length", "mean mesh deflection x + e"),
    "deflection_rms": ("length", "RMS mesh deflection x + e"),
    "force_min": ("force", "smallest dynamic mesh force"),
    "force_max": ("force", "largest dynamic mesh force (peak force)"),
    "force_mean": ("force", "mean dynamic mesh force"),
    "force_rms": ("force", "RMS dynamic mesh force"),
    "drive_losses": ("count", "drive-flank contact losses in the window (leaving x + e > 0: between samples, or "
                              "inside an interval by its interpolant)"),
    "drive_impacts": ("count", "drive-flank impacts in the window (entering x + e > 0: between samples, or inside "
                               "an interval by its interpolant)"),
    "back_impacts": ("count", "back-flank impacts in the window (entering x + e < -backlash: between samples, or "
                              "inside an interval by its interpolant)"),
    "fraction_gap": ("fraction", "fraction of the window's samples in the backlash gap"),
    "fraction_back": ("fraction", "fraction of the window's samples on the back flank"),
}
#: the fast engines' per-member counters over the whole run (transient included), stored with the statistics: name
#: -> description (the dataset variable's ``description`` attribute). Grazing is counted, never dropped (issue 16).
ENGINE_COUNTERS = {
    "affine": {
        "engine_crossings": "backlash branch changes (contact <-> gap) located by the affine engine",
        "engine_grazing": "of these, crossings found only by the grazing test (no sign change at any interpolation "
                          "node: the member entered and left a branch inside one node interval)",
    },
    "driveline": {
        "engine_redone_steps": "grid steps redone adaptively (a contact, clutch stage or friction sign change, "
                               "or a failed error test)",
        "engine_grazed_steps": "of these, grid steps with both ends in one smooth piece but a Runge-Kutta stage "
                               "in another (a double crossing inside the step: a graze), redone, never accepted",
    },
}


def engine_settings(engine: str, rtol: float) -> dict:
    """What a fast engine uses of the ``SolverSettings`` (whose method, and for the affine engine tolerances, are
    diffrax's), and which of its fields it ignores; empty for diffrax. Stored as the dataset's ``engine_settings``
    attribute (JSON)."""
    if engine == "driveline":
        return {"step": "Prince-Dormand 8(7) on a grid of 32 steps per mesh period through every sample time and "
                        "stiffness kink; member-steps that change a smooth piece or fail the error test redone "
                        "adaptively",
                "rtol": float(rtol), "redo_rtol": REDO_TOLERANCE_FACTOR * float(rtol),
                "unused": ["method", "atol", "max_steps"]}
    if engine == "affine":
        return {"step": "exact affine step maps (no tolerance)", "unused": ["method", "rtol", "atol", "max_steps"]}
    return {}


@dataclasses.dataclass(frozen=True)
class PitchSampler:
    """How each realisation's pitch deviations are drawn (units of the model: ``x_st`` for Eq. 7).

    ``kind="uniform"``: ``|x_p| < pinion``, ``|x_w| < wheel``; ``kind="gaussian"``: standard deviations
    ``pinion``, ``wheel`` (``remove_mean`` subtracts each gear's sample mean). Realisation ``r`` uses
    ``jax.random.fold_in(jax.random.key(seed), r)``: the same ``r`` gives the same deviations whatever the
    number of members, chunk size or device count.

    ``antithetic=True`` (variance reduction): realisations ``2k`` and ``2k + 1`` are an antithetic pair, drawn
    from the key of ``k`` with the second negated (both distributions are symmetric, so each member keeps the
    same marginal distribution). Estimators must then treat pairs as the independent samples
    (:func:`rattlejax.mean_ci` with ``antithetic=True``; :class:`rattlejax.MonteCarloReport` does).
    """

    kind: str
    pinion: float
    wheel: float
    z2: int
    remove_mean: bool = False
    antithetic: bool = False

    def __post_init__(self):
        check_choice("pitch kind", self.kind, ("uniform", "gaussian"))
        for name in ("pinion", "wheel"):  # one bound or sigma per gear (a per-tooth array failed later, in a solve)
            finite_float(f"PitchSampler {name} (one {'bound' if self.kind == 'uniform' else 'sigma'} per gear)",
                         getattr(self, name))
        check_nonnegative("pinion", self.pinion)
        check_nonnegative("wheel", self.wheel)
        check_int("z2", self.z2, lower=1)

    def draw(self, key, z1: int) -> PitchDeviations:
        if self.kind == "uniform":
            return PitchDeviations.uniform(key, z1, self.z2, self.pinion, self.wheel)
        return PitchDeviations.gaussian(key, z1, self.z2, self.pinion, self.wheel, remove_mean=self.remove_mean)

    def realisation(self, seed: int, r: int, z1: int) -> PitchDeviations:
        """The deviations of realisation ``r`` (``r >= 0``) under master seed ``seed``."""
        if not self.antithetic:
            return self.draw(realisation_key(seed, r), z1)
        p = self.draw(realisation_key(seed, r // 2), z1)
        return p if r % 2 == 0 else PitchDeviations(-p.pinion, -p.wheel, width=p.width)


def pitch_deviation_scale(pitch: PitchSampler) -> float:
    """The largest mesh error ``e = x_p - x_w`` a sampler draws in practice: ``pinion + wheel`` (uniform), three
    standard deviations of the difference (gaussian)."""
    if pitch.kind == "uniform":
        return float(pitch.pinion + pitch.wheel)
    return 3.0 * math.hypot(pitch.pinion, pitch.wheel)


def warn_if_pitch_exceeds_backlash(pitch: PitchSampler | None, models) -> None:
    """A ``UserWarning`` when the pitch deviations exceed the smallest backlash gap of ``models``: the sampler's
    (:func:`pitch_deviation_scale`) or, without a sampler, a model's own (``max |x_p| + max |x_w|``). Real pitch errors are microns
    against a backlash of a tenth of a millimetre, so this is most often a length in another unit (micrometres given
    as metres to an SI model, or as ``x_st`` multiples to Eq. 7; a deviation too small by a unit mistake is not
    caught). Attributed to this function's caller inside rattlejax (one location), so a run that plans twice (the
    CLI checks first) warns once."""
    import warnings

    gap = min(float(np.min(np.asarray(m.backlash_gap))) for m in models)
    found = []
    if pitch is not None:
        found.append((pitch_deviation_scale(pitch), "pinion + wheel" if pitch.kind == "uniform" else "3 sigma"))
    # a sampler replaces the models' own deviations in every member: only without one do they run
    own = [float(np.max(np.abs(np.asarray(m.pitch.pinion))) + np.max(np.abs(np.asarray(m.pitch.wheel))))
           for m in models if m.pitch is not None] if pitch is None else []
    if own:
        found.append((max(own), "the model's max |x_p| + max |x_w|"))
    scale, what = max(found, default=(0.0, ""))
    if scale > gap:
        warnings.warn(f"pitch deviations up to {scale:.4g} ({what}) exceed the backlash gap {gap:.4g} (both in the "
                      f"model's length unit: x_st for Eq. 7, m for the SI models): pitch errors alone would close "
                      f"the gap; check their unit", UserWarning, stacklevel=2)


def realisation_key(seed: int, r):
    return jax.random.fold_in(jax.random.key(seed), r)


def _between_samples(model, ts, ys, gap, *, last):
    """The interior extremes between consecutive samples ``ts`` ``(n + 1,)``, ``ys`` ``(n + 1, n_state)`` of one
    segment (the last sample is the next segment's first), as the fast engines' observers take them
    (:func:`rattlejax._ensembles.sample_statistics.accumulate`): per interval whose two ends are in one branch
    (drive contact, gap, back contact), the smallest and largest deflection of the cubic Hermite interpolant of the
    deflection (its rate: the jvp along the field; at the interval's end the left limit, which takes the interval's
    own pitch error) and the elastic force there (the state by the cubic Hermite interpolant of the states and
    fields); the window's last interval (``last``: traced bool, this is the window's last segment) is left out, as
    the observers leave out the interval ending at the window's end. Returns ``(lo, hi, force_lo, force_hi,
    brief, brief_back)``: the four ``(n,)`` (``+-inf`` where no interior extreme counts) and the contacts entered
    and left (or left and re-entered) inside an interval, drive and back flank."""
    fields = jax.vmap(model.vector_field)(ts, ys)
    eps = 1e-9 * model.mesh_period

    def defl_rate(t, y, fy):
        return jax.jvp(model.mesh_deflection, (t, y), (jnp.ones_like(t), fy))

    d_all = jax.vmap(model.mesh_deflection)(ts, ys)
    drive, back = d_all > 0, d_all < -gap
    d0, r0 = jax.vmap(defl_rate)(ts[:-1], ys[:-1], fields[:-1])
    d1, r1 = jax.vmap(defl_rate)(ts[1:] - eps, ys[1:], fields[1:])
    h = ts[1:] - ts[:-1]
    counted = jnp.ones(h.shape, bool).at[-1].set(jnp.logical_not(last))
    same = (drive[:-1] == drive[1:]) & (back[:-1] == back[1:]) & counted
    lo, hi = jnp.full_like(d0, jnp.inf), jnp.full_like(d0, -jnp.inf)
    flo, fhi, blo, bhi = lo, hi, lo, hi
    y0, y1, f0, f1 = ys[:-1], ys[1:], fields[:-1] * h[:, None], fields[1:] * h[:, None]
    for s, dv, valid in hermite_extremes(d0, r0, d1, r1, h):
        ok = valid & same
        sc = s[:, None]
        y_s = hermite(sc, y0, f0, y1, f1)
        # the engines take k_at(s) times their backlash kernel; this is the model's own elastic force at the
        # interpolated state (the same for the models the engines run)
        fe = jax.vmap(model.elastic_force)(ts[:-1] + s * h, y_s)
        lo, hi = jnp.where(ok, jnp.minimum(lo, dv), lo), jnp.where(ok, jnp.maximum(hi, dv), hi)
        inside = ok & ((dv > 0) == drive[:-1]) & ((dv < -gap) == back[:-1])  # as the observers: module docstring
        blo, bhi = jnp.where(inside, jnp.minimum(blo, dv), blo), jnp.where(inside, jnp.maximum(bhi, dv), bhi)
        flo, fhi = jnp.where(inside, jnp.minimum(flo, fe), flo), jnp.where(inside, jnp.maximum(fhi, fe), fhi)
    dr0, dr1, bk0, bk1 = drive[:-1], drive[1:], back[:-1], back[1:]
    brief = jnp.sum((~dr0 & ~dr1 & (hi > 0)) | (dr0 & dr1 & (lo <= 0)))
    brief_back = jnp.sum((~bk0 & ~bk1 & (lo < -gap)) | (bk0 & bk1 & (hi >= -gap)))
    return blo, bhi, flo, fhi, brief, brief_back


def member_statistics(model, y0, transient_cycles: int, n_segments: int, cycles_per_segment: int, rtol, atol,
                      *, n_poincare: int = 0, max_steps: int = 10_000_000, solver: str | None = None):
    """Traced: statistics of one member over ``n_segments * cycles_per_segment`` mesh cycles after
    ``transient_cycles``, with memory independent of the horizon. Returns a dict of scalars (``STAT_NAMES``,
    ``result``, ``finite``) plus ``poincare`` of shape ``(n_poincare, n_state)`` when asked. ``force_mean`` and
    ``force_rms`` are averages over the samples, or, for a model whose ``force_average`` is ``"time"`` (the
    drivelines), time averages over the window, the force integrated with the state (outside its error test)."""
    spm = SAMPLES_PER_CYCLE
    gap = model.backlash_gap
    _, ys0, res0 = sample_cycles(model, y0, 0.0, transient_cycles, 1, rtol, atol, max_steps=max_steps, solver=solver)
    y_start = ys0[-1]
    n_per = cycles_per_segment * spm
    zero = jnp.zeros((), dtype=float)
    init = dict(
        dmin=jnp.inf + zero, dmax=-jnp.inf + zero, dsum=zero, dsq=zero,
        fmin=jnp.inf + zero, fmax=-jnp.inf + zero, fsum=zero, fsq=zero,
        losses=zero, impacts=zero, back=zero, ngap=zero, nback=zero, prev_drive=jnp.asarray(True),
        prev_back=jnp.asarray(False), result=res0, finite=jnp.all(jnp.isfinite(y_start)),
        fint=zero, fsqint=zero,
    )
    timed = model.force_average == "time"

    def force_and_square(t, y):
        f = model.mesh_force(t, y)
        return jnp.stack([f, f * f])

    def segment(carry, k):
        acc, y = carry
        first = transient_cycles + 1.0 + k * cycles_per_segment
        if timed:
            ts, ys_all, q, res = sample_cycles(model, y, first, 0, cycles_per_segment, rtol, atol,
                                               max_steps=max_steps, solver=solver, integrand=force_and_square)
        else:
            ts, ys_all, res = sample_cycles(model, y, first, 0, cycles_per_segment, rtol, atol, max_steps=max_steps,
                                            solver=solver)
            q = jnp.zeros(2)
        ts_all = ts
        ts, ys, y_end = ts[:-1], ys_all[:-1], ys_all[-1]  # the last sample starts the next segment
        d = jax.vmap(model.mesh_deflection)(ts, ys)
        f = jax.vmap(model.mesh_force)(ts, ys)
        drive = d > 0
        back = d < -gap
        prev_d = jnp.concatenate([acc["prev_drive"][None], drive[:-1]])
        prev_b = jnp.concatenate([acc["prev_back"][None], back[:-1]])
        lo, hi, flo, fhi, brief, brief_back = _between_samples(model, ts_all, ys_all, gap, last=k == n_segments - 1)
        new = dict(
            dmin=jnp.minimum(acc["dmin"], jnp.minimum(d.min(), lo.min())),
            dmax=jnp.maximum(acc["dmax"], jnp.maximum(d.max(), hi.max())),
            dsum=acc["dsum"] + d.sum(), dsq=acc["dsq"] + (d**2).sum(),
            fmin=jnp.minimum(acc["fmin"], jnp.minimum(f.min(), flo.min())),
            fmax=jnp.maximum(acc["fmax"], jnp.maximum(f.max(), fhi.max())),
            fsum=acc["fsum"] + f.sum(), fsq=acc["fsq"] + (f**2).sum(),
            losses=acc["losses"] + jnp.sum(prev_d & ~drive) + brief,
            impacts=acc["impacts"] + jnp.sum(~prev_d & drive) + brief,
            back=acc["back"] + jnp.sum(~prev_b & back) + brief_back, ngap=acc["ngap"] + jnp.sum(~drive & ~back),
            nback=acc["nback"] + jnp.sum(back), prev_drive=drive[-1], prev_back=back[-1],
            result=jnp.maximum(acc["result"], res), finite=acc["finite"] & jnp.all(jnp.isfinite(ys)),
            fint=acc["fint"] + q[0], fsqint=acc["fsqint"] + q[1],
        )
        return (new, y_end), ys[::spm]

    (acc, _), poincare = jax.lax.scan(segment, (init, y_start), jnp.arange(n_segments, dtype=float))
    n = n_segments * n_per
    out = {
        "deflection_min": acc["dmin"], "deflection_max": acc["dmax"], "deflection_mean": acc["dsum"] / n,
        "deflection_rms": jnp.sqrt(acc["dsq"] / n), "force_min": acc["fmin"], "force_max": acc["fmax"],
        "force_mean": acc["fsum"] / n, "force_rms": jnp.sqrt(acc["fsq"] / n),
        "drive_losses": acc["losses"], "drive_impacts": acc["impacts"], "back_impacts": acc["back"],
        "fraction_gap": acc["ngap"] / n, "fraction_back": acc["nback"] / n,
        "result": acc["result"], "finite": acc["finite"],
    }
    if timed:  # the model's force_average: time averages over the window, from the integrals
        span = n_segments * cycles_per_segment * model.mesh_period
        out["force_mean"] = acc["fint"] / span
        out["force_rms"] = jnp.sqrt(jnp.maximum(acc["fsqint"] / span, 0.0))
    if n_poincare:
        out["poincare"] = poincare.reshape(-1, poincare.shape[-1])[:n_poincare]
    return out


@dataclasses.dataclass(frozen=True)
class _Layout:
    names: tuple[str, ...]
    values: tuple[np.ndarray, ...]
    n_real: int

    @property
    def shape(self):
        return tuple(v.size for v in self.values) + ((self.n_real,) if self.n_real else ())

    @property
    def size(self):
        return int(np.prod(self.shape)) if self.shape else 1

    def member(self, i: int):
        idx = np.unravel_index(i, self.shape) if self.shape else ()
        params = {n: float(v[j]) for n, v, j in zip(self.names, self.values, idx)}
        r = int(idx[-1]) if self.n_real else -1
        return params, r


def _build_member(model, setters, params, r, *, pitch, seed):
    m = model
    for name, value in params.items():
        m = setters[name](m, value)
    if pitch is not None:
        m = with_pitch(m, pitch.realisation(seed, r, tooth_counts(m)[0]))
    return m


def stack_models(models):
    """One batched model from a sequence of models of the same structure: every array leaf gets a leading member
    axis ``(B, ...)`` (static fields such as tooth counts must agree). The input of the vmapped layers and the fused
    engines (:func:`rattlejax.solve_affine`, :func:`rattlejax.solve_event_rk`)."""
    models = list(models)
    if not models:
        raise ValueError("models = [] is empty: stack at least one model")
    return stack_trees(models)


_stack = stack_models


def static_fields(tree, prefix: str = "") -> dict:
    """``{path: value}`` of every static field (``eqx.field(static=True)``) of the equinox modules in ``tree``, in
    field order: what ``jax.tree_util.tree_leaves`` leaves out."""
    out = {}
    if isinstance(tree, eqx.Module):
        for f in dataclasses.fields(tree):
            value = getattr(tree, f.name, None)
            path = f"{prefix}{f.name}"
            if f.metadata.get("static", False):
                out[path] = value if isinstance(value, (int, float, str, bool, type(None))) else repr(value)
            else:
                out.update(static_fields(value, path + "."))
    elif isinstance(tree, (list, tuple)):
        for i, v in enumerate(tree):
            out.update(static_fields(v, f"{prefix}{i}."))
    return out


def _config_hash(cfg: dict) -> str:
    return hashlib.sha256(json.dumps(cfg, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _sharded(fn, n_dev: int):
    """``fn`` (a vmapped function of a batched pytree) sharded over its leading axis across ``n_dev`` local
    devices with ``jax.shard_map`` on a mesh with an explicit axis (a jitted vmapped diffrax solve fed a sharded
    array otherwise fails). Returns ``(jitted function, placer)``; the placer puts a batch on the mesh."""
    if n_dev <= 1:
        return eqx.filter_jit(fn), lambda batch: batch
    from jax.sharding import AxisType, NamedSharding, PartitionSpec as P

    mesh = jax.make_mesh((n_dev,), ("members",), axis_types=(AxisType.Explicit,), devices=jax.local_devices()[:n_dev])
    sharding = NamedSharding(mesh, P("members"))
    # check_vma=False: equinox's runtime checks inside diffrax are not annotated for varying manual axes
    mapped = eqx.filter_jit(jax.shard_map(fn, mesh=mesh, in_specs=(P("members"), P(), P()), out_specs=P("members"),
                                          check_vma=False))
    place = lambda batch: jax.tree_util.tree_map(lambda x: jax.device_put(x, sharding) if eqx.is_array(x) else x, batch)
    return mapped, place


#: Members vmapped together (the vector width of the compiled member code). XLA's vectorised code rounds
#: differently from its code for one member, and a chaotic member amplifies that last bit (force_rms 0.563 vs
#: 0.498 for the same member at widths 1 and 4, measured); with the width fixed, a member's result does not
#: depend on the chunk size or the device count (each device runs its share in groups of this width). 32: on the
#: 2-core CPU, 96 members took 11.5 s in groups of 32 and 21.5 s in groups of 8 (one vmapped while loop per group).
DEFAULT_BATCH_WIDTH = 32


#: callables told the member count of every group that finishes (the progress bars of the running ensembles)
_GROUP_LISTENERS: list = []


def _group_done(result) -> None:
    for listener in list(_GROUP_LISTENERS):
        listener(int(np.size(result)))


@functools.lru_cache(maxsize=32)
def _chunk_runner(transient_cycles, n_segments, cycles_per_segment, n_poincare, max_steps, n_dev, method=None,
                  batch_width=1):
    """The jitted (and sharded) function of one group for one static configuration, built once per process so that
    repeated runs with the same structure reuse the compiled code; tolerances are traced arguments. It takes
    ``n_dev * batch_width`` members (``vmap`` over ``batch_width`` on each device; :func:`_compute_chunk` calls it
    once per group of a chunk); a batch of several groups per device runs them one after another (``lax.map``)."""

    def group_fn(group, rtol, atol):
        return jax.vmap(lambda m: member_statistics(m, m.rest_state(), transient_cycles, n_segments,
                                                    cycles_per_segment, rtol, atol, n_poincare=n_poincare,
                                                    max_steps=max_steps, solver=method))(group)

    def one_group(group, rtol, atol):
        out = group_fn(group, rtol, atol)
        jax.debug.callback(_group_done, out["result"])  # progress inside a chunk (after this group's solves)
        return out

    def chunk_fn(batch, rtol, atol):
        leaves = [x for x in jax.tree_util.tree_leaves(batch) if eqx.is_array(x)]
        n = leaves[0].shape[0]
        groups = jax.tree_util.tree_map(
            lambda x: x.reshape((n // batch_width, batch_width) + x.shape[1:]) if eqx.is_array(x) else x, batch)
        out = jax.lax.map(lambda g: one_group(g, rtol, atol), groups)
        return jax.tree_util.tree_map(lambda x: x.reshape((n,) + x.shape[2:]), out)

    return _sharded(chunk_fn, n_dev)


#: A default run is split into about this many chunks (so the progress bar moves, and an interruption keeps work).
TARGET_CHUNKS = 16

#: Seconds an empty (or unreadable) claim file is taken for a claim still being written before it counts as stale.
CLAIM_WRITE_GRACE_S = 10.0


class EnsembleInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`run_ensemble`: every finished chunk is kept in the store (the message says where)."""


@dataclasses.dataclass(frozen=True)
class EnsemblePlan:
    """Everything :func:`run_ensemble` decided before computing (validated, nothing written yet)."""

    model: object
    setters: dict
    layout: _Layout
    pitch: PitchSampler | None
    seed: int
    solver: SolverSettings
    transient_cycles: int
    n_segments: int
    cycles_per_segment: int
    n_poincare: int
    chunk_size: int
    n_chunks: int
    n_dev: int
    settings: dict
    key: str
    store: Path | None
    p_index: int
    p_count: int
    wait_timeout: float
    progress: bool
    batch_width: int = 1
    #: the engine that computes the members: "affine" (:func:`rattlejax.solve_affine`'s exact maps), "driveline"
    #: (:func:`rattlejax.solve_driveline_ensemble`'s grid and redo) or "diffrax"
    engine: str = "diffrax"
    #: why "auto" chose diffrax (None when it chose a fast engine or diffrax was asked for)
    engine_reason: str | None = None

    def chunk_range(self, c: int) -> tuple[int, int]:
        return c * self.chunk_size, min((c + 1) * self.chunk_size, self.layout.size)

    @property
    def data_keys(self) -> tuple[str, ...]:
        return (STAT_NAMES + ("result", "finite") + tuple(ENGINE_COUNTERS.get(self.engine, {}))
                + (("poincare",) if self.n_poincare else ()))


def _check_store_writable(path: Path) -> None:
    """A store folder we can create and write into (checked before any compute; nothing is created)."""
    check_writable_folder("store", path)


def plan_ensemble(
    model: AbstractRattleModel, *, grid=None, realisations: int = 0, pitch: PitchSampler | None = None, seed: int = 0,
    transient: float = 10, duration: float = 10, unit: str = "excitation", cycles_per_segment: int = 12,
    n_poincare: int = 0, rtol=None, atol=None, chunk_size: int | None = None, memory_budget_mb: float = 512.0,
    store=None, progress: bool = True, devices: int | None = None, max_steps=None, process_index=None,
    process_count=None, wait_timeout: float = 3600.0, solver: SolverSettings | str | None = None,
    batch_width: int | None = None,
) -> EnsemblePlan:
    """Validate the arguments of :func:`run_ensemble` and lay out the run; raises ``ValueError`` (naming the
    argument, its value and the allowed range) before anything is compiled or written."""
    check_model(model, "run_ensemble")
    if np.ndim(model.mesh_period) or np.ndim(model.excitation_period):
        raise ValueError("model is a stack of models (rattlejax.stack_models); run_ensemble takes one model and "
                         "builds its members from grid= (parameter values) and realisations= (pitch draws); a "
                         "stack of models is for rattlejax.solve_affine, solve_affine_members, "
                         "solve_driveline_ensemble or a vmapped rattlejax.solve_traced")
    grid = dict(grid or {})
    setters = {name: setter(name) for name in grid}
    values = []
    for name, v in grid.items():
        try:
            if any(isinstance(x, (str, bytes)) for x in np.atleast_1d(np.asarray(v, dtype=object)).ravel()):
                raise ValueError
            values.append(np.atleast_1d(np.asarray(v, dtype=float)))
        except (TypeError, ValueError):
            raise ValueError(f"grid {name} = {v!r} is out of range: allowed a non-empty 1-d list of finite "
                             "numbers") from None
    values = tuple(values)
    for name, vals in zip(grid, values):
        if vals.ndim != 1 or vals.size == 0 or not np.all(np.isfinite(vals)):
            raise ValueError(f"grid {name} = {vals.tolist()!r} is out of range: allowed a non-empty 1-d list of "
                             f"finite numbers")
        if np.unique(vals).size != vals.size:
            dup = sorted({float(v) for v in vals if np.sum(vals == v) > 1})
            raise ValueError(f"grid {name} = {vals.tolist()!r} repeats {dup}: allowed distinct values")
    realisations = check_int("realisations", realisations, lower=0)
    seed = check_int("seed", seed, lower=0, upper=2**63 - 1)
    if realisations and pitch is None:
        raise ValueError("realisations > 0 needs a pitch sampler (pitch=PitchSampler(...))")
    if pitch is not None and not realisations:
        raise ValueError("pitch given but realisations = 0: ask for at least one realisation")
    check_choice("unit", unit, ("excitation", "mesh"))
    duration, transient = finite_float("duration", duration), finite_float("transient", transient)
    check_positive("duration", duration)
    check_nonnegative("transient", transient)
    if pitch is not None:
        z2 = tooth_counts(model)[1]
        if z2 is not None and int(pitch.z2) != int(z2):
            raise ValueError(f"pitch.z2 = {pitch.z2} is out of range: allowed the model's wheel tooth count, "
                             f"z2 = {z2} (each realisation draws one deviation per tooth)")
    check_positive("memory_budget_mb", memory_budget_mb)
    check_positive("wait_timeout", wait_timeout)
    settings_ = solver_settings(solver, rtol=rtol, atol=atol, max_steps=max_steps)
    cycles_per_segment = check_int("cycles_per_segment", cycles_per_segment, lower=1)
    n_poincare = check_int("n_poincare", n_poincare, lower=0)
    layout = _Layout(tuple(grid), values, realisations)
    per_exc = float(model.excitation_period) / float(model.mesh_period) if unit == "excitation" else 1.0
    transient_cycles = int(round(transient * per_exc))
    n_segments = max(1, int(round(duration * per_exc / cycles_per_segment)))
    if n_poincare > n_segments * cycles_per_segment:
        raise ValueError(f"n_poincare = {n_poincare} is out of range: allowed 0 <= n_poincare <= "
                         f"{n_segments * cycles_per_segment} (mesh cycles in the duration)")
    # the engines count samples in int32
    limit = (2**31 - 1) // SAMPLES_PER_CYCLE - 2 * cycles_per_segment
    if transient_cycles + 1 + n_segments * cycles_per_segment > limit:
        raise ValueError(f"transient + duration = {transient:g} + {duration:g} {unit} periods is out of range: allowed "
                         f"at most {limit / per_exc:.4g} {unit} periods in all ({limit} mesh cycles)")
    # validate every grid value on the host before compiling (the pitch draw below compiles: after the cheap checks)
    candidates = [model]
    for name, vals in zip(layout.names, values):
        check_points(model, [name], vals[:, None])
        candidates += [setters[name](model, v) for v in vals]  # the engine is chosen for every value
    if pitch is not None:
        candidates.append(_build_member(model, setters, *layout.member(0), pitch=pitch, seed=seed))
    warn_if_pitch_exceeds_backlash(pitch, candidates)
    engine, engine_reason = resolve_engine(settings_, candidates, engines=("affine", "driveline"))
    n_state = len(model.state_names)
    bytes_per_member = 8 * (SAMPLES_PER_CYCLE * cycles_per_segment + 1) * (n_state + 4) * 4 + 8 * n_poincare * n_state
    n_dev = len(jax.local_devices()) if devices is None else check_int("devices", devices, lower=1)
    given = chunk_size is not None
    if chunk_size is None:
        by_memory = max(1, int(memory_budget_mb * 2**20 // bytes_per_member))
        chunk_size = int(max(1, min(layout.size, by_memory, math.ceil(layout.size / TARGET_CHUNKS))))
    chunk_size = check_int("chunk_size", chunk_size, lower=1)
    batch_width = DEFAULT_BATCH_WIDTH if batch_width is None else check_int("batch_width", batch_width, lower=1)
    # diffrax: whole groups of batch_width on every device. The fast engines run a chunk as one batch (padded to
    # chunk_size: one program), so a chunk size the caller gives only becomes a multiple of the devices (a small
    # driveline study can then store several chunks); their default keeps the group floor (a batch of a few
    # members wastes the engine)
    fast = engine in ("affine", "driveline")
    step = n_dev if given and fast else batch_width * n_dev
    chunk_size = int(math.ceil(chunk_size / step) * step)
    # a run whose members are realisations 0 .. n - 1 alone (no grid, or one value per grid path) is the same run
    # at any n: member r is realisation r whatever the count, so a store of n members extends to more (or serves
    # fewer). Its hash leaves the count out, its chunk boundaries must not depend on it (a chunk size the caller
    # gives is not cut to the run), and a default chunk size is the store's
    extendable = bool(layout.n_real) and all(v.size == 1 for v in values)
    if fast and not (extendable and given and store is not None):
        # but no wider than the run, to whole vectors of 8 per device (a 15-member driveline sweep padded to 64 took
        # 2.4x the time; narrower than a vector, XLA:CPU's scalar code rounds some last bits differently)
        chunk_size = min(chunk_size, int(math.ceil(layout.size / (8 * n_dev)) * 8 * n_dev))
    record = dict(
        model=type(model).__name__, grid={k: v.tolist() for k, v in zip(layout.names, values)}, realisations=realisations,
        pitch=dataclasses.asdict(pitch) if pitch else None, seed=seed, transient_cycles=transient_cycles,
        n_segments=n_segments, cycles_per_segment=cycles_per_segment, n_poincare=n_poincare,
        rtol=settings_.rtol, atol=settings_.atol, chunk_size=chunk_size, batch_width=batch_width,
        max_steps=settings_.max_steps,
        solver=settings_.asdict(), engine=engine,
        model_leaves=[np.asarray(l).tolist() for l in jax.tree_util.tree_leaves(model)],
        # the structure too (tooth counts, damping_mode, cylinders, pitch_sharing): a store of another structure is
        # another run, though every array leaf is the same
        # (a key the stores before the drivelines' time averages did not hold: every such store is another run)
        model_static=static_fields(model),
    )
    def key_of(rec):
        return _config_hash({k: v for k, v in rec.items() if not (extendable and k == "realisations")})

    if not given and store is not None:
        # a default chunk size follows the device count (and, for a run of realisations, the count): a store made
        # with another one is still this run's, in its own chunks, when they split on these devices as a chunk must
        held = _held_chunk_size(Path(store), record, key_of)
        if held is not None and (extendable or held % (n_dev if fast else batch_width * n_dev) == 0):
            chunk_size = record["chunk_size"] = held  # (the memory check below still holds it to the host's limit)
    n_chunks = int(math.ceil(layout.size / chunk_size))
    need = chunk_size * bytes_per_member + layout.size * (8 * (len(STAT_NAMES) + 3) + 8 * n_poincare * n_state) * 3
    limit = 0.5 * host_memory_bytes()  # a run may use half the host
    if need > limit:
        raise ValueError(f"the run needs about {need / 2**30:.3g} GiB (chunk_size = {chunk_size}, {layout.size} members, "
                         f"n_poincare = {n_poincare}); allowed at most {limit / 2**30:.3g} GiB (half this host's memory)")
    key = key_of(record)
    p_count = jax.process_count() if process_count is None else check_int("process_count", process_count, lower=1)
    p_index = jax.process_index() if process_index is None else check_int("process_index", process_index, lower=0,
                                                                           upper=p_count - 1)
    store_path = Path(store) if store is not None else None
    if p_count > 1 and store_path is None:
        raise ValueError(f"process_count = {p_count}: a multi-process run needs a shared store folder (store=...)")
    if store_path is not None:
        _check_store_writable(store_path)
        # a refusal names what the caller changed: not the count of an extendable run, nor a default chunk size
        # that followed it
        unnamed = ("realisations",) + (() if given else ("chunk_size",)) if extendable else ()
        _ChunkStore(store_path, key, record, unnamed=unnamed).check_settings()
    return EnsemblePlan(model, setters, layout, pitch, seed, settings_, transient_cycles, n_segments, cycles_per_segment,
                        n_poincare, chunk_size, n_chunks, n_dev, record, key, store_path, p_index, p_count,
                        float(wait_timeout), bool(progress), batch_width, engine, engine_reason)


def _chunk_meta(path: Path) -> tuple[str, int, int, int] | None:
    """A chunk file's ``(hash, index, lo, hi)`` (its metadata alone), or None when it is absent, unreadable or
    not a chunk."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return str(z["_hash"]), int(z["_chunk"]), int(z["_lo"]), int(z["_hi"])
    except Exception:
        return None


def _held_chunk_size(store: Path, record: dict, key_of) -> int | None:
    """The chunk size of this run's chunks in ``store`` (a run of realisations at another count): a candidate, from
    ``settings.json`` or from a chunk file's member range, is taken when the run's hash at that chunk size
    (``key_of``) is the hash the store or that chunk file carries. None when there is none."""
    candidates = []
    try:
        meta = json.loads((store / "settings.json").read_text())
        cs = meta.get("settings", {}).get("chunk_size")
        if isinstance(cs, int) and cs > 0:
            candidates.append((cs, str(meta.get("hash"))))
    except (OSError, ValueError, AttributeError):
        pass  # deleted or damaged: the chunk files say it too
    for path in sorted(store.glob("chunk_*.npz"))[:4]:
        meta = _chunk_meta(path)
        if meta is None:  # unreadable or not a chunk: no evidence
            continue
        h, c, lo, hi = meta
        cs = lo // c if c > 0 and lo % c == 0 else hi - lo if c == 0 else 0
        if cs > 0:
            candidates.append((cs, h))
    for cs, h in candidates:
        if key_of({**record, "chunk_size": cs}) == h:
            return cs
    return None


def _warn(message: str) -> None:
    print(f"rattlejax: {message}", file=sys.stderr, flush=True)


def interrupted_message(store: Path | None, n_chunks: int) -> str:
    """What Ctrl-C during a chunked run says: how many chunks the store keeps, and how to resume."""
    if store is None:
        return "interrupted"
    kept = len(list(Path(store).glob("chunk_*.npz")))
    return f"interrupted; {kept} of {n_chunks} chunks are kept in {store}, rerun the same command to resume"


#: what a user sets, for the store record's derived entries (a refusal names the argument or study key changed)
RECORD_LABELS = {
    "transient_cycles": "transient (transient_cycles, mesh cycles)",
    "n_segments": "duration (n_segments)",
    "cycles_per_segment": "duration (cycles_per_segment)",
    "realisations": "realisations",
    "model_leaves": "the model's parameters",
    "grid": "the grid",
}
#: top-level copies of the solver settings: named once, as ``solver.*``
_SOLVER_COPIES = ("rtol", "atol", "max_steps")


def _record_label(key: str) -> str:
    if key in RECORD_LABELS:
        return RECORD_LABELS[key]
    if key.startswith("grid."):
        return f"the grid of {key[5:]}"
    if key in ("pitch.pinion", "pitch.wheel"):  # the sampler's scales, which a study's pitch.grade sets
        return f"pitch deviations ({key}, which pitch.grade sets)"
    if key.startswith("pitch."):
        return f"pitch deviations ({key})"
    return key


def settings_changes(held, record, limit: int = 4, ignore=()) -> str:
    """The settings in which ``record`` differs from a store's ``held`` record, as ``"seed: 0 in the store, 1
    now; ..."`` (at most ``limit``; empty when ``held`` is not a record). Derived entries are named by what sets
    them (``RECORD_LABELS``: ``"duration (n_segments): 4 in the store, 5 now"``); the keys in ``ignore`` are not
    named (a count a run may change). Values are compared as the store's JSON holds them; long ones (the model's
    leaves) are named, not shown."""
    if not isinstance(held, dict) or not isinstance(record, dict):
        return ""
    now = json.loads(json.dumps(record, default=str))

    def flat(d, prefix=""):
        out = {}
        for k, v in d.items():
            if isinstance(v, dict) and v:
                out.update(flat(v, f"{prefix}{k}."))
            else:
                out[f"{prefix}{k}"] = v
        return out

    a, b = flat(held), flat(now)
    # an empty table on one side against its entries on the other ("grid: absent in the store, {} now" for a
    # store that holds a grid): the entries say it
    for x, y in ((a, b), (b, a)):
        for k in [k for k, v in x.items() if v == {} and any(j.startswith(k + ".") for j in y)]:
            del x[k]
    missing = object()

    def show(v):
        return "absent" if v is missing else repr(v) if len(repr(v)) <= 40 else "other values"

    changed = [k for k in list(b) + [k for k in a if k not in b] if a.get(k, missing) != b.get(k, missing)]
    changed = [k for k in changed if not (k in _SOLVER_COPIES and f"solver.{k}" in changed) and k not in ignore]
    diffs = [f"{_record_label(k)}: {show(a.get(k, missing))} in the store, {show(b.get(k, missing))} now"
             for k in changed]
    more = f"; and {len(diffs) - limit} more" if len(diffs) > limit else ""
    return "; ".join(diffs[:limit]) + more


class _ChunkStore:
    """The store folder: ``settings.json`` (what run it holds), ``chunk_NNNNN.npz`` (each chunk's statistics with
    the settings hash, chunk index and member range inside), ``chunk_NNNNN.claim`` (a run is computing it).

    A chunk file is used only when its contents prove it belongs to this run (same hash, index, range, keys and
    shapes; loaded with pickling off). Any other file at a chunk's name is moved aside (``*.rejected-*``), named on
    stderr, and the chunk is recomputed. Files are written under unique temporary names and renamed into place,
    so a chunk file is complete or absent. A claim (created exclusively) makes concurrent runs on one store compute
    each chunk once; a claim whose process died (same host) is stale and taken over."""

    def __init__(self, path: Path, key: str, record: dict, unnamed=()):
        self.path, self.key, self.record, self.unnamed = Path(path), key, record, tuple(unnamed)
        self.subset = False  # this run reads fewer realisations than the store holds (open)
        self.me = f"{socket.gethostname()}:{os.getpid()}:{threading.get_ident()}"
        self.lease: Path | None = None

    def _running_others(self) -> list[tuple[Path, str]]:
        """The leases (``run_<hash>_<id>.lease``, written by :meth:`open`, removed by :meth:`close`) of live runs
        with other settings, with their owners: such a run has not finished a chunk yet, but it will, and setting
        this run up in its folder would make each set the other's chunks aside."""
        out = []
        for p in sorted(self.path.glob("run_*.lease")):
            if p.name.startswith(f"run_{self.key[:16]}_") or self._stale(p):
                continue
            try:
                out.append((p, p.read_text()))
            except FileNotFoundError:
                continue
        return out

    def _refuse_running(self) -> None:
        others = self._running_others()
        if others:
            path, owner = others[0]
            raise ValueError(f"store {self.path} is in use by a running run with other settings (process {owner}, "
                             f"lease {path.name}); wait for it to finish or use another folder (delete the lease "
                             f"only if that run is gone)")

    def chunk(self, c: int) -> Path:
        return self.path / f"chunk_{c:05d}.npz"

    def _claim_path(self, c: int) -> Path:
        return self.path / f"chunk_{c:05d}.claim"

    def _other_chunks(self) -> list[Path]:
        """Chunk files of another run (by their hash) that hold results: at least one member that succeeded (the
        chunks of a run whose members all failed are not results, and are set aside when their turn comes)."""
        out = []
        for p in sorted(self.path.glob("chunk_*.npz")):
            try:
                with np.load(p, allow_pickle=False) as z:
                    if str(z["_hash"]) != self.key and np.any((z["result"] == 0) & z["finite"].astype(bool)):
                        out.append(p)
            except Exception:  # unreadable or not a chunk: not evidence of another run's results
                continue
        return out

    def check_settings(self) -> None:
        """Refuse a folder that holds finished chunks of a run with other settings (a stale ``settings.json`` of a
        run that finished no chunk does not lock the folder)."""
        meta = self.path / "settings.json"
        held, held_record = None, None
        if meta.exists():
            try:
                content = json.loads(meta.read_text())
                held, held_record = content.get("hash"), content.get("settings")
            except (OSError, ValueError, AttributeError):
                held = None
        if held == self.key:
            return
        self._refuse_running()
        # no (or another, or an unreadable) settings file: the chunk files' own hashes decide (a deleted
        # settings.json must not let another run set this one's finished chunks aside)
        others = self._other_chunks()
        if others:
            changed = settings_changes(held_record, self.record, ignore=self.unnamed)
            raise ValueError(f"store {self.path} holds {len(others)} chunk(s) of a run with other settings"
                             f"{' (' + changed + ')' if changed else ''}; use another folder or delete it")

    def open(self) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        self.lease = self.path / f"run_{self.key[:16]}_{uuid.uuid4().hex[:8]}.lease"
        self._write_atomic(self.lease, self.me.encode())
        try:
            self._refuse_running()  # a run with other settings that started since this run's plan was checked
            self._open_settings()
        except BaseException:  # a lease left by a live process would lock the folder for other settings
            self.close()
            raise

    def _open_settings(self) -> None:
        try:
            held = json.loads((self.path / "settings.json").read_text())
            more = held.get("hash") == self.key and int(held["settings"]["realisations"]) > int(
                self.record["realisations"])
        except (OSError, ValueError, AttributeError, KeyError, TypeError):
            more = False
        if more:  # a smaller run of the store's realisations: the store's record and dataset stay the larger run's
            self.subset = True
            return
        self._write_atomic(self.path / "settings.json",
                           json.dumps({"hash": self.key, "settings": self.record}, default=str).encode())

    def _write_atomic(self, target: Path, payload: bytes | None = None, writer=None) -> None:
        tmp = target.with_name(f".{target.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
        try:
            with open(tmp, "wb") as fh:
                fh.write(payload) if writer is None else writer(fh)
            os.replace(tmp, target)
        finally:
            if tmp.exists():
                tmp.unlink()

    def usable(self, c: int, lo: int, hi: int) -> str | None:
        """``"whole"`` when chunk ``c``'s file is this run's members ``lo .. hi`` (or more, of a larger count) by
        its metadata (the data are checked when read), ``"partial"`` when it holds fewer (this run at a smaller
        count: recomputed), None otherwise."""
        meta = _chunk_meta(self.chunk(c))
        if meta is None or meta[:3] != (self.key, c, lo):
            return None
        return "whole" if meta[3] >= hi else "partial"

    def read(self, c: int, lo: int, hi: int, keys) -> tuple[dict | None, str | None]:
        """``(data, None)`` for a valid chunk file, ``(None, None)`` when absent, ``(None, reason)`` when the file
        there is not this run's chunk ``c``."""
        path = self.chunk(c)
        if not path.exists():
            return None, None
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except FileNotFoundError:
            return None, None
        except Exception as exc:  # BadZipFile, EOFError, pickled arrays, ...
            return None, f"is unreadable ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else 'empty'})"
        meta = {k: data.pop(k, None) for k in ("_hash", "_chunk", "_lo", "_hi")}
        if meta["_hash"] is None or str(meta["_hash"]) != self.key:
            return None, "belongs to a run with other settings"
        if meta["_chunk"] is not None and int(meta["_chunk"]) == c and int(meta["_lo"]) == lo:
            # the same hash with another range: this run of realisations at another count (its last chunk)
            if int(meta["_hi"]) < hi:
                return None, None  # computed whole and replaced
            if int(meta["_hi"]) > hi:
                data = {k: v[: hi - lo] if k in keys else v for k, v in data.items()}
                meta["_hi"] = hi
        if meta["_chunk"] is None or int(meta["_chunk"]) != c or int(meta["_lo"]) != lo or int(meta["_hi"]) != hi:
            return None, f"holds another chunk (index {meta['_chunk']}, members {meta['_lo']}-{meta['_hi']})"
        missing = [k for k in keys if k not in data]
        if missing:
            return None, f"lacks {', '.join(missing)}"
        bad = [k for k in keys if data[k].shape[:1] != (hi - lo,)]
        if bad:
            return None, f"has wrong shapes for {', '.join(bad)}"
        return {k: data[k] for k in keys}, None

    def set_aside(self, c: int, reason: str) -> None:
        path = self.chunk(c)
        aside = path.with_name(f"{path.name}.rejected-{uuid.uuid4().hex[:8]}")
        try:
            os.replace(path, aside)
        except FileNotFoundError:
            return
        _warn(f"chunk file {path} {reason}; moved aside to {aside.name}, recomputing it")

    def save(self, c: int, lo: int, hi: int, data: dict) -> None:
        meta = dict(_hash=np.asarray(self.key), _chunk=np.asarray(c), _lo=np.asarray(lo), _hi=np.asarray(hi))
        self._write_atomic(self.chunk(c), writer=lambda fh: np.savez(fh, **data, **meta))

    def claim(self, c: int) -> bool:
        """Take the claim of chunk ``c`` (True), or False while another live run holds it."""
        path = self._claim_path(c)
        for _ in range(2):
            try:
                fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                if not self._stale(path):
                    return False
                try:
                    path.unlink()
                except FileNotFoundError:
                    pass
                continue
            with os.fdopen(fd, "w") as fh:
                fh.write(self.me)
            return True
        return False

    def _stale(self, path: Path) -> bool:
        """A claim is stale when its owner (``host:pid:thread``) is gone: on this host, a process that no longer
        exists, or a thread of this process that has finished. Another host's claim is trusted."""
        try:
            host, pid, thread = path.read_text().rsplit(":", 2)
        except FileNotFoundError:
            return True
        except ValueError:
            # empty or foreign: a claim is created empty and written a moment later, so a young one is being
            # written (taking it over let two runs compute the same chunk); an old one was left half-written
            try:
                return time.time() - path.stat().st_mtime > CLAIM_WRITE_GRACE_S
            except FileNotFoundError:
                return True
        if host != socket.gethostname() or not pid.isdigit() or not thread.isdigit():
            return False  # another host's claim: its owner renames the chunk in, or the wait times out
        if int(pid) == os.getpid():
            return int(thread) not in {t.ident for t in threading.enumerate()}
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            return True
        except PermissionError:
            return False
        return False

    def close(self) -> None:
        """Remove this run's lease (:meth:`open`)."""
        if self.lease is not None:
            try:
                self.lease.unlink()
            except FileNotFoundError:
                pass
            self.lease = None

    def release(self, c: int) -> None:
        path = self._claim_path(c)
        try:
            if path.read_text() == self.me:
                path.unlink()
        except FileNotFoundError:
            pass


def _ticks(k: int, width: int) -> None:
    """Progress for ``k`` members that finished together, in groups of ``width`` (as the diffrax path reports)."""
    for lo in range(0, k, width):
        _group_done(np.zeros(min(width, k - lo)))


def _stacked_members(plan: EnsemblePlan, lo: int, hi: int):
    """Members ``lo .. hi - 1`` as one stacked model, built in one vmapped call (the same values as
    :func:`_build_member` member by member: the setters are the same, and ``jax.random`` draws the same bits
    under ``vmap``); per-member Python building costs ~2 ms a member, as much as the affine engine's work."""
    lay = [plan.layout.member(i) for i in range(lo, hi)]
    names = plan.layout.names
    vals = jnp.asarray([[p[n] for n in names] for p, _ in lay], dtype=float).reshape((hi - lo, len(names)))
    pd = None
    if plan.pitch is not None:
        rs = np.asarray([r for _, r in lay])
        z1 = tooth_counts(plan.model)[0]
        keys = jax.vmap(lambda r: realisation_key(plan.seed, r))(jnp.asarray(rs // 2 if plan.pitch.antithetic else rs))
        pd = jax.vmap(lambda k: plan.pitch.draw(k, z1))(keys)
        if plan.pitch.antithetic:
            sign = jnp.where(jnp.asarray(rs % 2 == 1), -1.0, 1.0)
            pd = PitchDeviations(sign[:, None] * pd.pinion, sign[:, None] * pd.wheel, width=pd.width)

    def one(v, p):
        m = plan.model
        for j, n in enumerate(names):
            m = plan.setters[n](m, v[j])
        return m if p is None else with_pitch(m, p)

    # jax.vmap (not eqx.filter_vmap) broadcasts the leaves that do not depend on the member (eta without an eta
    # grid, ...) to the member axis, so every array leaf is (B, ...)
    return jax.vmap(one)(vals, pd)


def _compute_chunk(plan: EnsemblePlan, run, place, tol, c: int) -> dict:
    lo, hi = plan.chunk_range(c)
    if plan.engine == "affine":
        out = affine_chunk(_stacked_members(plan, lo, hi), plan.transient_cycles, plan.n_segments,
                           plan.cycles_per_segment, samples_per_cycle=SAMPLES_PER_CYCLE, n_poincare=plan.n_poincare,
                           width=plan.chunk_size, on_group=lambda k: _ticks(k, plan.batch_width),
                           devices=plan.n_dev)
        return {k: np.asarray(v)[: hi - lo] for k, v in out.items()}
    if plan.engine == "driveline":
        out = driveline_chunk(_stacked_members(plan, lo, hi), plan.transient_cycles, plan.n_segments,
                              plan.cycles_per_segment, samples_per_cycle=SAMPLES_PER_CYCLE, n_poincare=plan.n_poincare,
                              width=plan.chunk_size, rtol=plan.solver.rtol, on_group=lambda k: _ticks(k, plan.batch_width),
                              devices=plan.n_dev)
        return {k: np.asarray(v)[: hi - lo] for k, v in out.items()}
    members = [_build_member(plan.model, plan.setters, *plan.layout.member(i), pitch=plan.pitch, seed=plan.seed)
               for i in range(lo, hi)]
    # one call per group of batch_width members on every device: the compiled program does not depend on the chunk
    # size (another chunk size, a partial last chunk or a resumed run with other chunks compiles nothing new), and
    # only the last group is padded (by copies of the last member)
    width = plan.batch_width * plan.n_dev
    members += [members[-1]] * (-len(members) % width)
    outs = [run(place(_stack(members[i:i + width])), *tol) for i in range(0, len(members), width)]
    return {k: np.concatenate([np.asarray(o[k]) for o in outs])[: hi - lo] for k in outs[0]}


def execute_ensemble(plan: EnsemblePlan):
    """Compute (or load from the store) every chunk of ``plan`` and assemble the dataset."""

    store = None if plan.store is None else _ChunkStore(plan.store, plan.key, plan.settings)
    try:
        if store is not None:
            store.open()
        return _execute(plan, store)
    finally:
        if store is not None:
            store.close()  # the lease goes whatever happened (a live process's stale lease would lock the folder)


def _execute(plan: EnsemblePlan, store):
    if store is not None and plan.p_index == 0:  # a resumed run says so before it computes (one line)
        found = [store.usable(c, *plan.chunk_range(c)) for c in range(plan.n_chunks)]
        held, partial = found.count("whole"), found.count("partial")
        again = f" ({partial} partial, of fewer realisations, computed whole)" if partial else ""
        if held or partial:
            _warn(f"reading {'the chunk' if held == 1 else f'all {held} chunks'} from the store {plan.store}"
                  if held == plan.n_chunks else
                  f"resuming: the store {plan.store} holds {held} of {plan.n_chunks} chunks; computing the other "
                  f"{plan.n_chunks - held}{again}")
    run, place = (None, None) if plan.engine in ("affine", "driveline") else _chunk_runner(
        plan.transient_cycles, plan.n_segments, plan.cycles_per_segment, plan.n_poincare, plan.solver.max_steps,
        plan.n_dev, plan.solver.method, plan.batch_width)
    tol = (jnp.asarray(plan.solver.rtol, dtype=float), jnp.asarray(plan.solver.atol, dtype=float))
    results: dict[int, dict] = {}
    computed = 0
    bar = None
    if plan.progress:
        from tqdm.auto import tqdm

        desc = "rattlejax ensemble" + (f" (process {plan.p_index}/{plan.p_count})" if plan.p_count > 1 else "")
        bar = tqdm(total=plan.layout.size, unit="member", desc=desc)
        done = [0]  # members of the obtained chunks; the bar moves with each finished group in between

        def tick(k):
            bar.update(max(0, min(k, bar.total - bar.n)))  # padding members may overshoot; settle() corrects

        def settle():
            done[0] = sum(plan.chunk_range(c)[1] - plan.chunk_range(c)[0] for c in results)
            if bar.n != done[0]:  # a refresh is a new line where stderr is not a terminal (logs, CI)
                bar.n = done[0]
                bar.refresh()

        _GROUP_LISTENERS.append(tick)

    def obtain(c: int, may_compute: bool) -> bool:
        """Load or compute chunk ``c``; False while another run is computing it (or it is another process's)."""
        nonlocal computed
        lo, hi = plan.chunk_range(c)
        if store is None:
            results[c] = _compute_chunk(plan, run, place, tol, c)
            computed += 1
            return True
        data, _ = store.read(c, lo, hi, plan.data_keys)
        if data is None and may_compute and store.claim(c):
            try:
                data, reason = store.read(c, lo, hi, plan.data_keys)  # again, under the claim
                if data is None:
                    if reason is not None:
                        store.set_aside(c, reason)
                    data = _compute_chunk(plan, run, place, tol, c)
                    store.save(c, lo, hi, data)
                    computed += 1
            finally:
                store.release(c)
        if data is None:
            return False
        results[c] = data
        return True

    mine = [c for c in range(plan.n_chunks) if c % plan.p_count == plan.p_index]
    try:
        pending = []
        for c in mine:
            if not obtain(c, True):
                pending.append(c)
            elif bar is not None:
                settle()
        pending += [c for c in range(plan.n_chunks) if c not in results and c not in pending]
        if bar is not None:
            settle()
        deadline = time.monotonic() + plan.wait_timeout
        while pending:
            still = []
            for c in pending:
                if obtain(c, plan.p_count == 1 or c in mine):
                    if bar is not None:
                        settle()
                else:
                    still.append(c)
            pending = still
            if pending:
                if time.monotonic() > deadline:
                    raise TimeoutError(f"waited {plan.wait_timeout} s for chunks {pending[:10]} of the other "
                                       f"processes in {plan.store}")
                time.sleep(0.2)
    except KeyboardInterrupt:
        raise EnsembleInterrupted(interrupted_message(plan.store, plan.n_chunks)) from None
    finally:
        if bar is not None:
            _GROUP_LISTENERS.remove(tick)
            bar.close()
    ds = _assemble(plan, results)
    ds.attrs["chunks_computed"] = computed
    ds.attrs["chunks_total"] = plan.n_chunks
    if plan.store is not None and plan.p_index == 0 and not store.subset:
        write_netcdf_atomic(ds, plan.store / "ensemble.nc")
    return ds


def write_netcdf_atomic(ds, path) -> None:
    """``ds.to_netcdf(path)`` through a temporary name in the same folder and a rename: ``path`` is the old file
    or the complete new one, never a partial file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        ds.to_netcdf(tmp, engine="scipy")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def failure_reasons(ds, n: int = 3) -> list[str]:
    """The distinct reasons of the failed members of an ensemble dataset, most common first (at most ``n``)."""
    from .._solver.solution import _result_message

    codes = np.asarray(ds.result).reshape(-1)
    ok = np.asarray(ds.success).reshape(-1)
    def reason(code: int) -> str:
        if code >= DRIVELINE_RESULT_BASE:
            return driveline_result_message(code)
        if code >= AFFINE_RESULT_BASE:
            return affine_result_message(code)
        return _result_message(code) if code != 0 else "non-finite values in the solution or its statistics"

    reasons = [reason(int(code)) for code in codes[~ok]]
    uniq, counts = np.unique(np.asarray(reasons, dtype=str), return_counts=True) if reasons else ([], [])
    order = np.argsort(-np.asarray(counts), kind="stable")
    return [f"{uniq[i]} ({counts[i]})" for i in order[:n]]


def _assemble(plan: EnsemblePlan, results: dict):
    import diffrax
    import xarray as xr

    layout, model = plan.layout, plan.model
    merged = {k: np.concatenate([results[c][k] for c in range(plan.n_chunks)]) for k in plan.data_keys}
    # a member whose statistics are not finite (an overflow: mean_force 1e200) failed, whatever its engine said
    stats_finite = np.all([np.isfinite(merged[k].astype(float)) for k in STAT_NAMES], axis=0)
    success = (merged["result"] == 0) & merged["finite"].astype(bool) & stats_finite
    dims = list(layout.names) + (["realisation"] if layout.n_real else [])
    coords = {n: v for n, v in zip(layout.names, layout.values)}
    if layout.n_real:
        coords["realisation"] = np.arange(layout.n_real)
    shape = layout.shape
    data = {}
    units = {"length": "x_st" if model.is_dimensionless else "m", "force": "P_N" if model.is_dimensionless else "N",
             "count": "1", "fraction": "1"}
    for name in STAT_NAMES:
        arr = np.where(success, merged[name].astype(float), np.nan)
        kind, what = STAT_MEANINGS[name]
        if name in ("force_mean", "force_rms"):  # how they average (model.force_average)
            what += (" (time average over the window)" if model.force_average == "time" else
                     " (average over the window's samples)")
        data[name] = (dims, arr.reshape(shape), {"units": units[kind], "long_name": what})
    data["success"] = (dims, success.reshape(shape), {"units": "1", "long_name": "the member's run succeeded "
                                                      "(its statistics are valid; failed members are NaN)"})
    data["result"] = (dims, merged["result"].reshape(shape), {"units": "1", "long_name": "the member's result code "
                                                              "(0: success; otherwise the engine and why)"})
    for name, description in ENGINE_COUNTERS.get(plan.engine, {}).items():
        data[name] = (dims, merged[name].reshape(shape), {"description": description, "units": "1",
                                                         "long_name": description.split(" (")[0]})
    if plan.n_poincare:
        pts = np.where(success[:, None, None], merged["poincare"], np.nan)
        data["poincare"] = (dims + ["sample", "state"], pts.reshape(shape + pts.shape[1:]))
        coords["state"] = list(model.state_names)
    return xr.Dataset(data, coords=coords, attrs={
        "settings": json.dumps({k: v for k, v in plan.settings.items() if k != "model_leaves"}, default=str),
        "solver": json.dumps(plan.solver.asdict()),
        "engine": plan.engine,
        "engine_reason": plan.engine_reason or "",
        "engine_settings": json.dumps(engine_settings(plan.engine, plan.solver.rtol)),
        "settings_hash": plan.key, "seed": plan.seed if plan.seed < 2**31 else str(plan.seed),
        "failed_members": int((~success).sum()),
        "versions": json.dumps({"jax": jax.__version__, "diffrax": diffrax.__version__, "equinox": eqx.__version__}),
        "time_unit_of_model": model.time_unit,
        "force_average": model.force_average,
    })


def run_ensemble(
    model: AbstractRattleModel,
    *,
    grid: dict | None = None,
    realisations: int = 0,
    pitch: PitchSampler | None = None,
    seed: int = 0,
    transient: float = 10,
    duration: float = 10,
    unit: str = "excitation",
    cycles_per_segment: int = 12,
    n_poincare: int = 0,
    rtol: float | None = None,
    atol: float | None = None,
    chunk_size: int | None = None,
    memory_budget_mb: float = 512.0,
    store: str | os.PathLike | None = None,
    progress: bool = True,
    devices: int | None = None,
    max_steps: int | None = None,
    process_index: int | None = None,
    process_count: int | None = None,
    wait_timeout: float = 3600.0,
    solver: SolverSettings | str | None = None,
    batch_width: int | None = None,
):
    """Run a grid of parameters times ``realisations`` random pitch realisations; return a labelled dataset.

    Args:
        model: the base model (e.g. :class:`rattlejax.GearRattle1DOF`).
        grid: ``{field name: values}``, a cartesian grid (one dataset dimension per field, in this order; values
            distinct).
        realisations: number of pitch realisations (a ``realisation`` dimension; needs ``pitch``).
        pitch: :class:`PitchSampler`; realisation ``r`` is drawn from ``fold_in(key(seed), r)``.
        transient, duration: in ``unit`` (``"excitation"`` or ``"mesh"`` periods), rounded to whole
            segments of ``cycles_per_segment`` mesh cycles.
        n_poincare: keep this many Poincare samples (once per mesh period) per member (0: statistics only).
        solver: :class:`rattlejax.SolverSettings` (or a method name; default ``SolverSettings()``: tsit5,
            rtol = atol = 1e-8, ``max_steps`` per segment solve 1e6); ``rtol``, ``atol`` and ``max_steps``, given,
            override its fields. The settings used are in the dataset's ``solver`` attribute. Its ``engine``
            (``rattlejax.ENGINES``) picks the engine: ``"auto"`` (default) runs the exact affine engine
            (:func:`rattlejax.solve_affine`; tolerances unused, every step exact to rounding) when every member is
            in its scope (:class:`rattlejax.GearRattle1DOF` with exact backlash, exact pitch jumps, a piecewise-linear
            stiffness), the driveline engine (:func:`rattlejax.solve_driveline_ensemble`: a fixed grid of
            Prince-Dormand 8(7) steps at ``rtol`` with per-state absolute tolerances, the member-steps that change
            contact, clutch stage or friction sign redone adaptively) when every member is a
            :class:`rattlejax.Driveline3DOF` in its scope (Sato or constant stiffness, exact pitch jumps, the same
            stiffness and engine harmonics), and diffrax otherwise; ``"affine"`` or ``"driveline"`` out of scope
            raises ``ValueError`` naming why. The dataset's ``engine`` attribute names the engine used
            (``engine_reason``: why auto chose diffrax). Every engine computes the same statistics from the same
            samples (see :mod:`rattlejax._ensembles.affine_statistics`,
            :mod:`rattlejax._ensembles.driveline_statistics`); members differing in ``zeta``, ``nu`` or the forcing
            run as separate engine batches. The affine engine runs each chunk as one batch split across the
            ``devices`` (on a CPU: one host device per core, ``XLA_FLAGS=--xla_force_host_platform_device_count``,
            which the ``rattlejax`` command sets; ``batch_width`` applies to the diffrax path; one engine step
            serves the whole chunk, so large chunks amortise its per-step cost: give large studies
            ``chunk_size >= 256``); its per-member
            arithmetic is element-wise and its crossing searches stop per member, so a member does not depend on
            the others of its chunk (members of the chaotic paper case are bit-identical for chunk sizes 32 and
            64); across device counts the split program may round some last bits differently, which chaos
            amplifies (see the ensembles how-to).
        chunk_size: members per chunk, the unit of the store, the progress and a resumed run (default: about
            1/16 of the members, within ``memory_budget_mb``, at least one group of ``batch_width`` per device),
            rounded up to whole groups of ``batch_width`` on every device on the diffrax path, to a multiple of
            the devices on the fast engines (which run a chunk as one batch, padded to the chunk size, no wider
            than the run in vectors of 8 per device). On the diffrax path a chunk runs as one jitted call per
            group (``batch_width`` members on each device), so the chunk size compiles nothing new; the last group
            is padded.
        batch_width: members vectorised together (default ``DEFAULT_BATCH_WIDTH`` = 32; a GPU wants more). A
            member's result depends on this width (XLA's vector code rounds differently from its one-member code,
            and chaos amplifies the last bit) but not on ``chunk_size`` (every chunk runs the same compiled group
            program), the device count or the process count: with the same ``batch_width`` every member is
            bit-identical however the run is split (device and process counts: measured under XLA's default CPU
            flags; the classic emitters, ``--xla_cpu_use_fusion_emitters=false``, broke it).
        store: folder for the finished chunks (``chunk_00000.npz`` ...) and the final ``ensemble.nc``; a rerun
            with the same settings resumes, computing only the missing chunks. Each chunk file carries the
            settings hash, its index and member range; a file that does not prove it belongs to this run
            (another run's, corrupt, truncated) is moved aside with a line on stderr and recomputed. Concurrent
            runs on one store claim chunks, so each is computed once. Ctrl-C raises
            :class:`EnsembleInterrupted` (a ``KeyboardInterrupt``) and keeps every finished chunk.
        progress: show a progress bar (members done, rate, ETA).
        devices: local devices to shard each chunk over (default: all).
        process_index, process_count: this process's share of a multi-host run (default
            ``jax.process_index()`` and ``jax.process_count()``, i.e. after ``jax.distributed.initialize``).
            Process ``p`` computes the chunks ``c`` with ``c % process_count == p`` and writes them to ``store``,
            which must be a folder all processes share; every process then waits (up to ``wait_timeout`` s) for
            the other chunks and returns the whole dataset; process 0 writes ``ensemble.nc``.

    Returns:
        ``xarray.Dataset`` with one variable per statistic (``STAT_NAMES``), ``success``, ``result``, the fast
        engine's per-member counters (``ENGINE_COUNTERS``: crossings and grazing for ``"affine"``, redone and
        grazed steps for ``"driveline"``; none for diffrax), and ``poincare`` when asked; dimensions named after
        the grid fields and ``realisation``; attributes with the settings, the solver settings, the engine, the
        seed and the package versions. Failed members keep NaN statistics and
        ``success = False``: select ``ds.where(ds.success)`` for statistics over the valid ones.
    """
    plan = plan_ensemble(model, grid=grid, realisations=realisations, pitch=pitch, seed=seed, transient=transient,
                         duration=duration, unit=unit, cycles_per_segment=cycles_per_segment, n_poincare=n_poincare,
                         rtol=rtol, atol=atol, chunk_size=chunk_size, memory_budget_mb=memory_budget_mb, store=store,
                         progress=progress, devices=devices, max_steps=max_steps, process_index=process_index,
                         process_count=process_count, wait_timeout=wait_timeout, solver=solver,
                         batch_width=batch_width)
    return execute_ensemble(plan)
