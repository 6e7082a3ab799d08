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
:func:`lyapunov_spectrum` refuses a driveline with the exact sign. See the README for the convergence study.

References: ChaosTools.jl ``lyapunovspectrum``; Sprott, *Chaos and Time-Series Analysis* (2003) for the
reference exponents used in the tests.
"""

from __future__ import annotations

import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._models.model_base import AbstractRattleModel
from .._solver.solve import SolverSettings, _make_solver, solve_traced, SolveConfig, solver_settings
from .._validation import check_choice, check_int, check_positive, finite_float


class LyapunovResult(eqx.Module):
    """Exponents and their convergence diagnostics (leading batch axes when vmapped).

    Attributes:
        exponents: the first ``k`` exponents, descending, per time unit of the model, shape ``(k,)``.
        stderr: standard error of each exponent from ``n_blocks`` block averages, shape ``(k,)``.
        running: running estimate after each re-orthonormalisation, shape ``(n_intervals, k)``.
        times: elapsed time (after the transient) at each running estimate, shape ``(n_intervals,)``.
        block_exponents: the exponents of each block, shape ``(n_blocks, k)``.
        success: every interval's solve succeeded and every value is finite.
    """

    exponents: jax.Array
    stderr: jax.Array
    running: jax.Array
    times: jax.Array
    block_exponents: jax.Array
    success: jax.Array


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


def _controller(system, rtol, atol, t0, t1, n_cycles):
    pid = diffrax.PIDController(rtol=rtol, atol=atol)
    if not isinstance(system, AbstractRattleModel):
        return pid
    first = jnp.floor(t0 / system.mesh_period)
    kinks, jumps = system.breakpoint_times(first, n_cycles)
    step_ts = kinks if kinks.shape[0] else None
    jump_ts = jumps if system.has_jumps else None
    if step_ts is None and jump_ts is None:
        return pid
    return diffrax.ClipStepSizeController(pid, step_ts=step_ts, jump_ts=jump_ts)


def lyapunov_traced(system, y0, t0, interval, n_intervals: int, k: int, rtol, atol, *, solver="tsit5",
                    n_cycles: int = 0, max_steps: int = 100_000, n_blocks: int = 10, args=None):
    """Pure, jit/vmap-able core of :func:`lyapunov_spectrum` (no transient, no validation)."""
    f = _field_of(system)
    rhs = _tangent_field(f)
    n = y0.shape[0]
    q0 = jnp.eye(n, k, dtype=y0.dtype)
    ctrl = _controller(system, rtol, atol, t0, t0 + n_intervals * interval, n_cycles)
    ode_solver = _make_solver(solver, rtol, atol)
    term = diffrax.ODETerm(rhs)

    def one(carry, i):
        y, q, ok = carry
        ta = t0 + i * interval
        tb = t0 + (i + 1.0) * interval
        sol = diffrax.diffeqsolve(term, ode_solver, ta, tb, None, (y, q), args=args, stepsize_controller=ctrl,
                                  max_steps=max_steps, throw=False)
        y1, q1 = sol.ys[0][-1], sol.ys[1][-1]
        qn, r = jnp.linalg.qr(q1)
        d = jnp.diagonal(r)
        logs = jnp.log(jnp.abs(d))
        qn = qn * jnp.sign(d)[None, :]
        ok = ok & (sol.result == diffrax.RESULTS.successful) & jnp.all(jnp.isfinite(logs))
        return (y1, qn, ok), logs

    idx = jnp.arange(n_intervals, dtype=jnp.result_type(interval))
    (_, _, ok), logs = jax.lax.scan(one, (y0, q0, jnp.asarray(True)), idx)
    times = (idx + 1.0) * interval
    running = jnp.cumsum(logs, axis=0) / times[:, None]
    exps = running[-1]
    per_block = n_intervals // n_blocks
    blocks = logs[: per_block * n_blocks].reshape(n_blocks, per_block, k).sum(axis=1) / (per_block * interval)
    stderr = jnp.std(blocks, axis=0, ddof=1) / math.sqrt(n_blocks)
    return LyapunovResult(exps, stderr, running, times, blocks, ok)


def _check_smooth_clutch(system):
    clutch = getattr(getattr(system, "params", None), "clutch", None)
    if clutch is not None and float(jnp.min(clutch.rate_width)) <= 0.0:
        raise ValueError(
            "clutch rate_width = 0: the exact friction sign has zero derivative, so tangent dynamics would drop "
            "the friction jump; use a smoothed clutch (rate_width > 0, e.g. 1e-3 rad/s)"
        )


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

    Method: tangent-linear propagation with ``jax.jvp`` and QR re-orthonormalisation (module docstring).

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
    """
    is_model = isinstance(system, AbstractRattleModel)
    if not is_model and not callable(system):
        raise ValueError(f"system = {system!r} must be a rattlejax model or a callable f(t, y, args)")
    settings = solver_settings(solver, rtol=rtol, atol=atol)
    solver, rtol, atol = settings.method, settings.rtol, settings.atol
    if max_steps_per_interval is None:
        max_steps_per_interval = settings.max_steps
    max_steps_per_interval = check_int("max_steps_per_interval", max_steps_per_interval, lower=1)
    check_choice("unit", unit, ("time", "mesh", "excitation") if is_model else ("time",))
    scale = 1.0
    if unit == "mesh":
        scale = float(system.mesh_period)
    elif unit == "excitation":
        scale = float(system.excitation_period)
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
        raise ValueError(f"duration / interval = {n_intervals} intervals is fewer than n_blocks = {n_blocks}")
    if y0 is None:
        if not is_model:
            raise ValueError("y0 is required when system is a callable")
        y0 = system.rest_state()
    y0 = jnp.asarray(y0, dtype=float)
    n = y0.shape[0]
    k = n if k is None else check_int("k", k, lower=1, upper=n)
    if is_model:
        _check_smooth_clutch(system)
    if transient > 0:
        if is_model:
            from .._solver.solve import solve

            y0 = solve(system, transient, y0=y0, solver=settings, on_failure="raise").ys[-1]
        else:
            sol = diffrax.diffeqsolve(diffrax.ODETerm(system), _make_solver(solver, rtol, atol), 0.0, transient, None,
                                      y0, args=args, stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
                                      max_steps=settings.max_steps)
            y0 = sol.ys[-1]
    n_cycles = 0
    if is_model:
        p = float(system.mesh_period)
        n_cycles = int(math.floor((transient + duration) / p) - math.floor(transient / p)) + 2
    f = lambda v: jnp.asarray(v, dtype=float)
    return _lyapunov_jit(system, y0, f(transient), f(interval), f(rtol), f(atol), args,
                         n_intervals=n_intervals, k=k, solver=solver, n_cycles=n_cycles,
                         max_steps=max_steps_per_interval, n_blocks=n_blocks)


@eqx.filter_jit
def _lyapunov_jit(system, y0, t0, interval, rtol, atol, args, *, n_intervals, k, solver, n_cycles, max_steps, n_blocks):
    return lyapunov_traced(system, y0, t0, interval, n_intervals, k, rtol, atol, solver=solver, n_cycles=n_cycles,
                           max_steps=max_steps, n_blocks=n_blocks, args=args)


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
    y = system.rest_state() if y0 is None else jnp.asarray(y0, dtype=float)
    from .._solver.solve import solve

    if transient > 0:
        y = solve(system, transient, y0=y, solver=solver, rtol=rtol, atol=atol, on_failure="raise").ys[-1]
    n_intervals = int(round(duration / interval))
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


def lyapunov_map(
    model: AbstractRattleModel,
    *,
    eta,
    zeta,
    duration: float,
    transient: float = 0.0,
    unit: str = "excitation",
    k: int = 1,
    rtol: float | None = None,
    atol: float | None = None,
    n_blocks: int = 10,
    max_steps_per_interval: int | None = None,
    solver: "SolverSettings | str | None" = None,
):
    """Lyapunov exponents of a single-DOF model over an ``eta x zeta`` grid, in one vmapped call.

    Every grid member starts from rest, integrates ``transient`` (state only), then ``duration`` with ``k``
    tangent vectors re-orthonormalised once per mesh period. The members are vmapped and sharded over the local
    devices (``jax.shard_map``, as in :func:`rattlejax.run_ensemble`). Returns a :class:`LyapunovResult` of numpy
    arrays with the leading shape ``(len(eta), len(zeta))``; ``success`` flags each member on its own.
    ``solver``: :class:`rattlejax.SolverSettings` (or a method name), as in :func:`lyapunov_spectrum`.
    """
    settings = solver_settings(solver, rtol=rtol, atol=atol)
    rtol, atol = settings.rtol, settings.atol
    if max_steps_per_interval is None:
        max_steps_per_interval = settings.max_steps
    max_steps_per_interval = check_int("max_steps_per_interval", max_steps_per_interval, lower=1)
    if not hasattr(model, "eta") or not hasattr(model, "zeta"):
        raise ValueError("lyapunov_map needs a model with eta and zeta (GearRattle1DOF)")
    etas = np.atleast_1d(np.asarray(eta, dtype=float))
    zetas = np.atleast_1d(np.asarray(zeta, dtype=float))
    if etas.ndim != 1 or zetas.ndim != 1:
        raise ValueError("eta and zeta must be 1-d sequences")
    type(model)  # validate every grid point on the host, before compiling
    for e in etas:
        for z in zetas:
            eqx.tree_at(lambda m: (m.eta, m.zeta), model, (jnp.asarray(e), jnp.asarray(z))).__check_init__()
    check_choice("unit", unit, ("time", "mesh", "excitation"))
    scale = {"time": 1.0, "mesh": float(model.mesh_period), "excitation": float(model.excitation_period)}[unit]
    duration = finite_float("duration", duration) * scale
    transient = finite_float("transient", transient) * scale
    interval = float(model.mesh_period)
    n_intervals = int(round(duration / interval))
    if n_intervals < n_blocks:
        raise ValueError(f"duration covers {n_intervals} mesh periods, fewer than n_blocks = {n_blocks}")
    ee, zz = np.meshgrid(etas, zetas, indexing="ij")
    n_members = ee.size
    n_dev = len(jax.local_devices())
    pad = (-n_members) % n_dev  # shard evenly: pad with copies of the last member, dropped below
    e_flat = np.concatenate([ee.ravel(), np.repeat(ee.ravel()[-1:], pad)])
    z_flat = np.concatenate([zz.ravel(), np.repeat(zz.ravel()[-1:], pad)])
    batch = eqx.filter_vmap(lambda e, z: eqx.tree_at(lambda m: (m.eta, m.zeta), model, (e, z)))(
        jnp.asarray(e_flat), jnp.asarray(z_flat)
    )
    p = float(model.mesh_period)
    n_cycles = int(math.floor((transient + duration) / p)) + 3
    cfg = SolveConfig(solver=settings.method, n_cycles=n_cycles, save_final=True, max_steps=settings.max_steps)
    f = lambda v: jnp.asarray(v, dtype=float)

    t_tr, t_int = f(transient), f(interval)

    def run(batch, rt, at):
        def member(m):
            y = m.rest_state()
            if transient > 0:
                y = solve_traced(m, y, 0.0, t_tr, rt, at, None, None, cfg).ys[-1]
            return lyapunov_traced(m, y, t_tr, t_int, n_intervals, k, rt, at, solver=settings.method, n_cycles=n_cycles,
                                   max_steps=max_steps_per_interval, n_blocks=n_blocks)

        return eqx.filter_vmap(member)(batch)

    from .._ensembles.ensemble import _sharded  # the ensemble engine's sharding over local devices

    mapped, place = _sharded(run, n_dev)
    res = mapped(place(batch), f(rtol), f(atol))
    shape = (etas.size, zetas.size)
    return jax.tree_util.tree_map(lambda a: np.asarray(a)[:n_members].reshape(shape + a.shape[1:]), res)


def plot_lyapunov_map(result: LyapunovResult, eta, zeta, path=None, ax=None):
    """Heat map of the largest exponent over ``eta x zeta`` (log-scaled zeta axis); members that failed are
    hatched grey. Returns the matplotlib axes."""
    from .._analysis.plots import _axes

    lam = np.asarray(result.exponents[..., 0])
    ok = np.asarray(result.success)
    ax = _axes(ax, (7, 5), path)
    lim = np.nanmax(np.abs(lam[ok])) if ok.any() else 1.0
    data = np.where(ok, lam, np.nan)
    mesh = ax.pcolormesh(np.asarray(zeta), np.asarray(eta), data, cmap="RdBu_r", vmin=-lim, vmax=lim, shading="nearest")
    ax.set_xscale("log")
    ax.set(xlabel="damping ratio zeta", ylabel="backlash eta [x_st]", title="Largest Lyapunov exponent (per unit t*)")
    ax.figure.colorbar(mesh, ax=ax, label="lambda_1 (> 0: chaotic)")
    if path is not None:
        ax.figure.savefig(path, dpi=110)
    return ax
