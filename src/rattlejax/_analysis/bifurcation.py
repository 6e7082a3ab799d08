"""Poincare sampling, period detection, bifurcation diagrams (independent and continuation) and regime maps."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .impacts import impact_statistics
from .metrics import rms_dynamic_force
from .._paths import check_points, setter as _setter
from .._models.model_base import AbstractRattleModel
from .._solver.affine_engine import resolve_engine
from .._solver.affine_samples import affine_sample_cycles
# (stacked, not vmapped: every array leaf gets the member axis, where a vmapped setter leaves the leaves it does not
# touch unbatched)
from .._solver.batching import stack_trees
from .._solver.solve import SolverSettings, SolveConfig, sample_with_integrals, solve_traced, solver_settings
from .._validation import check_choice, check_int

SAMPLES_PER_CYCLE = 32  # a power of two, so sample j * T_z / 32 with j = 32 n is exactly the cycle start n T_z



def sample_cycles(model, y0, first_cycle, transient_cycles: int, n_cycles: int, rtol, atol, *,
                  samples_per_cycle: int = SAMPLES_PER_CYCLE, max_steps: int | None = None,
                  solver: "str | SolverSettings | None" = None, integrand=None):
    """Traced: integrate from the start of ``first_cycle`` over ``transient_cycles`` unsaved mesh cycles, then save
    ``samples_per_cycle`` states per cycle over ``n_cycles`` cycles plus the final state.

    Returns ``(ts, ys, result)`` with ``ts`` of shape ``(n_cycles * samples_per_cycle + 1,)``; ``ys[::samples_per_cycle]``
    are the Poincare samples at the cycle starts ``n T_z``, ``ys[-1]`` is the state at the end.

    ``solver``: a :class:`rattlejax.SolverSettings` or a method name (its method and ``max_steps`` are used here;
    the tolerances are the traced ``rtol``, ``atol``); ``max_steps``, given, overrides the settings' limit.

    ``integrand`` ``(t, y) -> (n_q,)``, given: also ``Q``, its integral over the saved cycles (from the first saved
    sample to the end; :func:`rattlejax._solver.solve.sample_with_integrals`), and ``(ts, ys, Q, result)`` is
    returned (with ``transient_cycles = 0``).
    """
    if isinstance(solver, SolverSettings):
        method, max_steps = solver.method, solver.max_steps if max_steps is None else max_steps
    else:
        method = SolverSettings().method if solver is None else solver
        max_steps = SolverSettings().max_steps if max_steps is None else max_steps
    period = model.mesh_period
    start = first_cycle + transient_cycles
    j = jnp.arange(n_cycles * samples_per_cycle + 1, dtype=jnp.result_type(period))
    ts = (start + j / samples_per_cycle) * period
    cfg = SolveConfig(solver=method, n_cycles=transient_cycles + n_cycles + 2, save_final=False, max_steps=max_steps)
    if integrand is not None:
        if transient_cycles:
            raise ValueError("sample_cycles integrates over the saved cycles only: transient_cycles must be 0")
        ys, q, result = sample_with_integrals(model, y0, first_cycle * period, ts, rtol, atol, integrand, cfg)
        return ts, ys, q, result
    sol = solve_traced(model, y0, first_cycle * period, ts[-1], rtol, atol, ts, None, cfg)
    return sol.ts, sol.ys, sol.result


def detect_period(points, *, max_period: int = 64, rtol: float = 1e-4) -> np.ndarray:
    """Smallest ``p <= max_period`` with ``points[n + p] == points[n]`` (to ``rtol`` of the points' spread or size)
    over the last half of the samples, and for a long period over at least one whole period of pairs (the last
    ``2 p`` samples); 0 when none (quasi-periodic or chaotic). A period ``p`` needs ``n >= 2 p`` samples (24 samples
    see periods up to 11; the forcing period of the paper's data is 12 mesh periods). Comparing the last half alone
    took a period 24 from 12 pairs of a 72-sample window of a member that is not periodic (its largest Lyapunov
    exponent +0.006).

    Args:
        points: Poincare samples, shape ``(..., n, d)`` (``n`` samples of a ``d``-dimensional state).

    Returns:
        integer periods in units of the sampling interval, shape ``(...)``.
    """
    x = np.asarray(points, dtype=float)
    finite = np.all(np.isfinite(x), axis=(-2, -1))
    x = np.where(np.isfinite(x), x, 0.0)
    n = x.shape[-2]
    tail = x[..., n // 2 :, :]
    # tolerance relative to the spread of the points, or to their size when they barely spread (a fixed point)
    scale = np.maximum(np.ptp(x, axis=-2).max(-1), np.abs(x).max(axis=(-2, -1))) + 1e-300
    out = np.zeros(x.shape[:-2], dtype=int)
    done = np.zeros(x.shape[:-2], dtype=bool)
    for p in range(1, min(max_period, tail.shape[-2] - 1) + 1):
        seg = x[..., n - max(tail.shape[-2], min(2 * p, n)):, :]  # at least p pairs where the window holds them
        err = np.abs(seg[..., p:, :] - seg[..., :-p, :]).max(axis=(-2, -1))
        hit = (err <= rtol * scale) & ~done & finite
        out[hit] = p
        done |= hit
    return out


@dataclasses.dataclass(frozen=True)
class BifurcationDiagram:
    """Poincare samples (once per mesh period) against a parameter.

    Attributes:
        values: parameter values in sweep order, shape ``(n_values,)``.
        samples: Poincare samples of the state, shape ``(n_values, n_samples, n_state)``.
        final: state at the end of each value's run, shape ``(n_values, n_state)``.
        period: detected period in mesh periods (0 = aperiodic, -1 = the solve failed), shape ``(n_values,)``.
        success: solver success per value.
        mode: ``"independent"`` or ``"continuation-up"`` / ``"continuation-down"``.
        param: parameter name.
        engine: the engine that computed it (``"affine"``, ``"driveline"`` or ``"diffrax"``; see ``SolverSettings.engine``).
    """

    values: np.ndarray
    samples: np.ndarray
    final: np.ndarray
    period: np.ndarray
    success: np.ndarray
    mode: str
    param: str
    engine: str = "diffrax"

    def __post_init__(self):
        # a failed value has no period: -1, not the 0 ("aperiodic") of its unfinished samples
        object.__setattr__(self, "period", _failed_as(self.period, self.success))


def _failed_as(values, success, sentinel: int = -1) -> np.ndarray:
    """``values`` (integers) with ``sentinel`` where ``success`` is False."""
    return np.where(np.asarray(success, dtype=bool), np.asarray(values), sentinel).astype(np.asarray(values).dtype)


def bifurcation_diagram(
    model: AbstractRattleModel,
    param,
    values,
    *,
    mode: str = "independent",
    transient_cycles: int = 240,
    n_samples: int = 120,
    y0=None,
    rtol: float | None = None,
    atol: float | None = None,
    period_rtol: float = 1e-4,
    solver: "SolverSettings | str | None" = None,
    max_steps: int | None = None,
) -> BifurcationDiagram | tuple[BifurcationDiagram, BifurcationDiagram]:
    """Bifurcation diagram of ``model`` against ``param``, sampled once per mesh period (the paper's Fig. 5).

    Modes:
        ``"independent"``: every value from the same initial state (``y0``, default rest), all values in one
        vmapped solve. ``"continuation"``: the values are swept up, then down; each value starts from the
        previous value's final state and time (warm start), which follows a branch and exposes hysteresis and
        coexisting regimes. Returns ``(up, down)`` for ``"continuation"``.

    Args:
        model: a single-DOF or driveline model.
        param: field name (``"eta"``, ``"zeta"``, ``"mean_force"``, ...) or a callable ``(model, value) -> model``.
        values: parameter values, shape ``(n_values,)``.
        mode: ``"independent"`` (default) or ``"continuation"`` (see Modes).
        transient_cycles: mesh cycles discarded per value (default 240 = 20 excitation periods for z1 = 24).
        n_samples: Poincare samples kept per value (default 120).
        y0: the initial state, shape ``(n_state,)`` (default: the model's rest state); for ``"continuation"`` the
            state the upward sweep starts from.
        rtol, atol, max_steps: override ``solver``'s fields.
        period_rtol: tolerance of the period detection relative to the samples' scale (default 1e-4,
            :func:`rattlejax.detect_period`).
        solver: :class:`rattlejax.SolverSettings` (or a method name); ``rtol``, ``atol``, ``max_steps``, given,
            override its fields. Its ``engine`` (default ``"auto"``) runs the exact affine engine where every value's
            model is in its scope (Eq. 7 with exact backlash, exact pitch jumps, piecewise-linear stiffness; the
            samples are its exact states at the cycle starts), the driveline engine for Eq. 3 models in its scope
            (:func:`rattlejax.solve_driveline_ensemble`; its step-end states at the cycle starts, at ``rtol``),
            else diffrax; a named engine out of scope raises ``ValueError``. The diagram's ``engine`` field names
            the engine used.

    Returns:
        A :class:`BifurcationDiagram` (``samples`` of shape ``(n_values, n_samples, n_state)``, ``period`` in mesh
        periods, 0 where none was found), or ``(up, down)`` for ``"continuation"``.
    """
    check_choice("mode", mode, ("independent", "continuation"))
    transient_cycles = check_int("transient_cycles", transient_cycles, lower=0)
    n_samples = check_int("n_samples", n_samples, lower=2)
    settings = solver_settings(solver, rtol=rtol, atol=atol, max_steps=max_steps)
    rtol, atol = settings.rtol, settings.atol
    vals = np.atleast_1d(np.asarray(values, dtype=float))
    setter = _setter(param)
    check_points(model, [setter], vals[:, None])  # every value on the host, before compiling
    models = [setter(model, v) for v in vals]
    name = param if isinstance(param, str) else getattr(param, "__name__", "param")
    y_start = model.rest_state() if y0 is None else jnp.asarray(y0, dtype=float)
    spm = SAMPLES_PER_CYCLE
    f = lambda v: jnp.asarray(v, dtype=float)
    engine, _ = resolve_engine(settings, models, engines=("affine", "driveline"))

    if engine == "affine":
        return _affine_diagram(models, vals, mode, transient_cycles, n_samples, np.asarray(y_start), name,
                               period_rtol)
    if engine == "driveline":
        return _driveline_diagram(models, vals, mode, transient_cycles, n_samples, np.asarray(y_start), name,
                                  period_rtol, rtol)

    if mode == "independent":
        batch = eqx.filter_vmap(lambda v: setter(model, v))(jnp.asarray(vals))

        @eqx.filter_jit
        def run(batch, y0, rtol, atol):
            return eqx.filter_vmap(
                lambda m: sample_cycles(m, y0, 0.0, transient_cycles, n_samples, rtol, atol, solver=settings)
            )(batch)

        ts, ys, res = run(batch, y_start, f(rtol), f(atol))
        samples = np.asarray(ys[:, :-1:spm])
        return BifurcationDiagram(vals, samples, np.asarray(ys[:, -1]),
                                  detect_period(samples, rtol=period_rtol), np.asarray(res) == 0, mode, name)

    @eqx.filter_jit
    def sweep(batch, cycle0, y0, rtol, atol):
        def step(carry, m):
            cycle, y = carry
            _, ys, res = sample_cycles(m, y, cycle, transient_cycles, n_samples, rtol, atol, solver=settings)
            return (cycle + transient_cycles + n_samples, ys[-1]), (ys[:-1:spm], ys[-1], res)

        return jax.lax.scan(step, (cycle0, y0), batch)[1]

    out = []
    cycle0 = 0.0
    for direction, order in (("up", slice(None)), ("down", slice(None, None, -1))):
        b = eqx.filter_vmap(lambda v: setter(model, v))(jnp.asarray(vals[order]))
        # the down sweep goes on in time too (the forcing phase at its start is the up sweep's end)
        samples, final, res = sweep(b, f(cycle0), y_start, f(rtol), f(atol))
        cycle0 += vals.size * (transient_cycles + n_samples)
        samples = np.asarray(samples)
        out.append(BifurcationDiagram(vals[order], samples, np.asarray(final), detect_period(samples, rtol=period_rtol),
                                      np.asarray(res) == 0, f"continuation-{direction}", name))
        y_start = jnp.asarray(final[-1])  # the down sweep starts where the up sweep ended
    return tuple(out)


def _engine_diagram(models, vals, mode, transient_cycles, n_samples, y_start, name, period_rtol, engine, sample):
    """:func:`bifurcation_diagram` on a fast engine. ``sample(batch, y0, first_cycle)`` runs a stacked batch from
    the start of cycle ``first_cycle`` over ``transient_cycles`` and ``n_samples`` cycles and returns its states at
    the ``n_samples`` cycle starts ``(B, n_samples, d)``, its final states ``(B, d)`` and its success ``(B,)``."""
    if mode == "independent":
        samples, final, ok = sample(stack_trees(models), y_start, 0)
        return BifurcationDiagram(vals, samples, final, detect_period(samples, rtol=period_rtol), ok, mode, name,
                                  engine)
    res = []
    y, cycle = y_start, 0
    for direction, order in (("up", slice(None)), ("down", slice(None, None, -1))):
        samples, final, ok = [], [], []
        for m in models[order]:
            s, f, o = sample(stack_trees([m]), y, cycle)
            samples.append(s[0])
            final.append(f[0])
            ok.append(o[0])
            y, cycle = final[-1], cycle + transient_cycles + n_samples  # warm start: state and time go on
        samples = np.asarray(samples)
        res.append(BifurcationDiagram(vals[order], samples, np.asarray(final), detect_period(samples, rtol=period_rtol),
                                      np.asarray(ok), f"continuation-{direction}", name, engine))
    return tuple(res)


def _affine_diagram(models, vals, mode, transient_cycles, n_samples, y_start, name, period_rtol):
    """:func:`bifurcation_diagram` on the affine engine (the samples: its exact states at the cycle starts)."""
    spm = SAMPLES_PER_CYCLE

    def sample(batch, y0, cycle):
        out = affine_sample_cycles(batch, y0, cycle, transient_cycles, n_samples, samples_per_cycle=spm)
        return out["ys"][:, :-1:spm], out["ys"][:, -1], out["code"] == 0

    return _engine_diagram(models, vals, mode, transient_cycles, n_samples, y_start, name, period_rtol, "affine",
                           sample)


def _driveline_diagram(models, vals, mode, transient_cycles, n_samples, y_start, name, period_rtol, rtol):
    """:func:`bifurcation_diagram` on the driveline engine (Eq. 3; the samples: its step-end states at the cycle
    starts, every one a step end of its grid, at ``rtol``)."""
    from .._solver.driveline_samples import driveline_sample_cycles

    def sample(batch, y0, cycle):
        out = driveline_sample_cycles(batch, y0, cycle, transient_cycles, n_samples,
                                      samples_per_cycle=SAMPLES_PER_CYCLE, rtol=rtol)
        return out["samples"], out["final"], out["code"] == 0

    return _engine_diagram(models, vals, mode, transient_cycles, n_samples, y_start, name, period_rtol, "driveline",
                           sample)


@dataclasses.dataclass(frozen=True)
class RegimeMap:
    """Regimes over a two-parameter grid: arrays of shape ``(len(x_values), len(y_values))``.

    Attributes:
        impact_class: 0 none, 1 single-sided, 2 double-sided (see :data:`rattlejax.IMPACT_CLASSES`); -1 where the
            solve failed.
        period: response period in mesh periods (0: quasi-periodic or chaotic; -1 where the solve failed).
        rms_force: RMS dynamic mesh force (model units).
        impact_rate: re-contacts on either flank (drive + back) per unit of model time (``1/t*`` for Eq. 7, 1/s
            for the drivelines); back_impact_rate: those on the back flank. Not Monte Carlo's ``impact_rate``
            (drive-flank impacts per mesh cycle).
        success: solver success.
        engine: the engine that computed it (``"affine"``, ``"driveline"`` or ``"diffrax"``; see ``SolverSettings.engine``).
    """

    x_param: str
    x_values: np.ndarray
    y_param: str
    y_values: np.ndarray
    impact_class: np.ndarray
    period: np.ndarray
    rms_force: np.ndarray
    impact_rate: np.ndarray
    back_impact_rate: np.ndarray
    success: np.ndarray
    engine: str = "diffrax"

    def __post_init__(self):
        # a failed member has neither an impact class nor a period: -1, not "none" and "aperiodic"
        object.__setattr__(self, "impact_class", _failed_as(self.impact_class, self.success))
        object.__setattr__(self, "period", _failed_as(self.period, self.success))


def regime_map(model, x_param, x_values, y_param, y_values, *, transient_cycles: int = 240, n_cycles: int = 120,
               rtol: float | None = None, atol: float | None = None, period_rtol: float = 1e-4,
               solver: "SolverSettings | str | None" = None, max_steps: int | None = None) -> RegimeMap:
    """Impact class, period and rattle metrics over a grid of two parameters (e.g. ``"eta"`` x ``"zeta"``), every
    grid point from rest, all in one vmapped solve with 32 samples per mesh period after the transient.
    ``solver``: :class:`rattlejax.SolverSettings` (or a method name), overridden by ``rtol``, ``atol``, ``max_steps``;
    its ``engine`` picks the affine engine (Eq. 7) or the driveline engine (Eq. 3) where every grid point is in its
    scope (``"auto"``), as :func:`bifurcation_diagram` does (the same samples); the map's ``engine`` field names
    it."""
    settings = solver_settings(solver, rtol=rtol, atol=atol, max_steps=max_steps)
    rtol, atol = settings.rtol, settings.atol
    xs = np.atleast_1d(np.asarray(x_values, dtype=float))
    ys_ = np.atleast_1d(np.asarray(y_values, dtype=float))
    sx, sy = _setter(x_param), _setter(y_param)
    gx, gy = np.meshgrid(xs, ys_, indexing="ij")
    check_points(model, [sx, sy], np.stack([gx.ravel(), gy.ravel()], axis=1))  # every point, before compiling
    batch = eqx.filter_vmap(lambda a, b: sy(sx(model, a), b))(jnp.asarray(gx.ravel()), jnp.asarray(gy.ravel()))
    y0 = model.rest_state()
    f = lambda v: jnp.asarray(v, dtype=float)
    grid_models = [sy(sx(model, a), b) for a in xs for b in ys_]
    engine, _ = resolve_engine(settings, grid_models, engines=("affine", "driveline"))
    shape = (xs.size, ys_.size)
    r = lambda a: np.asarray(a).reshape(shape)
    if engine == "driveline":
        from .._solver.driveline_samples import driveline_series

        batch = stack_trees(grid_models)
        out = driveline_series(batch, transient_cycles, n_cycles, samples_per_cycle=SAMPLES_PER_CYCLE, rtol=rtol)
        defl = out["deflection"]
        stats = impact_statistics(np.broadcast_to(out["ts"], defl.shape), defl, out["rate"],
                                  np.asarray(batch.backlash_gap))
        period = detect_period(out["starts"][:, :-1], rtol=period_rtol)
        return RegimeMap(str(x_param), xs, str(y_param), ys_, r(stats.impact_class), r(period),
                         r(rms_dynamic_force(out["force"])), r(stats.impact_rate), r(stats.back_impact_rate),
                         r(out["code"] == 0), "driveline")
    if engine == "affine":
        batch = stack_trees(grid_models)
        out = affine_sample_cycles(batch, np.asarray(y0), 0, transient_cycles, n_cycles,
                                   samples_per_cycle=SAMPLES_PER_CYCLE)
        ts, ys, defl = out["ts"], out["ys"], out["deflection"]
        eta = np.asarray(batch.eta, dtype=float)[:, None]
        zeta = np.broadcast_to(np.asarray(batch.zeta, dtype=float), eta.shape[:1])[:, None]
        contact = (defl > 0) | (defl < -eta)
        chi = contact if batch.damping_mode == "contact" else 1.0
        force = (out["stiffness"][None, :] * np.where(defl > 0, defl, np.where(defl < -eta, defl + eta, 0.0))
                 + 2.0 * zeta * ys[..., 1] * chi)
        stats = impact_statistics(np.broadcast_to(ts, defl.shape), defl, ys[..., 1], eta[:, 0])
        period = detect_period(ys[:, :-1:SAMPLES_PER_CYCLE], rtol=period_rtol)
        return RegimeMap(str(x_param), xs, str(y_param), ys_, r(stats.impact_class), r(period),
                         r(rms_dynamic_force(force)), r(stats.impact_rate), r(stats.back_impact_rate),
                         r(out["code"] == 0), "affine")

    @eqx.filter_jit
    def run(batch, rtol, atol):
        def member(m):
            ts, ys, res = sample_cycles(m, y0, 0.0, transient_cycles, n_cycles, rtol, atol, solver=settings)
            defl = jax.vmap(m.mesh_deflection)(ts, ys)
            # relative velocity: the deflection's rate along the flow (the transmission error is piecewise constant)
            rate = jax.vmap(lambda t, y: jax.jvp(lambda q: m.mesh_deflection(t, q), (y,), (m.vector_field(t, y),))[1])(ts, ys)
            force = jax.vmap(m.mesh_force)(ts, ys)
            return ts, ys, defl, rate, force, res

        return eqx.filter_vmap(member)(batch)

    ts, ys, defl, rate, force, res = (np.asarray(a) for a in run(batch, f(rtol), f(atol)))
    gap = np.asarray(batch.backlash_gap)
    stats = impact_statistics(ts, defl, rate, gap)
    period = detect_period(ys[:, :-1:SAMPLES_PER_CYCLE], rtol=period_rtol)
    return RegimeMap(str(x_param), xs, str(y_param), ys_, r(stats.impact_class), r(period), r(rms_dynamic_force(force)),
                     r(stats.impact_rate), r(stats.back_impact_rate), r(res == 0))
