"""Lyapunov exponents of Eq. 7 ensembles by tangent propagation through the exact affine engine.

Method (issue 16; Benettin et al. 1980 for the QR scheme). The affine engine
(:mod:`rattlejax._solver.affine_engine`) advances every member one grid step at a time by the exact solution of
Eq. 7 in its backlash branch; members that cross a branch boundary inside a step are resolved exactly in a
compacted buffer (the crossing time by converged Newton iterations on the local Taylor series). The tangent map
of a step is the Jacobian of that step map, obtained by ``jax.jvp`` of
:func:`rattlejax._solver.affine_engine.advance` (each member runs as ``k`` replicas with one tangent each):

- on the main path (no crossing) the Jacobian is the linear part ``[[A, B], [A_t, B_t]]`` of the branch map, whose
  determinant is ``exp(-2 zeta h)`` (Liouville);
- at a crossing with ``damping_mode = "always"`` the vector field of Eq. 7 is continuous across the boundary (the
  dead zone is continuous), so the saltation matrix is the identity and the Jacobian is the product of the two
  branch maps' linear parts on either side of the crossing time (the crossing time's derivative multiplies the
  jump of the field, zero). With ``damping_mode = "contact"`` the damping force jumps by ``2 zeta z'`` at the
  boundary; the jvp then carries the derivative of the crossing time through the converged Newton iterations,
  which is the saltation term.

The tangents are re-orthonormalised by a QR decomposition once per mesh period (at each cycle start, where the
engine's periodic tables (:mod:`rattlejax._solver.affine_stream`) begin a cycle) and ``log|R_ii|`` is accumulated,
exactly as the diffrax path of :func:`rattlejax.lyapunov_map` does; the result is the same
:class:`rattlejax.LyapunovResult`. Every step is exact to rounding, so there is no tolerance: the exponents differ
from the diffrax path's only by that path's integration error (and, on a chaotic attractor, by the finite-time
spread that the block estimates measure).

The transient is integrated state-only by the same engine steps on the same tables (the periodic tables of
:func:`rattlejax._solver.affine_stream.cycle_tables`, their Taylor coefficients zero-padded to one degree for all
groups, so that a whole map compiles once); the averaging starts at a mesh-cycle start (transient rounded to
whole mesh cycles).

Scope: that of the affine engine (:func:`rattlejax._solver.affine_engine.affine_unsupported`); members may differ in
``eta`` and the pitch deviations; members that differ in the engine's shared coefficients (``zeta``, forcing) run
as separate engine batches (:func:`rattlejax._solver.affine_engine.shared_groups`), which must share ``nu``.
Validated in ``tests/test_lyapunov_affine.py``; measured in ``benchmarks/lyapunov_paper.py --part engines``.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._solver.affine_engine import advance, default_capacity, engine_setup, init_carry, shared_groups
from .._solver.affine_stream import cycle_tables
from .._solver.member_devices import member_devices, sharded
from .._validation import check_choice, check_int, finite_float
from .lyapunov_result import LyapunovResult, estimates

#: engine steps per mesh period (the Eq. 8 kinks are added); accuracy does not depend on it, speed does
STEPS_PER_MESH = 16


def _tangent_step(eng, dz, dv, eta, e, x, max_passes, max_iterations, capacity):
    """One engine step of the state carry ``eng`` and one tangent ``(dz, dv)`` per member (jvp of ``advance``)."""

    def step_map(z, v):
        out = advance((z, v) + tuple(eng[2:]), eta, e, x, max_passes, max_iterations, capacity=capacity)
        return (out[0], out[1]), tuple(out[2:])

    (z, v), (dz, dv), rest = jax.jvp(step_map, (eng[0], eng[1]), (dz, dv), has_aux=True)
    return (z, v) + rest, dz, dv


def _errors_at(pinion, wheel):
    n1, n2 = pinion.shape[1], wheel.shape[1]
    return lambda n: (jax.lax.dynamic_index_in_dim(pinion, n % n1, axis=1, keepdims=False)
                      - jax.lax.dynamic_index_in_dim(wheel, n % n2, axis=1, keepdims=False))


def _row(xs, row):
    return jax.tree_util.tree_map(lambda a: jax.lax.dynamic_index_in_dim(a, row, keepdims=False), xs)


def _state_run(z0, v0, eta, pinion, wheel, xs, max_passes, max_iterations, first, *, n_cycles: int, steps: int,
               p: int, capacity: int):
    """The transient: ``n_cycles`` mesh cycles from the start of cycle ``first``, state only; returns ``(z, v,
    code)``."""
    error = _errors_at(pinion, wheel)

    def cycle(carry, i):
        n = first + i
        e = error(n)

        def step(c, s):
            return advance(c, eta, e, _row(xs, (n % p) * steps + s), max_passes, max_iterations,
                           capacity=capacity), None

        return jax.lax.scan(step, carry, jnp.arange(steps))[0], None

    return jax.lax.scan(cycle, init_carry(z0, v0), jnp.arange(n_cycles))[0][:3]


def _tangent_run(z0, v0, q0, eta, pinion, wheel, xs, max_passes, max_iterations, first, *, n_intervals: int,
                 steps: int, p: int, capacity: int):
    """``n_intervals`` mesh cycles from the start of cycle ``first`` for ``B`` members and their tangents ``q0``
    ``(B, 2, k)``; returns the members' result codes ``(B,)`` (a flag on any replica fails the member: their primal
    steps are identical) and the per-cycle ``log|R_ii|`` ``(n_intervals, B, k)``.

    Each member runs as ``k`` identical replicas, each with one tangent (a plain jvp of the step): this compiles
    about twice as fast as a ``vmap`` of the jvp over the tangents (measured: 47 s against 106 s on a loaded
    2-core machine) for ``k - 1`` extra primal copies of the cheap branch maps."""
    b, _, k = q0.shape
    error = _errors_at(pinion, wheel)
    tile = lambda a: jnp.tile(a, k)  # noqa: E731  replica j of member i at j * B + i
    eta_r = tile(eta)

    def cycle(carry, i):
        n = first + i
        e = tile(error(n))

        def step(c, s):
            eng, dz, dv = c
            return _tangent_step(eng, dz, dv, eta_r, e, _row(xs, (n % p) * steps + s), max_passes,
                                 max_iterations, capacity), None

        eng, q = carry
        (eng, dz, dv), _ = jax.lax.scan(step, (eng, q[:, 0].T.reshape(-1), q[:, 1].T.reshape(-1)), jnp.arange(steps))
        q = jnp.stack([dz.reshape(k, b).T, dv.reshape(k, b).T], axis=1)  # (B, 2, k)
        qn, r = jnp.linalg.qr(q)  # (B, 2, k), (B, k, k)
        d = jnp.diagonal(r, axis1=-2, axis2=-1)
        # a sign-fixed Q keeps the tangents continuous from one interval to the next
        return (eng, qn * jnp.sign(d)[:, None, :]), jnp.log(jnp.abs(d))

    (eng, _), logs = jax.lax.scan(cycle, (init_carry(tile(z0), tile(v0)), q0), jnp.arange(n_intervals))
    codes = eng[2].reshape(k, b)
    return functools.reduce(jnp.bitwise_or, [codes[j] for j in range(k)]), logs


@functools.lru_cache(maxsize=32)
def _runners(n_dev: int, statics_state: tuple, statics_tangent: tuple):
    """The jitted transient and tangent runs, split across ``n_dev`` devices (one share of members each)."""
    state = sharded(functools.partial(_state_run, **dict(statics_state)), n_dev,
                    (0, 0, 0, 0, 0, None, None, None, None), (0, 0, 0))
    tangent = sharded(functools.partial(_tangent_run, **dict(statics_tangent)), n_dev,
                      (0, 0, 0, 0, 0, 0, None, None, None, None), (0, 1))
    return state, tangent


#: relative shift of a start exactly on a backlash boundary at zero velocity into the branch it enters
GRAZING_START_SHIFT = 1e-12


def _off_grazing_start(y, setup, first_cycle: int):
    """``y`` ``(B, 2)`` with the members that sit exactly on a backlash boundary at zero velocity (the rest state
    ``z = z' = 0`` with ``e_n = 0`` is one) moved by ``GRAZING_START_SHIFT`` (times ``max(1, eta)``) into the branch
    they enter: the direction of the forcing there (its first non-zero derivative), which both flows share on the
    boundary at zero velocity.

    Why: such a start is a grazing point. The tangent of the first step is the linear part of the map of the
    branch the member enters (the perturbed trajectories enter it after a time of order ``sqrt(|dz|)``), but the
    jvp through the crossing cannot see that: the derivative of the crossing time divides by the zero velocity.
    The shift changes the state by ~1e-12, far below anything the exponents resolve."""
    t0 = first_cycle * setup.period
    # the forcing and its first two derivatives at t0: the first that is not zero gives the direction (the
    # paper's forcing vanishes at t = 0 and rises, so a rest start enters the drive flank)
    arg = setup.omegas * t0 + setup.phases
    derivs = [setup.mean + np.sum(setup.amps * np.sin(arg)), np.sum(setup.amps * setup.omegas * np.cos(arg)),
              -np.sum(setup.amps * setup.omegas**2 * np.sin(arg))]
    a0 = next((float(d) for d in derivs if abs(d) > 1e-14 * (1.0 + np.sum(np.abs(setup.amps)))), 0.0)
    e = setup.errors(first_cycle + 1)[first_cycle]
    u = y[:, 0] + e
    on = ((u == 0) | (u == -setup.eta)) & (y[:, 1] == 0)
    out = np.array(y, dtype=np.float64)
    out[on, 0] += np.sign(a0) * GRAZING_START_SHIFT * np.maximum(1.0, setup.eta[on])
    return out


def _common_tables(setups, spc: int) -> list:
    """The periodic tables of every group with the Taylor coefficients ``local`` zero-padded to the largest
    degree among them: the degree grows with ``zeta`` (:func:`rattlejax._solver.affine_maps.taylor_degree`), and
    one shape for all groups means one compilation for a whole ``eta x zeta`` map (zero coefficients leave the
    series unchanged)."""
    tabs = [cycle_tables(st, spc) for st in setups]
    d = max(t.xs["local"].shape[-1] for t in tabs)
    out = []
    for t in tabs:
        xs = dict(t.xs)
        extra = d - xs["local"].shape[-1]
        if extra:
            xs["local"] = jnp.pad(xs["local"], [(0, 0)] * (xs["local"].ndim - 1) + [(0, extra)])
        out.append((t, xs))
    return out


@functools.partial(jax.jit, static_argnames="n_blocks")
def _estimates_batch(logs, interval, ok, *, n_blocks: int):
    """:func:`estimates` per member (compiled: eager vmap would compile every small op on its own)."""
    return jax.vmap(lambda lg, good: estimates(lg, interval, n_blocks, good))(logs, ok)


def _take(models, idx):
    return jax.tree_util.tree_map(lambda a: a[idx] if eqx.is_array(a) else a, models)


def _cycles(value: float, setup, unit: str) -> float:
    """``value`` in ``unit`` as mesh cycles of ``setup``'s members."""
    period = setup.period
    scale = {"time": 1.0 / period, "mesh": 1.0, "excitation": 2.0 * np.pi / setup.w1 / period}[unit]
    return value * scale


def lyapunov_affine(models, *, duration: float, transient: float = 0.0, unit: str = "excitation", k: int = 1,
                    y0=None, first_cycle: int = 0, n_blocks: int = 10, steps_per_mesh: int = STEPS_PER_MESH,
                    capacity: int | None = None,
                    max_passes: int = 8, max_iterations: int = 32, devices: int | None = None) -> LyapunovResult:
    """The first ``k`` Lyapunov exponents of every member of an Eq. 7 ensemble by the exact affine engine.

    Method: module docstring (:mod:`rattlejax._dynamics.lyapunov_affine`): the state and ``k`` tangent vectors of
    every member advanced through the affine engine's steps (tangent = ``jax.jvp`` of the exact step map), QR
    once per mesh period.

    Args:
        models: a :class:`rattlejax.GearRattle1DOF` with a leading member axis ``(B, ...)`` on its array leaves
            (e.g. from ``eqx.filter_vmap`` of :func:`rattlejax.set_path`), or a single model (``B = 1``), in the
            affine engine's scope (exact backlash and pitch jumps, piecewise-linear stiffness). Members may differ
            in ``eta``, ``zeta``, the forcing and the pitch deviations, and must share ``nu``.
        duration: averaging time after the transient, in ``unit`` (``"excitation"``, ``"mesh"`` or ``"time"``,
            model time ``t*``), rounded to whole mesh periods (the re-orthonormalisation interval).
        transient: time integrated (state only) before averaging starts, in ``unit``, rounded to whole mesh
            periods (the averaging starts at a mesh-cycle start).
        k: number of exponents, 1 or 2.
        y0: initial states ``(B, 2)`` at the start time (default rest).
        first_cycle: the mesh cycle whose start is the start time (default 0: ``t* = 0``): a run continued from
            states at ``t* = first_cycle T_z`` (e.g. a basin map's end states, :func:`rattlejax.attractor_lyapunov`).
        n_blocks: blocks for the standard error (default 10).
        steps_per_mesh: engine steps per mesh period (default 16; the kinks are added); exactness does not
            depend on it. ``capacity``, ``max_passes``, ``max_iterations``: the crossing buffer, as in
            :func:`rattlejax.solve_affine`.
        devices: local devices the members are split across (as :func:`rattlejax.solve_affine`: default all, at
            least 64 members each).

    Returns:
        :class:`rattlejax.LyapunovResult` with leading shape ``(B,)`` (numpy arrays), exponents per unit ``t*``,
        ``engine = "affine"``; ``success`` per member: the engine's result code was 0 over the whole run and
        every ``log|R_ii|`` is finite (a failed member does not affect the others).

    Raises:
        ValueError: a model out of the affine engine's scope (naming why), or invalid arguments (before compiling).
    """
    check_choice("unit", unit, ("excitation", "mesh", "time"))
    duration = finite_float("duration", duration)
    transient = finite_float("transient", transient)
    if duration <= 0:
        raise ValueError(f"duration = {duration!r} is out of range: allowed duration > 0")
    if transient < 0:
        raise ValueError(f"transient = {transient!r} is out of range: allowed transient >= 0")
    k = check_int("k", k, lower=1, upper=2)
    n_blocks = check_int("n_blocks", n_blocks, lower=2)
    spc = check_int("steps_per_mesh", steps_per_mesh, lower=2)
    max_passes = check_int("max_passes", max_passes, lower=1)
    max_iterations = check_int("max_iterations", max_iterations, lower=1)
    first_cycle = check_int("first_cycle", first_cycle, lower=0)
    if np.ndim(models.eta) == 0:
        models = eqx.filter_vmap(lambda _: models)(jnp.zeros(1))
    b = int(np.shape(models.eta)[0])
    y0 = np.zeros((b, 2)) if y0 is None else np.asarray(y0, dtype=np.float64)
    if y0.shape != (b, 2):
        raise ValueError(f"y0 has shape {y0.shape}: expected ({b}, 2)")
    groups = [(idx, engine_setup(_take(models, jnp.asarray(idx)))) for idx in shared_groups(models)]
    nus = {st.nu for _, st in groups}
    if len(nus) > 1:
        raise ValueError(f"nu = {sorted(nus)}: the members of lyapunov_affine must share nu (one interval grid)")
    st0 = groups[0][1]
    n_intervals = int(round(_cycles(duration, st0, unit)))
    transient_cycles = int(round(_cycles(transient, st0, unit)))
    if n_intervals < n_blocks:
        raise ValueError(f"duration covers {n_intervals} mesh periods, fewer than n_blocks = {n_blocks}")
    logs = np.full((b, n_intervals, k), np.nan)
    code = np.zeros(b, np.int64)
    q0 = np.broadcast_to(np.eye(2, k), (b, 2, k))
    for (idx, st), (tab, xs) in zip(groups, _common_tables([st for _, st in groups], spc)):
        if idx.size == 1:
            # a group of one member runs as two copies: XLA compiles a batch of one into other code, whose last
            # bits differ, and a chaotic member's exponents then depended on whether its group (its chunk of a
            # map, its zeta) had company (measured: 6e-4 on an eta x zeta map at zeta = 1e-3)
            idx = np.repeat(idx, 2)
            st = engine_setup(_take(models, jnp.asarray(idx)))
        nb = idx.size
        n_dev = member_devices(nb, devices, equal_shares=True)
        pin = np.zeros((nb, 1)) if st.pinion is None else st.pinion
        whe = np.zeros((nb, 1)) if st.wheel is None else st.wheel
        statics = (("steps", tab.steps), ("p", tab.p))
        (state, place_s), (tangent, place_t) = _runners(
            n_dev, statics + (("n_cycles", transient_cycles), ("capacity", default_capacity(nb // n_dev, capacity))),
            statics + (("n_intervals", n_intervals), ("capacity", default_capacity(k * nb // n_dev, capacity))))
        y = np.asarray(y0[idx])
        passes, iters = np.int32(max_passes), np.int32(max_iterations)
        code_g = np.zeros(nb, np.int64)
        if transient_cycles:
            z, v, c = state(*place_s((y[:, 0], y[:, 1], st.eta, pin, whe, xs, passes, iters,
                                      np.int32(first_cycle))))
            y = np.stack([np.asarray(z), np.asarray(v)], -1)
            code_g |= np.asarray(c)
        y = _off_grazing_start(y, st, first_cycle + transient_cycles)
        c, lg = tangent(*place_t((y[:, 0], y[:, 1], np.asarray(q0[idx]), st.eta, pin, whe, xs, passes,
                                             iters, np.int32(first_cycle + transient_cycles))))
        code[idx] = code_g | np.asarray(c)
        logs[idx] = np.moveaxis(np.asarray(lg), 0, 1)
    ok = (code == 0) & np.all(np.isfinite(logs), axis=(1, 2))
    # per member (vmap): a failed member's NaN stays in its own estimates
    res = _estimates_batch(jnp.asarray(logs), st0.period, jnp.asarray(ok), n_blocks=n_blocks)
    res = jax.tree_util.tree_map(np.asarray, res)
    return LyapunovResult(res.exponents, res.stderr, res.running, res.times, res.block_exponents, res.success,
                          engine="affine")


__all__ = ["lyapunov_affine"]
