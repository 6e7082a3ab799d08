"""Lyapunov exponents by tangent-linear propagation (jax.jvp) with QR re-orthonormalisation.

Method (Benettin et al. 1980; Shimada and Nagashima 1979): integrate the state ``y`` together with ``k``
tangent vectors ``Q`` (an ``n x k`` matrix) under ``dQ/dt = J(t, y) Q``, where ``J Q`` is computed by
``jax.linearize`` of the vector field (no hand-written Jacobian). Every ``interval`` time units ``Q`` is
re-orthonormalised by a QR decomposition and ``log|R_ii|`` is accumulated; the exponents are the accumulated
logs divided by the elapsed time. The integration of each interval is a diffrax solve with the model's
stiffness breakpoints and mesh-cycle jumps as ``step_ts``/``jump_ts``.

Discontinuities: the backlash function is continuous, so the tangent dynamics need no correction across
contact changes; the pitch-deviation jumps are jumps in time, not on a state-dependent surface, so the
tangent map is the identity across them. The clutch friction ``sgn(psi')`` of Eq. 2 jumps on a state surface,
where a plain jvp (the derivative of ``sign`` is zero) silently drops the saltation term: rattlejax uses the
smoothed sign (``DualStageClutch.rate_width > 0``, the default driveline's 1e-3 rad/s) and
:func:`lyapunov_spectrum` refuses a driveline with the exact sign. The convergence study of the smoothing
is ``benchmarks/clutch_smoothing.py`` (on the benchmarks page).

Engines: :func:`lyapunov_map` runs Eq. 7 grids on the exact affine engine where it applies
(:mod:`rattlejax._dynamics.lyapunov_affine`: the same QR scheme, the tangent of each exact step map by ``jax.jvp``)
and on the diffrax tangent flow otherwise; :func:`lyapunov_spectrum` is always the diffrax path.

References: ChaosTools.jl ``lyapunovspectrum``; Sprott, *Chaos and Time-Series Analysis* (2003) for the
reference exponents used in the tests.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Mapping
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._analysis.plots import plot_exponent_map
from .._ensembles.ensemble import _ChunkStore, _config_hash, _sharded  # the ensemble store and sharding
from .._kernels.clutch import DualStageClutch
from .._models.model_base import AbstractRattleModel
from .._paths import check_points, set_path
from .._solver.affine_engine import resolve_engine
from .._solver.batching import pad_rows, padded_size
from .._solver.solve import (
    RattlejaxSolverWarning,
    SolveConfig,
    SolverError,
    SolverSettings,
    integrate_field,
    solve,
    solve_traced,
    solver_settings,
)
from .._typing import Array, Float, ScalarLike
from .._validation import check_choice, check_int, check_nonnegative, check_positive, check_writable_folder, finite_float
from .lyapunov_affine import lyapunov_affine
from .lyapunov_driveline import lyapunov_driveline
from .lyapunov_result import LyapunovResult, estimates
from .map_chunks import KEYS as MAP_KEYS, default_chunk_size, run_chunks


def _field_of(system):
    if isinstance(system, AbstractRattleModel):
        return system.vector_field
    return system


def _tangent_field(f):
    def rhs(t, state, args):
        y, q = state
        fy, lin = jax.linearize(lambda yy: f(t, yy, args), y)
        return fy, jax.vmap(lin, in_axes=1, out_axes=1)(q)

    return rhs


# --- single-member core (traced) ---------------------------------------------------------------------------
def lyapunov_traced(system, y0: Float[Array, " n"], t0: ScalarLike, interval: ScalarLike, n_intervals: int, k: int,
                    rtol: ScalarLike, atol: ScalarLike, *, solver: str = "tsit5", n_cycles: int = 0,
                    max_steps: int = 100_000, n_blocks: int = 10, args=None) -> LyapunovResult:
    """Pure, jit/vmap-able core of :func:`lyapunov_spectrum` (no transient, no validation): one member.

    Each interval is one solve of the state and its ``k`` tangents with the library's step-size controller
    (:func:`rattlejax._solver.solve.step_size_controller`: a model's stiffness kinks and cycle jumps over
    ``n_cycles`` mesh cycles from the cycle of ``t0``; a plain vector field gets the PID controller)."""
    model = system if isinstance(system, AbstractRattleModel) else None
    rhs = _tangent_field(_field_of(system))
    q0 = jnp.eye(y0.shape[0], k, dtype=y0.dtype)
    config = SolveConfig(solver=solver, n_cycles=n_cycles, max_steps=max_steps)

    def one(carry, i):
        y, q, ok = carry
        ta = t0 + i * interval
        tb = t0 + (i + 1.0) * interval
        # the controller's breakpoints are those of the whole run (from the cycle of t0), as one solve would see
        (y1, q1), result = integrate_field(rhs, (y, q), ta, tb, rtol, atol, config, model=model, args=args,
                                           controller_t0=t0)
        qn, r = jnp.linalg.qr(q1)
        d = jnp.diagonal(r)
        logs = jnp.log(jnp.abs(d))
        qn = qn * jnp.sign(d)[None, :]
        ok = ok & (result == 0) & jnp.all(jnp.isfinite(logs))
        return (y1, qn, ok), logs

    idx = jnp.arange(n_intervals, dtype=jnp.result_type(interval))
    (_, _, ok), logs = jax.lax.scan(one, (y0, q0, jnp.asarray(True)), idx)
    return estimates(logs, interval, n_blocks, ok)


@eqx.filter_jit
def _lyapunov_jit(system, y0, t0, interval, rtol, atol, args, *, n_intervals, k, solver, n_cycles, max_steps, n_blocks):
    return lyapunov_traced(system, y0, t0, interval, n_intervals, k, rtol, atol, solver=solver, n_cycles=n_cycles,
                           max_steps=max_steps, n_blocks=n_blocks, args=args)


# --- host layer: validation and conversion -----------------------------------------------------------------
def _check_smooth_clutch(system):
    # any dual-stage clutch in the model's tree (the drivelines carry one in their parameters)
    clutches = [c for c in jax.tree_util.tree_leaves(system, is_leaf=lambda x: isinstance(x, DualStageClutch))
                if isinstance(c, DualStageClutch)]
    if any(float(jnp.min(c.rate_width)) <= 0.0 for c in clutches):
        raise ValueError(
            "clutch rate_width = 0: the exact friction sign has zero derivative, so tangent dynamics would drop "
            "the friction jump; use a smoothed clutch (rate_width > 0, e.g. 1e-3 rad/s)"
        )


def _step_limit(settings: SolverSettings, max_steps_per_interval) -> int:
    limit = settings.max_steps if max_steps_per_interval is None else max_steps_per_interval
    return check_int("max_steps_per_interval", limit, lower=1)


@dataclasses.dataclass(frozen=True)
class _SpectrumPlan:
    """What :func:`lyapunov_spectrum` runs, in the model's time unit (host values, validated)."""

    transient: float
    interval: float
    n_intervals: int
    n_blocks: int
    n_cycles: int


def _spectrum_plan(system, is_model: bool, *, duration, transient, interval, unit, n_blocks) -> _SpectrumPlan:
    check_choice("unit", unit, ("time", "mesh", "excitation") if is_model else ("time",))
    scale = system.time_scale(unit) if is_model else 1.0
    duration = finite_float("duration", duration) * scale
    transient = finite_float("transient", transient) * scale
    check_positive("duration", duration)
    if transient < 0:
        raise ValueError(f"transient = {transient!r} is out of range: allowed transient >= 0")
    if interval is None:
        interval = float(system.mesh_period) if is_model else 1.0
    else:
        interval = finite_float("interval", interval) * scale
    check_positive("interval", interval)
    n_intervals = int(round(duration / interval))
    n_blocks = check_int("n_blocks", n_blocks, lower=2)
    if n_intervals < n_blocks:
        read = (f" (duration = {duration / scale:g} read in unit = {unit!r}: {duration:.6g} "
                f"{system.time_unit if is_model else 'time units'}; unit=\"excitation\" counts excitation periods)"
                if is_model else "")
        raise ValueError(f"duration / interval = {n_intervals} intervals is fewer than n_blocks = {n_blocks}{read}")
    n_cycles = system.cycles_spanned(transient, transient + duration) if is_model else 0
    return _SpectrumPlan(transient, interval, n_intervals, n_blocks, n_cycles)


@eqx.filter_jit
def _field_transient(field, y0, t1, rtol, atol, args, config):
    return integrate_field(field, y0, 0.0, t1, rtol, atol, config, args=args)


def _after_transient(system, is_model: bool, y0, plan: _SpectrumPlan, settings: SolverSettings, args):
    """The state after ``plan.transient`` (state only; a failed transient raises :class:`SolverError`)."""
    if plan.transient <= 0:
        return y0
    if is_model:
        return solve(system, plan.transient, y0=y0, solver=settings, on_failure="raise").ys[-1]
    config = SolveConfig(solver=settings.method, max_steps=settings.max_steps)
    f = lambda v: jnp.asarray(v, dtype=float)
    y1, result = _field_transient(system, y0, f(plan.transient), f(settings.rtol), f(settings.atol), args, config)
    if int(result) != 0:
        raise SolverError(f"the transient of {plan.transient} time units failed (diffrax result {int(result)})")
    return y1


def lyapunov_spectrum(
    system,
    y0=None,
    *,
    duration: float,
    transient: float = 0.0,
    interval: float | None = None,
    k: int | None = None,
    unit: str = "time",
    solver: "SolverSettings | str | None" = None,
    rtol: float | None = None,
    atol: float | None = None,
    n_blocks: int = 10,
    max_steps_per_interval: int | None = None,
    args=None,
) -> LyapunovResult:
    """The first ``k`` Lyapunov exponents of a rattlejax model or of any vector field ``f(t, y, args)``.

    Method: tangent-linear propagation with ``jax.jvp`` and QR re-orthonormalisation (module docstring), always
    by diffrax: this is the general and reference path (any model or vector field, any ``y0``, ``interval`` and
    transient). For Eq. 7 members in the affine engine's scope, :func:`rattlejax.lyapunov_affine` (exact step
    maps, no tolerance) is the fast path; :func:`lyapunov_map` uses it by default.
    Layers: this function validates and converts on the host, integrates the transient, and calls a jitted
    single-member core (:func:`lyapunov_traced`); :func:`lyapunov_map` is the vectorised layer over a grid.

    Args:
        system: a rattlejax model (e.g. :class:`rattlejax.GearRattle1DOF`) or a callable ``f(t, y, args)``.
        y0: initial state (default: the model's rest state; required for a callable).
        duration: averaging time after the transient, in ``unit``.
        transient: time integrated (state only) before averaging starts, in ``unit``.
        interval: re-orthonormalisation interval in ``unit`` (default: one mesh period for a model, 1 otherwise).
        k: number of exponents (default: all, ``n``; ``k=1`` is the cheaper largest exponent alone).
        unit: ``"time"``, ``"mesh"`` or ``"excitation"`` (the latter two for models only).
        solver: :class:`rattlejax.SolverSettings` (or a method name): method and tolerances (applied to state and
            tangents), ``max_steps`` (the transient's and each interval's step limit); ``rtol``, ``atol`` and
            ``max_steps_per_interval``, given, override its fields.
        n_blocks: blocks for the standard error (default 10).
        max_steps_per_interval: step limit of each interval's solve (default: the settings' ``max_steps``).

    Returns:
        :class:`LyapunovResult`; exponents are per unit of the model's time (``t*`` for Eq. 7, 1/s for Eq. 1/3).

    Raises:
        ValueError: for invalid arguments, or a driveline whose clutch uses the exact friction sign.
        SolverError: when the transient fails.
    """
    is_model = isinstance(system, AbstractRattleModel)
    if not is_model and not callable(system):
        raise ValueError(f"system = {system!r} must be a rattlejax model or a callable f(t, y, args)")
    settings = solver_settings(solver, rtol=rtol, atol=atol)
    max_steps = _step_limit(settings, max_steps_per_interval)
    plan = _spectrum_plan(system, is_model, duration=duration, transient=transient, interval=interval, unit=unit,
                          n_blocks=n_blocks)
    if y0 is None:
        if not is_model:
            raise ValueError("y0 is required when system is a callable")
        y0 = system.rest_state()
    y0 = jnp.asarray(y0, dtype=float)
    n = y0.shape[0]
    k = n if k is None else check_int("k", k, lower=1, upper=n)
    if is_model:
        _check_smooth_clutch(system)
    y0 = _after_transient(system, is_model, y0, plan, settings, args)
    f = lambda v: jnp.asarray(v, dtype=float)
    res = _lyapunov_jit(system, y0, f(plan.transient), f(plan.interval), f(settings.rtol), f(settings.atol), args,
                        n_intervals=plan.n_intervals, k=k, solver=settings.method, n_cycles=plan.n_cycles,
                        max_steps=max_steps, n_blocks=plan.n_blocks)
    if not bool(np.all(np.asarray(res.success))):
        hint = ("; in float32 (RATTLEJAX_FLOAT32) the default tolerances cannot be met: loosen rtol and atol"
                if not jax.config.jax_enable_x64 else "")
        warnings.warn(f"lyapunov_spectrum: a solve failed (step limit or non-finite values), so the exponents "
                      f"{np.asarray(res.exponents)} are not valid (result.success is False){hint}",
                      RattlejaxSolverWarning, stacklevel=2)
    return res


def largest_lyapunov_two_trajectory(
    system, y0=None, *, duration: float, transient: float = 0.0, interval: float | None = None,
    separation: float = 1e-6, rtol: float = 1e-12, atol: float = 1e-12, solver: str = "tsit5",
) -> float:
    """Largest exponent from two nearby trajectories renormalised every ``interval`` (Benettin's original
    method): a cross-check of the tangent method that needs no derivatives. Same units as
    :func:`lyapunov_spectrum`; ``duration``, ``transient`` and ``interval`` in model time units
    (``interval`` defaults to one mesh period).

    The separation must be much larger than the integration error of either trajectory (else solver noise,
    not the dynamics, grows it: at rtol 1e-10 a separation of 1e-8 gave 0.06 instead of 0.0098 for the paper's
    case) and much smaller than the attractor; the defaults (1e-6 at rtol 1e-12) suit Eq. 7."""
    if not isinstance(system, AbstractRattleModel):
        raise ValueError("largest_lyapunov_two_trajectory takes a rattlejax model")
    check_positive("separation", separation)
    interval = float(system.mesh_period) if interval is None else finite_float("interval", interval)
    check_positive("interval", interval)
    check_nonnegative("transient", transient)
    duration = finite_float("duration", duration)
    if not duration >= interval:
        raise ValueError(f"duration = {duration!r} is out of range: allowed duration >= interval = {interval:g} "
                         f"(model time, {system.time_unit}: at least one renormalisation interval)")
    y = system.rest_state() if y0 is None else jnp.asarray(y0, dtype=float)
    if transient > 0:
        y = solve(system, transient, y0=y, solver=solver, rtol=rtol, atol=atol, on_failure="raise").ys[-1]
    n_intervals = int(round(duration / interval))
    # each interval is its own solve from ta: the cycles one interval can touch, wherever it starts, plus one
    n_cycles = int(math.ceil(interval / float(system.mesh_period))) + 2
    cfg = SolveConfig(solver=solver, n_cycles=n_cycles, save_final=True, max_steps=1_000_000)

    @eqx.filter_jit
    def run(system, y, t0):
        def one(carry, i):
            ya, yb = carry
            ta = t0 + i * interval
            tb = ta + interval
            sa = solve_traced(system, ya, ta, tb, rtol, atol, None, None, cfg).ys[-1]
            sb = solve_traced(system, yb, ta, tb, rtol, atol, None, None, cfg).ys[-1]
            d = sb - sa
            dist = jnp.linalg.norm(d)
            return (sa, sa + d * (separation / dist)), jnp.log(dist / separation)

        direction = jnp.ones_like(y) / jnp.sqrt(y.shape[0])
        _, logs = jax.lax.scan(one, (y, y + separation * direction), jnp.arange(n_intervals, dtype=float))
        return jnp.sum(logs) / (n_intervals * interval)

    return float(run(system, y, jnp.asarray(transient, dtype=float)))


# --- vectorised layer: a grid of members -------------------------------------------------------------------
def _grid_points(axes) -> np.ndarray:
    """The points ``(n, len(axes))`` of the grid ``axes`` (outer product in their order, the last fastest)."""
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([a.ravel() for a in mesh], axis=1)


def _point_members(model, paths, points, n_dev: int):
    """The members at ``points`` ``(n, len(paths))`` (one value per parameter path of ``paths``) stacked
    (``eqx.filter_vmap`` of :func:`rattlejax.set_path`), padded with copies of the last member to a multiple of
    ``n_dev`` (dropped afterwards)."""
    points = pad_rows(np.asarray(points), padded_size(points.shape[0], n_dev))

    def build(*values):
        m = model
        for path, v in zip(paths, values):
            m = set_path(m, path, v)
        return m

    return eqx.filter_vmap(build)(*(jnp.asarray(points[:, i]) for i in range(len(paths))))


def _map_axes(model, eta, zeta, grid) -> dict:
    """The map's parameter axes ``{path: 1-d float array}`` (one or two), from ``eta``/``zeta`` or ``grid``."""
    if grid is None:
        if eta is None or zeta is None:
            raise ValueError("lyapunov_map needs eta and zeta (a single-DOF model), or grid = {path: values, ...}")
        grid = {"eta": eta, "zeta": zeta}
    elif eta is not None or zeta is not None:
        raise ValueError("give either eta and zeta, or grid, not both")
    if not isinstance(grid, Mapping) or not 1 <= len(grid) <= 2:
        raise ValueError(f"grid = {grid!r} must map one or two parameter paths to 1-d sequences of values")
    axes = {}
    for path, values in grid.items():
        v = np.atleast_1d(np.asarray(values, dtype=float))
        if v.ndim != 1 or v.size == 0:
            raise ValueError(f"grid[{path!r}] = {values!r} must be a non-empty 1-d sequence")
        axes[str(path)] = v
    # every grid point validated on the host, before compiling (a path the model lacks is named here too)
    mesh = np.meshgrid(*axes.values(), indexing="ij")
    check_points(model, tuple(axes), np.stack([a.ravel() for a in mesh], axis=1))
    return axes


def lyapunov_map(
    model: AbstractRattleModel,
    *,
    eta=None,
    zeta=None,
    grid=None,
    duration: float,
    transient: float = 0.0,
    unit: str = "excitation",
    k: int = 1,
    rtol: float | None = None,
    atol: float | None = None,
    n_blocks: int = 10,
    max_steps_per_interval: int | None = None,
    solver: "SolverSettings | str | None" = None,
    store=None,
    chunk_size: int | None = None,
    progress: bool = False,
):
    """Lyapunov exponents over a grid of one or two model parameters, batched: ``eta x zeta`` of a single-DOF
    model, or any ``grid = {path: values}`` (e.g. a driveline's backlash and clutch hysteresis).

    Every grid member starts from rest, integrates ``transient`` (state only), then ``duration`` with ``k``
    tangent vectors re-orthonormalised once per mesh period (QR, ``log|R_ii|``; Benettin et al. 1980).

    Engines (``solver.engine``, as in :func:`rattlejax.run_ensemble`; chosen by
    :func:`rattlejax._solver.affine_engine.resolve_engine`):

    - ``"affine"``: the exact affine engine of Eq. 7 (:func:`rattlejax.lyapunov_affine`): the tangents are the
      jvp of the exact step maps (the branch maps' linear parts, across a crossing their product), no tolerance;
      one engine batch per ``zeta``. The transient is rounded to whole mesh periods (the averaging starts at a
      mesh-cycle start).
    - ``"driveline"``: the driveline engine of Eq. 3 (:func:`rattlejax.lyapunov_driveline`): the tangents take the
      engine's own Runge-Kutta steps (the variational equation, error-controlled with the state in the fixed-grid
      step and its adaptive redo) at the settings' ``rtol``; transient and window rounded to whole mesh periods.
    - ``"diffrax"``: the tangent ODE (``jax.linearize`` of the vector field) integrated with the model's
      breakpoints by diffrax at ``rtol``/``atol`` (:func:`lyapunov_traced`), the members vmapped and sharded over
      the local devices (``jax.shard_map``).
    - ``"auto"`` (default): the model type's fast engine where every grid member is in its scope
      (:class:`rattlejax.GearRattle1DOF` with exact backlash and pitch jumps, a piecewise-linear stiffness, lumped
      pitch sharing: affine; :class:`rattlejax.Driveline3DOF` with a Sato or constant stiffness, exact pitch jumps
      and the time-only terms shared: driveline) and the settings name no diffrax method or step limit
      (``max_steps_per_interval`` given counts as one), diffrax otherwise.

    Args:
        model: the base model (every grid value is set on it with :func:`rattlejax.set_path`).
        eta, zeta: 1-d sequences of grid values of a single-DOF model (the map's two axes, in that order).
        grid: instead of ``eta``/``zeta``, ``{path: values}`` for one or two parameter paths of any model (e.g.
            ``{"backlash": [...], "clutch.hysteresis": [...]}``); values validated on the host, before compiling.
        duration, transient: averaging time and the state-only time before it, in ``unit`` (``"excitation"``,
            ``"mesh"`` or ``"time"``).
        k: number of exponents (1 to the state size).
        rtol, atol, max_steps_per_interval, solver: :class:`rattlejax.SolverSettings` (or a method name) and
            overrides, as in :func:`lyapunov_spectrum` (tolerances and step limits apply to the diffrax engine;
            ``rtol`` to the driveline engine too).
        n_blocks: blocks for the standard error (default 10).
        store: a folder for the finished chunks of grid points (``chunk_00000.npz`` ...,
            :mod:`rattlejax._dynamics.map_chunks`): a long map interrupted (Ctrl-C raises ``MapInterrupted``, a
            ``KeyboardInterrupt``) keeps them, and a rerun with the same arguments computes only the rest; a folder
            holding another map's chunks is refused before anything runs.
        chunk_size: grid points per chunk (default without a store: all in one batch; with one: about 1/16 of the
            points, in whole rows of the last axis; the last chunk is padded to the same size). On the affine
            engine a member's exponents do not depend on its chunk (on one device count: see the ensembles
            how-to); on the others the batch width can change last bits, which a chaotic member amplifies.
        progress: a progress bar over the chunks' members.

    Returns:
        a :class:`LyapunovResult` of numpy arrays with the leading shape of the grid (``(len(eta), len(zeta))``, or
        one axis per path of ``grid`` in its order); ``success`` flags each member on its own; ``engine`` names the
        engine used and ``engine_reason`` why ``"auto"`` chose diffrax.

    Raises:
        ValueError: invalid arguments, or a named engine for a model out of its scope (naming why), before anything
            is compiled.
    """
    return _run_map(model, _map_plan(model, eta=eta, zeta=zeta, grid=grid, duration=duration, transient=transient,
                                     unit=unit, k=k, rtol=rtol, atol=atol, n_blocks=n_blocks,
                                     max_steps_per_interval=max_steps_per_interval, solver=solver, store=store,
                                     chunk_size=chunk_size, progress=progress))


@dataclasses.dataclass(frozen=True)
class _MapPlan:
    """A :func:`lyapunov_map` call checked on the host: the grid ``paths`` and ``values``, times in model time,
    the engine and why."""

    settings: SolverSettings
    max_steps: int
    paths: tuple
    values: tuple
    k: int
    duration: float
    transient: float
    n_intervals: int
    n_blocks: int
    engine: str
    reason: str | None
    store: Path | None = None
    chunk_size: int | None = None
    progress: bool = False
    key: str = ""
    record: dict | None = None


def _map_plan(model, *, eta=None, zeta=None, grid=None, duration, transient=0.0, unit="excitation", k=1, rtol=None,
              atol=None, n_blocks=10, max_steps_per_interval=None, solver=None, store=None, chunk_size=None,
              progress=False) -> _MapPlan:
    """Every check of :func:`lyapunov_map` (the same arguments), before anything is compiled: raises ``ValueError``
    naming the argument, else the plan :func:`_run_map` runs (the command line checks a study with it)."""
    settings = solver_settings(solver, rtol=rtol, atol=atol)
    max_steps = _step_limit(settings, max_steps_per_interval)
    axes = _map_axes(model, eta, zeta, grid)
    paths, values = tuple(axes), tuple(axes.values())
    check_choice("unit", unit, ("time", "mesh", "excitation"))
    k = check_int("k", k, lower=1, upper=len(model.state_names))
    scale = model.time_scale(unit)
    duration = finite_float("duration", duration) * scale
    transient = finite_float("transient", transient) * scale
    check_positive("duration", duration)
    if transient < 0:
        raise ValueError(f"transient = {transient!r} is out of range: allowed transient >= 0")
    interval = float(model.mesh_period)
    n_intervals = int(round(duration / interval))
    if n_intervals < n_blocks:
        raise ValueError(f"duration covers {n_intervals} mesh periods, fewer than n_blocks = {n_blocks}")
    # each grid value on the base model: a grid over a clutch's rate_width must keep every member smooth
    candidates = [model] + [set_path(model, p, v) for p, vs in axes.items() for v in vs]
    for candidate in candidates:
        _check_smooth_clutch(candidate)
    engine, reason = resolve_engine(settings, candidates, engines=("affine", "driveline"))
    if engine != "diffrax" and settings.engine == "auto" and max_steps_per_interval is not None:
        engine, reason = "diffrax", f"max_steps_per_interval = {max_steps_per_interval} is a diffrax step limit"
    n_points = int(np.prod([v.size for v in values]))
    row = int(values[-1].size)
    if chunk_size is not None:
        chunk_size = check_int("chunk_size", chunk_size, lower=1)
    elif store is not None:
        chunk_size = default_chunk_size(n_points, row)
    record, key = None, ""
    if store is not None:  # what a stored chunk must prove it belongs to (only a store reads it)
        record = dict(model=type(model).__name__, paths=list(paths), values=[v.tolist() for v in values], k=k,
                      duration=duration, transient=transient, n_intervals=n_intervals, n_blocks=n_blocks,
                      engine=engine, solver=settings.asdict(), max_steps=max_steps, chunk_size=chunk_size,
                      model_leaves=[np.asarray(leaf).tolist() for leaf in jax.tree_util.tree_leaves(model)])
        key = _config_hash(record)
        store = Path(store)
        check_writable_folder("store", store)
        _ChunkStore(store, key, record).check_settings()
    return _MapPlan(settings, max_steps, paths, values, k, duration, transient, n_intervals, n_blocks, engine, reason,
                    store, chunk_size, bool(progress), key, record)


def _run_map(model, plan: _MapPlan):
    """Run a :func:`_map_plan` (see :func:`lyapunov_map`): in one batch, or in chunks of grid points (stored where
    the plan has a store, :mod:`rattlejax._dynamics.map_chunks`)."""
    shape = tuple(v.size for v in plan.values)
    points = _grid_points(plan.values)
    if plan.chunk_size is None:
        flat = _run_points(model, plan, points)
    else:
        flat = run_chunks(points, lambda pts: _run_points(model, plan, pts), chunk_size=plan.chunk_size,
                             row=int(plan.values[-1].size), store=plan.store, key=plan.key, record=plan.record,
                             progress=plan.progress)
    # a failed member's exponents are not exponents: NaN, as an ensemble's failed member is, and said
    ok = np.asarray(flat["success"], dtype=bool)
    if not np.all(ok):
        flat = dict(flat)
        for key in ("exponents", "stderr", "running", "block_exponents"):
            a = np.array(flat[key], dtype=float)
            a[~ok] = np.nan
            flat[key] = a
        warnings.warn(f"lyapunov_map: {int(np.sum(~ok))} of {ok.size} members failed (step limit or non-finite "
                      "values): their exponents are NaN (result.success is False there)", stacklevel=3)
    # labelled with the model's time unit, so a figure of it says what the exponents are per
    return LyapunovResult(*(np.asarray(flat[k]).reshape(shape + np.shape(flat[k])[1:]) for k in MAP_KEYS),
                          engine=plan.engine, engine_reason=plan.reason if plan.engine == "diffrax" else None,
                          time_unit=model.time_unit)


def _run_points(model, plan: _MapPlan, points) -> dict:
    """The map's arrays (``MAP_KEYS``, leading axis the points) at ``points`` ``(n, len(plan.paths))``."""
    settings, max_steps, paths, k = plan.settings, plan.max_steps, plan.paths, plan.k
    duration, transient, n_intervals, n_blocks = plan.duration, plan.transient, plan.n_intervals, plan.n_blocks
    interval = float(model.mesh_period)
    n = points.shape[0]

    def take(res: LyapunovResult) -> dict:  # the MAP_KEYS arrays, without the padding
        arrays = dict(exponents=res.exponents, stderr=res.stderr, running=res.running, times=res.times,
                      block_exponents=res.block_exponents, success=res.success)
        return {key: np.asarray(arrays[key])[:n] for key in MAP_KEYS}

    if plan.engine == "affine":
        return take(lyapunov_affine(_point_members(model, paths, points, 1), duration=duration, transient=transient,
                                    unit="time", k=k, n_blocks=n_blocks))
    if plan.engine == "driveline":
        return take(lyapunov_driveline(_point_members(model, paths, points, 1), duration=duration,
                                       transient=transient, unit="time", k=k, n_blocks=n_blocks, rtol=settings.rtol))
    n_dev = len(jax.local_devices())
    batch = _point_members(model, paths, points, n_dev)
    n_cycles = model.cycles_spanned(0.0, transient + duration, spare=3)
    cfg = SolveConfig(solver=settings.method, n_cycles=n_cycles, save_final=True, max_steps=settings.max_steps)
    f = lambda v: jnp.asarray(v, dtype=float)  # noqa: E731
    t_tr, t_int = f(transient), f(interval)

    def run(batch, rt, at):
        def member(m):
            y = m.rest_state()
            if transient > 0:
                y = solve_traced(m, y, 0.0, t_tr, rt, at, None, None, cfg).ys[-1]
            return lyapunov_traced(m, y, t_tr, t_int, n_intervals, k, rt, at, solver=settings.method, n_cycles=n_cycles,
                                   max_steps=max_steps, n_blocks=n_blocks)

        return eqx.filter_vmap(member)(batch)

    mapped, place = _sharded(run, n_dev)
    return take(mapped(place(batch), f(settings.rtol), f(settings.atol)))


def plot_lyapunov_map(result: LyapunovResult, eta=None, zeta=None, path=None, ax=None, *, grid=None,
                      unit: str | None = None):
    """Heat map of the largest exponent of a :func:`lyapunov_map` result: over ``eta x zeta`` (log-scaled zeta
    axis, per unit ``t*``), or over the two paths of the ``grid`` the map was run on (rows the first path,
    columns the second, log-scaled when its values are positive and span more than a factor of 10; exponents in
    the model's time unit, 1/s for a driveline). Members that failed are left blank (NaN); a dot marks the members
    whose largest exponent is above zero by more than two standard errors; ``unit`` names the exponents' unit in
    the title (default: per unit ``t*`` over ``eta x zeta``; over a ``grid``, from the result's ``time_unit``: ``1/s``
    or per unit ``t*``). Returns the matplotlib axes
    (drawn by :func:`rattlejax.plot_exponent_map`)."""
    largest, ok = np.asarray(result.exponents[..., 0]), np.asarray(result.success)
    # significant chaos: above zero by more than two standard errors of the block estimate
    marked = largest - 2 * np.asarray(result.stderr[..., 0]) > 0
    if grid is None:
        if eta is None or zeta is None or np.ndim(largest) != 2:
            raise ValueError(f"plot_lyapunov_map: give the map's axes, eta = ... and zeta = ... (the eta x zeta map "
                             f"of lyapunov_map(model, etas, zeta=zetas)), or grid = the grid of "
                             f"lyapunov_map(model, grid=...); got eta = {eta!r}, zeta = {zeta!r} and a map of shape "
                             f"{np.shape(largest)}")
        return plot_exponent_map(largest, ok, eta, zeta, path=path, ax=ax, marked=marked,
                                 **({} if unit is None else {"unit": unit}))
    if not isinstance(grid, Mapping) or len(grid) != 2:
        raise ValueError(f"grid = {grid!r}: a map over two parameter paths can be drawn (one axis per path)")
    (rows, r_values), (cols, c_values) = ((p, np.asarray(v, dtype=float)) for p, v in grid.items())
    col_log = bool(np.all(c_values > 0) and c_values.max() > 10 * c_values.min())
    if unit is None:
        unit = {"s": "1/s", "t*": "per unit t*"}.get(result.time_unit,
                                                   "1/s" if result.engine == "driveline" else "per model time unit")
    from .._models.path_units import axis_label

    si = result.time_unit == "s" or result.engine == "driveline"
    return plot_exponent_map(largest, ok, r_values, c_values, path=path, ax=ax, row_label=axis_label(rows, not si),
                             col_label=axis_label(cols, not si), col_log=col_log, unit=unit, marked=marked)
