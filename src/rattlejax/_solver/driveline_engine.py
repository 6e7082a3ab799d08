"""The driveline ensemble engine for Eq. 3: a fixed-grid embedded Runge-Kutta step for all members, an adaptive
redo for the few member-steps that need it.

Method (issue 16). All ``B`` members of a stacked :class:`rattlejax.Driveline3DOF` advance together in one
``lax.scan`` over a common step grid that lands on every Eq. 8 stiffness kink and every mesh-cycle start (where
the transmission error jumps): ``steps_per_mesh`` steps per mesh period, spread over the kink segments by length.
Per step:

1. the time-only terms (``k(t)``, the engine harmonics) at the stage times are computed once for all members,
   before the loop; each member takes one explicit step of the embedded pair (default Prince-Dormand 8(7),
   ``method="dopri8"``; or Dormand-Prince 5(4)), higher-order solution kept, with the model's clutch (stages,
   hysteresis, smoothed friction sign) and backlash laws (:mod:`rattlejax._solver.driveline_members`);
2. the step is *accepted* for a member when its embedded error estimate is within tolerance
   (``|err_i| <= atol_i + rtol max(|y_i|, |y_i'|)`` in the RMS norm, Hairer-Norsett-Wanner II.4) **and** the
   member stays in one smooth piece of the model (backlash contact/gap, clutch stage, friction sign, each with
   its smoothing band) at both ends of the step and at every Runge-Kutta stage state (a step whose ends are in one
   piece but a stage in another holds a double crossing: an impact that starts and ends inside the step, a graze;
   it is counted, ``grazed``, and redone, never accepted at the pair's order lost to the kinks);
3. the other members (contact changes, clutch stage changes, friction reversals, a stiff sticking phase) redo
   the step through a fixed-capacity buffer run as a queue (:func:`_redo_queue`: a lane whose member is done takes
   the next waiting one, :func:`rattlejax._solver.compaction.compact`), with the same pair, adaptive, at
   ``redo_rtol`` (default ``rtol / 100``: the crossings are where a member's error is amplified), at most
   ``max_redo_steps`` sub-steps, standard step-size control. A sub-step that enters another smooth piece is
   retried up to the boundary, located on the step's cubic Hermite interpolants
   (:mod:`rattlejax._solver.driveline_crossing`; a sub-step's own interpolant, continued, also predicts where the
   next one meets a boundary, and a retry that lands short is continued to it), so the redo's sub-steps do not
   straddle the contact, stage and friction boundaries; the error controller still decides every sub-step (the
   location is an estimate, and boundaries met and left inside one sub-step are found by the error test only).
   The redo's time-only terms are polynomials over the grid step shared by the whole buffer
   (:mod:`rattlejax._solver.driveline_time_terms`; the grid lands on every kink and rounding-band edge of ``k``).

Accuracy is "handled to a measured accuracy": the tolerance is what controls the error
(``tests/test_driveline_engine.py``; ``benchmarks/driveline_peers.py`` measures the worst error over 1000
members against tight diffrax). Locating the boundaries in the redo cut the worst error there at the same
settings from 2.2e-7 to 1.5e-8 (rtol 1e-9) and the redo's sub-steps by about half (577 to 278 per member), and
the fastest setting within 1e-6 ran 1.2-1.5x faster (benchmarks/README.md, "Located boundaries in the redo" and
"Landing on the boundary").

Result codes (bit flags, per member, sticky): 2 = a redo did not finish in ``max_redo_steps`` sub-steps;
4 = non-finite state (e.g. a NaN parameter). A failed member is frozen and excluded from the buffer, so it never
slows or poisons the others; its ``ys`` are NaN. ``success`` is ``code == 0``.

Scope: the Eq. 3 model with a :class:`rattlejax.SatoStiffness` or :class:`rattlejax.ConstantStiffness` and exact
pitch jumps (pitch width 0); the stiffness, the engine speed and harmonics are shared by all members, everything
else is per member. :func:`solve_driveline_ensemble` returns final states; the streamed form with an observer
(statistics, Poincare samples; memory independent of the horizon) is :mod:`rattlejax._solver.driveline_stream`,
which :func:`rattlejax.run_ensemble` uses for drivelines (:mod:`rattlejax._ensembles.driveline_statistics`).
"""

from __future__ import annotations

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .compaction import compact, left_after
from .driveline_crossing import first_crossing, next_crossing
from .member_devices import cached_sharded, member_devices
from .driveline_members import Members, field, members_of, shared_terms, smoothing_flags, state_scale, zone
from .driveline_time_terms import horner, piece_phases, polynomial_degrees, step_polynomials
from .._kernels.forcing import harmonic_sum
from .._kernels.stiffness import ConstantStiffness, SatoStiffness
from .._models.driveline import Driveline3DOF
from .._validation import check_choice, check_int, check_positive

CODE_UNRESOLVED = 2
CODE_NONFINITE = 4
#: the redo's default tolerance relative to ``rtol``. The impacts, stage changes and friction reversals the redo
#: integrates are where a member's error is amplified: on ``benchmarks/driveline_peers.py`` (N = 1000, 32 steps per
#: mesh period, rtol 1e-10) a redo at ``rtol`` left a worst member error of 1.8e-6 (median 4.7e-10), one at
#: ``rtol / 100`` 4.3e-8 (median 6.2e-12) for about 30 % more redo sub-steps (2026-12-20)
REDO_TOLERANCE_FACTOR = 0.01
#: redo the steps with a Runge-Kutta stage state in another smooth piece than both ends (a double crossing inside
#: the step; see :class:`DrivelineResult`'s ``grazed``); False only to measure what the check catches
DETECT_GRAZING = True
#: the redo steps to the piece boundaries it meets (:mod:`rattlejax._solver.driveline_crossing`) instead of leaving
#: them to its error controller; False only to measure what the location changes (benchmarks/README.md)
LOCATE_CROSSINGS = True
#: a boundary located within this fraction of a sub-step's end is taken as at the end (the error test decides):
#: the located retry lands on the boundary to 1e-4 to 1e-2 of its size, and each further retry costs a sub-step
#: (1e-2, 1e-3 and 1e-4 gave the same sub-steps and errors to 2 %, 2026-12-25)
CROSSING_END = 1e-3
#: a boundary within this fraction of the grid step from a sub-step's start is not located (the start is on it):
#: without this floor a retry could shrink below the resolution of ``t`` and never advance
CROSSING_START = 1e-9
#: a located time must lie this many ulps of ``t`` from a sub-step's start and end (besides ``CROSSING_START`` and
#: ``CROSSING_END``), or the retry rounds back to the same sub-step: ``t`` grows with the run, and at 1.2 s an ulp
#: is 2.7e-16 s, ``CROSSING_START`` of a grid step 4e-14 s
TIME_RESOLUTION = 64.0
#: how far past a sub-step's end (in sub-steps) its interpolant is continued to find the next boundary: after a
#: located retry that ended short, the boundary it was aimed at; after any other sub-step in one piece, a prediction
#: at which the next sub-step stops (a sub-step that then ends short goes on as after a retry). On
#: benchmarks/driveline_peers.py's problem at rtol 1e-9 the redo took 295 sub-steps per member with the
#: continuation after retries only, 288 with predictions half a sub-step ahead and 278 with 3 (2026-12-25)
AHEAD = 3.0

# Dormand-Prince 5(4) (Hairer, Norsett, Wanner, Solving ODEs I, Table II.5.2); E = b5 - b4 (error estimate)
_C = (0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0)
_A = ((), (1 / 5,), (3 / 40, 9 / 40), (44 / 45, -56 / 15, 32 / 9),
      (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
      (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
      (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84))
_E = (71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40)


class DrivelineResult(eqx.Module):
    """Output of :func:`solve_driveline_ensemble` for ``B`` members.

    Attributes:
        ys: final states ``(B, 6)`` ``(psi1, psi2, psi3, psi1', psi2', psi3')`` [rad, rad/s] at ``t1`` (NaN for
            failed members).
        code: per-member result bit flags ``(B,)`` (0 = success; 2 = redo step limit, 4 = non-finite).
        redone: grid steps the member redid in the buffer ``(B,)``; redo_steps: adaptive sub-steps it took there.
        grazed: grid steps ``(B,)`` whose two ends lie in the same smooth piece of the model but with a Runge-Kutta
            stage state in another (a double crossing inside the step: a graze of a flank, a clutch stage or a
            friction reversal entered and left); they are redone like every other crossing, never accepted.
        passes_max: most buffer loads in one grid step, ``ceil(members redone / capacity)`` (scalar).
        steps: grid steps of the run.
    """

    ys: jax.Array
    code: jax.Array
    redone: jax.Array
    grazed: jax.Array
    redo_steps: jax.Array
    passes_max: jax.Array
    steps: int = eqx.field(static=True)

    @property
    def success(self):
        return self.code == 0


def driveline_unsupported(models) -> str | None:
    """Why the driveline engine cannot run the models ``models`` together (a sentence naming the field and its
    values), or None when it can: every one a :class:`rattlejax.Driveline3DOF` (Eq. 3) with a
    :class:`rattlejax.SatoStiffness` or :class:`rattlejax.ConstantStiffness`, exact pitch jumps (pitch width 0),
    and the same time-only terms (stiffness, engine speed and harmonics, tooth counts), which the engine computes
    once for all members. Host side, before anything is compiled."""
    models = list(models)
    for m in models:
        if not isinstance(m, Driveline3DOF):
            return f"model = {type(m).__name__}: the driveline engine handles Driveline3DOF (Eq. 3) only"
        p = m.params
        if not isinstance(p.stiffness, (SatoStiffness, ConstantStiffness)):
            return (f"stiffness = {type(p.stiffness).__name__}: the driveline engine needs SatoStiffness or "
                    "ConstantStiffness")
        if p.pitch is not None and np.any(np.asarray(p.pitch.width) != 0):
            return (f"pitch width = {np.asarray(p.pitch.width).tolist()}: the driveline engine needs exact pitch "
                    "jumps (pitch width = 0)")

    def shared(m):
        p = m.params
        leaves = jax.tree_util.tree_leaves((p.stiffness, p.engine.speed, p.engine.amplitudes, p.engine.phases))
        return (type(p.stiffness).__name__, p.z1, p.z2) + tuple(np.asarray(x, dtype=float).tobytes() for x in leaves)

    first = shared(models[0])
    for m in models[1:]:
        if shared(m) != first:
            return ("the members differ in a time-only term (stiffness, engine speed or harmonics, tooth counts), "
                    "which the driveline engine shares between all members")
    return None


def check_settings(steps_per_mesh, rtol, atol, redo_rtol, max_redo_steps, method) -> float:
    """Validate the engine's settings (host side, naming the bad one); returns the redo tolerance."""
    check_int("steps_per_mesh", steps_per_mesh, lower=4)
    check_positive("rtol", rtol)
    check_positive("atol", atol)
    redo_rtol = REDO_TOLERANCE_FACTOR * rtol if redo_rtol is None else redo_rtol
    check_positive("redo_rtol", redo_rtol)
    check_int("max_redo_steps", max_redo_steps, lower=1)
    check_choice("method", method, ("dopri8", "dopri5"))
    return redo_rtol


def default_redo_capacity(share: int) -> int:
    """Default redo buffer size for a device share of ``share`` members: ``share / 64`` rounded down to a multiple of
    8, at least 8. A sub-step costs in proportion to the buffer's lanes, and the queue keeps the lanes busy until
    the step's last members: on ``benchmarks/driveline_peers.py``'s problem (500 members on one device, 4 % of the
    member-steps redone) 8 lanes took 0.61 s, 16 0.67 s and 32 0.82 s (2026-12-25; before the queue, at N = 1000 on
    two devices, 8 took 3.1-3.2 s, 31 4.1-4.9 s and 128 13.5 s)."""
    return max(8, share // 64 // 8 * 8)


def step_grid(t0: float, t1: float, period: float, kink_phases, steps_per_mesh: int):
    """Host-side grid ``(starts, h, cycle)`` over ``[t0, t1]``: every mesh-cycle start and stiffness kink is a grid
    point; each piece between them gets ``ceil(length / (period / steps_per_mesh))`` equal steps. ``cycle`` is
    the mesh-cycle index of each step (its transmission error)."""
    phases = np.unique(np.concatenate([[0.0], np.asarray(kink_phases, dtype=float) % 1.0]))
    n0, n1 = math.floor(t0 / period), math.ceil(t1 / period)
    pts = (np.arange(n0, n1 + 1)[:, None] * period + phases[None, :] * period).reshape(-1)
    pts = np.unique(np.concatenate([pts[(pts > t0) & (pts < t1)], [t0, t1]]))
    starts, hs = [], []
    target = period / steps_per_mesh
    for a, b in zip(pts[:-1], pts[1:]):
        n = max(1, math.ceil((b - a) / target * (1 - 1e-12)))
        edges = a + (b - a) * np.arange(n + 1) / n
        edges[-1] = b
        starts.append(edges[:-1])
        hs.append(np.diff(edges))
    starts, hs = np.concatenate(starts), np.concatenate(hs)
    cycle = np.floor((starts + 0.5 * hs) / period).astype(np.int64)
    return starts, hs, cycle


def _tableau(method: str):
    """``(c, a, e)`` of the main step: ``a[i]`` the coefficients of stage ``i`` (``a[0]`` empty; the last row is the
    solution weights, FSAL), ``e`` the error weights. ``"dopri8"``: Prince-Dormand 8(7), 13 stages + FSAL
    (Prince and Dormand, J. Comp. Appl. Math. 7 (1981) 67-75; the coefficients of ``diffrax.Dopri8``)."""
    if method == "dopri5":
        return _C, _A, _E
    from diffrax._solver.dopri8 import _dopri8_tableau as t

    c = (0.0,) + tuple(float(v) for v in t.c)
    a = ((),) + tuple(tuple(float(v) for v in row) for row in t.a_lower)
    return c, a, tuple(float(v) for v in t.b_error)


#: rows a run with force integrals adds after the state (and its tangents): ``int F dt`` and ``int F^2 dt`` of the
#: mesh force ``F`` from the run's start, integrated by the same Runge-Kutta steps as the state and left out of the
#: error test (so the steps, and the states, are those of a run without them)
N_QUADRATURE = 2


def rows(z, k, te, e, m: Members, mode, smooth, quadrature: bool):
    """The right-hand side ``(6 [+ N_QUADRATURE], B)`` at the states ``z`` (rows 0-5 the state): the Eq. 3 field
    (:func:`rattlejax._solver.driveline_members.field`) and, with ``quadrature``, the mesh force and its square."""
    if not quadrature:
        return jnp.stack(field(tuple(z[:6]), k, te, e, m, mode, smooth))
    d, force = field(tuple(z[:6]), k, te, e, m, mode, smooth, with_force=True)
    return jnp.stack(d + (force, force * force))


def _norm(err, y, y_new, atol, rtol):
    s = sum((err[c] / (atol[c] + rtol * jnp.maximum(jnp.abs(y[c]), jnp.abs(y_new[c])))) ** 2 for c in range(6))
    return jnp.sqrt(s / 6.0)


def _tableau_arrays(tab):
    c, a_rows, e = tab
    a = np.zeros((len(a_rows), len(a_rows)))
    for i, row in enumerate(a_rows):
        a[i, : len(row)] = row
    return np.asarray(c), a, np.asarray(e)


def _rk_rolled(y, t, h, rhs, tab):
    """One explicit embedded Runge-Kutta step of the pair ``tab`` (:func:`_tableau`) with the stage loop rolled
    (``lax.fori_loop``: one right-hand side to compile; unrolled, the redo did not finish compiling in 15 min).
    ``y`` ``(6, cap)``, ``t``, ``h`` ``(cap,)``; returns ``(y_new, err, f_start, f_end)`` ``(6, cap)`` each, the
    last two the field at the step's ends (its first and last stage)."""
    c, a, e = (jnp.asarray(v) for v in _tableau_arrays(tab))
    n = a.shape[0]
    ks = jnp.zeros((n,) + y.shape, y.dtype).at[0].set(rhs(t, y))

    def stage(i, ks):
        yi = y + h * jnp.tensordot(a[i], ks, axes=1)
        return ks.at[i].set(rhs(t + c[i] * h, yi))

    ks = jax.lax.fori_loop(1, n, stage, ks)
    # the pair is FSAL: the last stage is the field at (t + h, y_new)
    return y + h * jnp.tensordot(a[n - 1], ks, axes=1), h * jnp.tensordot(e, ks, axes=1), ks[0], ks[n - 1]


def _substep(t_end, e, m: Members, atol, rtol, stiffness, engine, period, mode, smooth, tab, poly, tangents: int,
             h_grid, quadrature: bool = False):
    """One adaptive sub-step of the pair ``tab`` for a buffer of members, towards ``t_end`` (the end of a grid step
    of size ``h_grid``): a function of the buffer's state ``(t, y, h, n, lim)`` (times ``(cap,)``, states
    ``(6 + 6 k, cap)``, the controller's step sizes, sub-steps so far, and the time of a located piece boundary the
    next sub-step must not pass, ``t_end`` where none) that returns the next state; a lane with ``t >= t_end`` stays
    as it is. A sub-step whose end lies in another smooth piece of Eq. 3 than its start is retried up to the
    boundary, located on the step's Hermite interpolants (:func:`rattlejax._solver.driveline_crossing.first_crossing`),
    unless the boundary is within ``CROSSING_END`` of its end; the retry keeps the controller's step size, which
    the sub-step after the boundary starts from. After a sub-step in one piece, its own interpolant is continued
    to the next boundary (:func:`rattlejax._solver.driveline_crossing.next_crossing`, up to ``AHEAD`` sub-steps
    on), and the next sub-step stops there: a retry that ended short of its boundary goes on to it, and a boundary
    the interpolant predicts is met without a straddled attempt first. A retry that fails the error test with the
    boundary at its end (a jump of the field: an exact kernel) is retried up to just short of it.

    ``e``, ``m``: the lanes' transmission errors and coefficients; ``atol`` ``(6 + 6 k, cap)`` one entry per
    component (with ``tangents = k > 0`` the state holds ``k`` tangent columns, component ``i`` of column ``j`` at
    ``6 + i k + j``, integrated by the variational equation and error-controlled with the state). The time-only
    terms are the step's shared polynomials (``poly``, the output of
    :func:`rattlejax._solver.driveline_time_terms.step_polynomials`), or per lane where None. ``quadrature``: the
    state ends in the ``N_QUADRATURE`` force integrals (:func:`rows`), integrated with it and left out of the
    error test (no tangents then)."""
    cap = e.shape[0]
    amps, phases, w = engine.amplitudes, engine.phases, engine.fundamental
    expo = 1.0 / (5.0 if len(tab[0]) == len(_C) else 8.0)  # 1 / (order of the error estimate + 1)
    if poly is not None:
        tm, half, c_k, c_te = poly

    def rhs(t, yy):
        tc = jnp.minimum(t, t_end)  # k(t) and T_e(t) are continuous: either side of a grid point will do
        if poly is None:
            k = stiffness(tc, period)
            te = harmonic_sum(tc[:, None], 0.0, amps, phases, w)
        else:
            u = (tc - tm) / half
            k, te = horner(c_k, u), horner(c_te, u)
        f = lambda z: rows(z, k, te, e, m, mode, smooth, quadrature)  # noqa: E731
        if tangents == 0:
            return f(yy)
        q = yy[6:].reshape(6, tangents, cap)
        fy, dq = jax.vmap(lambda qc: jax.jvp(f, (yy[:6],), (qc,)), in_axes=1, out_axes=(None, 1))(q)
        return jnp.concatenate([fy, dq.reshape(6 * tangents, cap)])

    def body(s):
        t, yy, hh, n, lim = s
        active = t < t_end
        h_free = jnp.minimum(hh, t_end - t)
        h_try = jnp.minimum(h_free, lim - t)
        limited = h_try < h_free
        y_new, err, f0, f1 = _rk_rolled(yy, t, h_try, rhs, tab)
        n_err = yy.shape[0] - (N_QUADRATURE if quadrature else 0)
        sc = atol[:n_err] + rtol * jnp.maximum(jnp.abs(yy[:n_err]), jnp.abs(y_new[:n_err]))
        en = jnp.sqrt(jnp.mean((err[:n_err] / sc) ** 2, axis=0))
        inf = jnp.full(t.shape, jnp.inf)
        # what a located time must clear to move t at all: TIME_RESOLUTION ulps of t (a retry shortened by less
        # rounds back to the same end: after 37 excitation periods, t = 1.24 s, a member of
        # periodic_rattle_driveline retried one 4.2e-14 s sub-step to a boundary 1e-16 s short of its end until
        # max_redo_steps)
        res = TIME_RESOLUTION * jnp.finfo(t.dtype).eps * jnp.abs(t_end)
        floor = jnp.maximum(CROSSING_START * h_grid, res)
        if LOCATE_CROSSINGS:
            theta = first_crossing(yy, f0, y_new, f1, h_try, e, m)
            far = theta * h_try > floor
            near_end = (1.0 - theta) * h_try <= jnp.maximum(CROSSING_END * h_try, res)
            # a piece boundary inside the step (not within its last CROSSING_END): step to it instead; and a
            # located retry that failed the error test with its boundary at its end (the field jumps there: an
            # exact kernel): retry up to the boundary from this side
            inside = far & (~near_end | (limited & (en > 1.0) & jnp.isfinite(theta)))
            # a sub-step in one piece: where its own interpolant, continued, meets the next boundary (after a located
            # retry that ended short of its boundary, that boundary; else a prediction the next sub-step stops at)
            ahead = jnp.where(jnp.isfinite(theta), inf, next_crossing(yy, f0, y_new, f1, h_try, e, m, reach=AHEAD))
        else:
            theta, inside, ahead, near_end = inf, jnp.zeros(t.shape, bool), inf, jnp.ones(t.shape, bool)
        ok = (en <= 1.0) & active & ~inside
        last = h_try >= t_end - t
        t_new = jnp.where(ok, jnp.where(last, t_end, t + h_try), t)
        yy = jnp.where(ok, y_new, yy)
        fac = jnp.where(en == 0.0, 5.0, jnp.clip(0.9 * en ** -expo, 0.2, 5.0))
        fac = jnp.where(jnp.isfinite(fac), fac, 0.2)
        # a step cut short at a crossing keeps the controller's step for the next one
        grown = jnp.where(limited & ok, jnp.maximum(hh, h_try * fac), h_try * fac)
        hh = jnp.where(active & ~inside, grown, hh)
        # (not a boundary closer than CROSSING_START: the next sub-step could not advance past it)
        to_ahead = ok & jnp.isfinite(ahead) & ((ahead - 1.0) * h_try > floor)
        # (a retry after a jump aims CROSSING_END short of the boundary: it must shorten the sub-step, and end on
        # this side; the next sub-step then goes to the boundary by the retry's own interpolant)
        # (shorter by at least the time resolution; theta past the end, min(theta, 1): never a longer retry)
        aim = jnp.where(~near_end, theta, jnp.minimum(jnp.minimum(theta, 1.0) * (1.0 - CROSSING_END),
                                                      1.0 - res / h_try))
        lim = jnp.where(inside & active, t + aim * h_try,
                        jnp.where(ok, jnp.where(to_ahead, jnp.minimum(t + ahead * h_try, t_end), t_end), lim))
        return t_new, yy, hh, n + active.astype(n.dtype), lim

    return body


def _redo_queue(y_all, need, e, t0, h, m: Members, atol, rtol, stiffness, engine, period, mode, smooth, max_steps,
                tab, poly, tangents, *, capacity: int, max_iterations: int, quadrature: bool = False):
    """The redo of the members ``need`` ``(B,)`` as a queue through one buffer of ``capacity`` lanes: a lane whose
    member is done (at ``t0 + h``, or after ``max_steps`` sub-steps: unresolved) takes the next member at once, so
    the loop runs about ``sum(sub-steps) / capacity`` sub-steps instead of, per pass of ``capacity`` members, the
    slowest one's. Returns ``(y_end, redone, unresolved, steps)`` over all members ``(B,)`` (``y_end`` the
    members' redone states where ``redone``)."""
    B = need.shape[0]
    cap = capacity
    t_end = t0 + h
    atol = jnp.stack(atol)  # (n_c, B)
    ya = jnp.stack(y_all)

    def load(slot):
        c = jnp.minimum(slot, B - 1)
        return (jnp.take(e, c), m.take(c), jnp.take(atol, c, axis=1))

    slot = compact(need, cap)
    remaining = left_after(need, slot)
    state = (jnp.full((cap,), t0), jnp.take(ya, jnp.minimum(slot, B - 1), axis=1), jnp.full((cap,), 0.5 * h),
             jnp.zeros((cap,), jnp.int32), jnp.full((cap,), t_end))
    out = (ya, jnp.zeros((B,), bool), jnp.zeros((B,), bool), jnp.zeros((B,), jnp.int32))

    def refill(c):
        """Write back the lanes whose member is done and give each free lane the next waiting member."""
        slot, remaining, lanes, state, out, done = c
        t, yy, hh, n, lim = state
        valid = slot < B
        yo, redone, unres, steps = out
        put = jnp.where(done, slot, B)
        yo = yo.at[:, put].set(yy, mode="drop")
        redone = redone.at[put].set(True, mode="drop")
        unres = unres.at[put].set(t < t_end, mode="drop")
        steps = steps.at[put].set(n, mode="drop")
        free = ~valid | done
        nxt = compact(remaining, cap)
        rank = jnp.clip(jnp.cumsum(free.astype(jnp.int32)) - 1, 0, cap - 1)
        new = jnp.where(free, jnp.take(nxt, rank), slot)
        taken = jnp.where(free & (new < B), new, B)
        remaining = remaining.at[taken].set(False, mode="drop")
        fresh = load(new)
        # every lane array has its lanes last: (cap,) coefficients and errors, (n_c, cap) tolerances
        lanes = jax.tree_util.tree_map(lambda f, o: jnp.where(free, f, o), fresh, lanes)
        fy = jnp.take(ya, jnp.minimum(new, B - 1), axis=1)
        state = (jnp.where(free, t0, t), jnp.where(free[None], fy, yy), jnp.where(free, 0.5 * h, hh),
                 jnp.where(free, 0, n), jnp.where(free, t_end, lim))
        return new, remaining, lanes, state, (yo, redone, unres, steps), done

    def body(c):
        slot, remaining, lanes, state, out, it = c
        valid = slot < B
        eb, mb, ab = lanes
        t, yy, hh, n, lim = _substep(t_end, eb, mb, ab, rtol, stiffness, engine, period, mode, smooth, tab, poly,
                                     tangents, h, quadrature)(state)
        t = jnp.where(valid, t, t_end)
        done = valid & ((t >= t_end) | (n >= max_steps))
        # the write-back and refill only when a lane's member is done (a member takes tens of sub-steps)
        c2 = (slot, remaining, lanes, (t, yy, hh, n, lim), out, done)
        slot, remaining, lanes, state, out, _ = jax.lax.cond(jnp.any(done), refill, lambda c: c, c2)
        return slot, remaining, lanes, state, out, it + 1

    def cond(c):
        return jnp.any(c[0] < B) & (c[5] < max_iterations)

    _, _, _, _, out, _ = jax.lax.while_loop(cond, body, (slot, remaining, load(slot), state, out,
                                                         jnp.zeros((), jnp.int32)))
    yo, redone, unres, steps = out
    return tuple(yo), redone, unres, steps


def tolerances(m: Members, engine, atol_rel, rtol):
    """Per-component absolute tolerances ``(6 x (B,))``: ``atol_rel * rtol`` times the members' state scale."""
    scale = state_scale(m, engine.fundamental)
    return tuple(atol_rel * rtol * scale[c] for c in range(6))


def _column_size(q, scale):
    """``N_j = max_i |q_ij| / scale_i`` ``(k, B)``: each tangent column's size in units of the state scale."""
    return jnp.max(jnp.abs(q) / scale[:, None, :], axis=0)


def _tangent_norm(derr, q, q_new, scale, size, rtol):
    """RMS error norm ``(B,)`` of the tangents (``q``, ``q_new``, ``derr`` ``(6, k, B)``): component ``i`` of
    column ``j`` against ``rtol (|q_ij| + scale_i N_j)``, ``N_j`` the column's size (:func:`_column_size`; a column
    is judged relative to itself, as a state is)."""
    sc = rtol * (jnp.maximum(jnp.abs(q), jnp.abs(q_new)) + scale[:, None, :] * size[None])
    return jnp.sqrt(jnp.mean((derr / sc) ** 2, axis=(0, 1)))


def stepper(m: Members, atol, rtol, redo_rtol, *, stiffness, engine, period, mode: str, smooth, tab, capacity: int,
            max_redo_steps: int, max_passes: int, time_poly=None, tangents: int = 0, quadrature: bool = False):
    """The engine's grid step for the members ``m`` (traced coefficients ``(B,)``): a function
    ``advance(carry, t0, h, e, ks, tes) -> carry`` with ``carry = (y, code, redone, redo_steps, grazed, passes_max)`` (``y`` a
    tuple of six ``(B,)`` arrays, the others as in :class:`DrivelineResult`), ``e`` the members' transmission error
    over the step ``(B,)`` and ``ks``, ``tes`` the stiffness and engine torque at the stage times (shared, one value
    per stage). The one step of :func:`solve_driveline_ensemble` and of the streamed statistics
    (:mod:`rattlejax._solver.driveline_stream`).

    ``tangents = k > 0``: ``y`` also holds ``k`` tangent vectors per member (``6 k`` more ``(B,)`` arrays, component
    ``i`` of column ``j`` at ``6 + i k + j``), advanced by the same Runge-Kutta steps applied to the variational
    equation (``jax.jvp`` of the step) and error-controlled with the state, so that a step accepted or redone
    resolves the tangents too (:mod:`rattlejax._solver.driveline_tangents`).

    ``quadrature``: ``y`` also holds the ``N_QUADRATURE`` force integrals after the state (:func:`rows`; no
    tangents then), advanced by the same steps and left out of the error test, so that the state's steps are those
    of a run without them."""
    if quadrature and tangents:
        raise ValueError("the driveline engine integrates the force or the tangents, not both")
    B = m.eta.shape[0]
    n_t = 6 * tangents
    # the state scale of each component (the absolute tolerances are atol_rel rtol times it)
    scale = jnp.stack(atol) / rtol if tangents else None

    _, a_tab, e_tab = (jnp.asarray(v) for v in _tableau_arrays(tab))
    n_stages = a_tab.shape[0]

    def grid_step(y, q, h, e, ks, tes, z0):
        """One step of the pair for every member: ``(y_new, err, q_new, q_err, crossed)`` (``y`` ``(6, B)``; the
        tangents ``q`` ``(6, k, B)``, or None). ``crossed``: a stage state in another smooth piece than the start
        (a crossing inside the step). The stage loop is rolled (``lax.fori_loop``): one right-hand side to
        compile instead of one per stage (the first call of ``solve_driveline_ensemble`` at N = 1000 took 7.6 s
        against 17.3 s unrolled, and the rolled step ran no slower, 2.46 s against 2.64 s; 2026-12-21), and no
        fusion across stages, which for the tangents copied every earlier stage's work into each later one."""

        def rhs(i, yi, qi):
            f = lambda z: rows(z, ks[i], tes[i], e, m, mode, smooth, quadrature)  # noqa: E731
            if qi is None:
                return f(yi), None
            return jax.vmap(lambda qc: jax.jvp(f, (yi,), (qc,)), in_axes=1, out_axes=(None, 1))(qi)

        def combine(row, y_start, kk):
            # a dot product: the stage sums written element by element (or as a reduction) made the whole engine
            # 1.5-5x slower at N = 1000 on two devices (2026-12-21)
            return y_start + h * jnp.tensordot(row, kk, axes=1)

        fy, dq = rhs(0, y, q)
        kk = jnp.zeros((n_stages,) + y.shape, y.dtype).at[0].set(fy)
        kq = None if q is None else jnp.zeros((n_stages,) + q.shape, q.dtype).at[0].set(dq)

        def stage(i, s):
            kk, kq, inside = s
            yi = combine(a_tab[i], y, kk)
            qi = None if q is None else combine(a_tab[i], q, kq)
            inside = inside | (zone(tuple(yi), e, m) != z0)
            fy, dq = rhs(i, yi, qi)
            return kk.at[i].set(fy), None if q is None else kq.at[i].set(dq), inside

        kk, kq, inside = jax.lax.fori_loop(1, n_stages, stage, (kk, kq, jnp.zeros(z0.shape, bool)))
        # the last row of the tableau is the solution (FSAL)
        y_new, err = combine(a_tab[-1], y, kk), h * jnp.tensordot(e_tab, kk, axes=1)
        if q is None:
            return y_new, err, None, None, inside
        return y_new, err, combine(a_tab[-1], q, kq), h * jnp.tensordot(e_tab, kq, axes=1), inside

    def advance(carry, t0, h, e, ks, tes):
        y_all, code, redone, nsub, grazed, pmax = carry
        y = y_all[:6]
        live = code == 0
        z0 = zone(y, e, m)
        q = jnp.stack(y_all[6:]).reshape(6, tangents, B) if tangents else None
        n_y = 6 + (N_QUADRATURE if quadrature else 0)
        y_new, err, dq, derr, crossed = grid_step(jnp.stack(y_all[:n_y]), q, h, e, ks, tes, z0)
        y_new, err = tuple(y_new), tuple(err)
        en = _norm(err, y, y_new, atol, rtol)
        q_new = ()
        if tangents:
            size = _column_size(q, scale)
            en = jnp.maximum(en, _tangent_norm(derr, q, dq, scale, size, rtol))
            q_new = tuple(dq.reshape(n_t, B))
        y_new = y_new + q_new
        finite = jnp.isfinite(en) & jnp.all(jnp.stack([jnp.isfinite(c) for c in y_new]), axis=0)
        ends = z0 != zone(y_new[:6], e, m)
        graze = crossed & ~ends & DETECT_GRAZING
        need = live & finite & ((en > 1.0) | ends | graze)
        grazed = grazed + (live & finite & graze).astype(grazed.dtype)
        code = code | jnp.where(live & ~finite, CODE_NONFINITE, 0)
        live = code == 0
        y_new = tuple(jnp.where(live, a, b) for a, b in zip(y_new, y_all))
        # once per grid step, for every pass and lane of the redo
        poly = None if time_poly is None else step_polynomials(t0, h, stiffness, engine, period, time_poly)
        atol_all = tuple(atol) + ((jnp.ones((B,)),) * N_QUADRATURE if quadrature else ())
        if tangents:  # a tangent column's absolute tolerance scales with the column (see _tangent_norm)
            atol_all += tuple((jnp.stack(atol)[:, None, :] * size[None]).reshape(n_t, B))

        factor = redo_rtol / rtol
        yb, did, unres, nb = _redo_queue(y_all, need, e, t0, h, m, tuple(a * factor for a in atol_all), redo_rtol,
                                         stiffness, engine, period, mode, smooth, max_redo_steps, tab, poly, tangents,
                                         capacity=capacity, max_iterations=max_passes * max_redo_steps,
                                         quadrature=quadrature)
        yn = tuple(jnp.where(did, a, b) for a, b in zip(yb, y_new))
        code = code | jnp.where(unres, CODE_UNRESOLVED, 0)
        # the buffer loads the step needed (what the passes of a buffer without a queue would have been)
        p = (jnp.sum(need).astype(jnp.int32) + capacity - 1) // capacity
        return yn, code, redone + did.astype(redone.dtype), nsub + nb, grazed, jnp.maximum(pmax, p)

    return advance


def init_carry(y0, quadrature: bool = False):
    """The engine carry of states ``y0`` ``(B, 6)`` (see :func:`stepper`; with ``quadrature``, the force integrals
    after the state, zero)."""
    zi = jnp.zeros((y0.shape[0],), jnp.int32)
    q = (jnp.zeros((y0.shape[0],), y0.dtype),) * N_QUADRATURE if quadrature else ()
    return tuple(y0[:, c] for c in range(6)) + q, zi, zi, zi, zi, jnp.zeros((), jnp.int32)


def pair_error(pitch, n, b: int):
    """The members' transmission error of mesh cycle ``n`` (the incoming pair's, exact jumps) ``(B,)``."""
    if pitch is None:
        return jnp.zeros((b,))
    return (jax.lax.dynamic_index_in_dim(pitch.pinion, n % pitch.z1, axis=1, keepdims=False)
            - jax.lax.dynamic_index_in_dim(pitch.wheel, n % pitch.z2, axis=1, keepdims=False))


@eqx.filter_jit
def _run(model, y0, grid, k_tab, te_tab, atol_rel, rtol, redo_rtol, capacity, max_redo_steps, max_passes, smooth,
         method, time_poly):
    m = members_of(model)
    B = y0.shape[0]
    atol = tolerances(m, grid["engine"], atol_rel, rtol)
    advance = stepper(m, atol, rtol, redo_rtol, stiffness=grid["stiffness"], engine=grid["engine"],
                      period=grid["period"], mode=model.params.damping_mode, smooth=smooth, tab=_tableau(method),
                      capacity=capacity, max_redo_steps=max_redo_steps, max_passes=max_passes, time_poly=time_poly)
    pitch = model.params.pitch

    def step(carry, x):
        return advance(carry, x["t0"], x["h"], pair_error(pitch, x["cycle"], B), x["k"], x["te"]), None

    xs = dict(t0=grid["t0"], h=grid["h"], cycle=grid["cycle"], k=k_tab, te=te_tab)
    (y, code, redone, nsub, grazed, pmax), _ = jax.lax.scan(step, init_carry(y0), xs)
    ys = jnp.stack(y, axis=-1)
    ys = jnp.where((code == 0)[:, None], ys, jnp.nan)
    return ys, code, redone, nsub, grazed, pmax


def _share(model_arrays, y0, grid_arrays, k_tab, te_tab, atol_rel, rtol, redo_rtol, *, statics):
    """``_run`` for one device share (the members' array leaves split, the static parts closed over)."""
    model_static, grid_static, capacity, max_redo_steps, max_passes, smooth, method, time_poly = statics
    ys, code, redone, nsub, grazed, pmax = _run(eqx.combine(model_arrays, model_static), y0,
                                        eqx.combine(grid_arrays, dict(grid_static)), k_tab, te_tab, atol_rel, rtol,
                                        redo_rtol, capacity, max_redo_steps, max_passes, smooth, method, time_poly)
    return ys, code, redone, nsub, grazed, pmax[None]


def _sharded_run(n_dev: int, statics: tuple):
    return cached_sharded(("driveline", statics), lambda: functools.partial(_share, statics=statics), n_dev,
                          (0, 0, None, None, None, None, None, None), (0, 0, 0, 0, 0, "max"))


def solve_driveline_ensemble(
    model: Driveline3DOF,
    t1: float,
    *,
    t0: float = 0.0,
    y0=None,
    steps_per_mesh: int = 32,
    rtol: float = 1e-8,
    redo_rtol: float | None = None,
    atol: float = 1.0,
    capacity: int | None = None,
    max_redo_steps: int = 4000,
    method: str = "dopri8",
    devices: int | None = None,
) -> DrivelineResult:
    """Integrate ``B`` Eq. 3 driveline members from ``t0`` to ``t1`` [s] on one fixed grid, redoing the member-steps
    that change a smooth piece of the model or fail the error test adaptively in a compacted buffer (see
    :mod:`rattlejax._solver.driveline_engine`).

    Args:
        model: a stacked :class:`rattlejax.Driveline3DOF` (:func:`rattlejax.stack_models` of ``B`` members; array
            leaves ``(B, ...)``); stiffness, engine speed and harmonics equal for all members.
        t1, t0: span [s], ``t1 > t0``.
        y0: initial states ``(B, 6)`` or ``(6,)`` (default rest, zeros).
        steps_per_mesh: grid steps per mesh period (>= 4); the grid also lands on every stiffness kink and
            mesh-cycle start. Speed only (the tolerance controls the error): in ``benchmarks/driveline_peers.py``
            the redo's sub-steps are about the same at 32 to 192 steps per mesh period (they resolve the contact,
            stage and friction changes), so the fewest main steps whose redo fraction stays small win: 32 (4 %
            redone) ran 1.6-1.7 s, 64 1.8-2.2 s, 128 2.9-3.2 s, while 24 redid 25 % of the member-steps (3.1 s).
        rtol: relative tolerance of the acceptance test of the fixed steps (> 0); the absolute tolerance of
            component ``i`` is ``atol * rtol * s_i`` with the member's state scale ``s_i`` (clutch stage angle,
            shaft twist at the stage-1 limit torque, backlash angle, and these times the firing angular
            frequency; see :func:`rattlejax._solver.driveline_members.state_scale`).
        redo_rtol: tolerance of the adaptive redo (default ``rtol / 100``, ``REDO_TOLERANCE_FACTOR``: the crossings
            it integrates are where errors are amplified); atol: see ``rtol`` (> 0, default 1).
        capacity: lanes of the redo buffer (default :func:`default_redo_capacity` of the share), run as a queue:
            a lane whose member is done takes the next one.
        max_redo_steps: adaptive sub-steps per redo before the member is flagged (code 2).
        method: the fixed grid step, ``"dopri8"`` (Prince-Dormand 8(7), 14 stages; default) or ``"dopri5"``
            (Dormand-Prince 5(4), 7 stages); the redo is the same pair, adaptive.
        devices: local devices the members are split across (``jax.shard_map``, one share each; default all, at
            least 64 members per device, and only when they divide ``B``; see
            :mod:`rattlejax._solver.member_devices`). ``capacity`` is then per share.

    Returns:
        :class:`DrivelineResult`.
    """
    if not isinstance(model, Driveline3DOF):
        raise ValueError(f"model = {type(model).__name__} is not supported: allowed a stacked Driveline3DOF")
    redo_rtol = check_settings(steps_per_mesh, rtol, atol, redo_rtol, max_redo_steps, method)
    t0, t1 = float(t0), float(t1)
    if not (math.isfinite(t0) and math.isfinite(t1) and t1 > t0):
        raise ValueError(f"t1 = {t1} must be finite and > t0 = {t0}")
    if jnp.ndim(model.params.inertia1) != 1:
        raise ValueError("model must be stacked: every array leaf with a leading member axis (rj.stack_models)")
    B = int(model.params.inertia1.shape[0])
    n_dev = member_devices(B, devices, equal_shares=True)
    b_share = B // n_dev
    # a redo sub-step costs in proportion to the buffer's lanes, and the queue keeps them busy: a small buffer
    # (benchmarks/README.md, the redo as a queue)
    capacity = default_redo_capacity(b_share) if capacity is None else check_int("capacity", capacity, lower=1)
    capacity = min(capacity, b_share)
    y0 = jnp.zeros((B, 6)) if y0 is None else jnp.broadcast_to(jnp.asarray(y0, dtype=float), (B, 6))
    stiffness, engine, period = shared_terms(model)
    # every kink and rounding-band edge of k(t) a grid point: on each step k is one polynomial
    starts, hs, cycle = step_grid(t0, t1, period, piece_phases(stiffness), steps_per_mesh)
    time_poly = polynomial_degrees(stiffness, engine, float(np.max(hs)))
    ts = jnp.asarray(starts)[:, None] + jnp.asarray(hs)[:, None] * jnp.asarray(_tableau(method)[0])[None, :]
    k_tab = stiffness(ts, period)
    te_tab = harmonic_sum(ts[..., None], 0.0, engine.amplitudes, engine.phases, engine.fundamental)
    grid = dict(t0=jnp.asarray(starts), h=jnp.asarray(hs), cycle=jnp.asarray(cycle), stiffness=stiffness,
                engine=engine, period=period)
    # tolerances traced (a new tolerance does not recompile); buffer sizes static
    tol = lambda v: jnp.asarray(float(v))  # noqa: E731
    max_passes = max(1, -(-b_share // capacity)) + 1
    if n_dev == 1:
        ys, code, redone, nsub, grazed, pmax = _run(model, y0, grid, k_tab, te_tab, tol(atol), tol(rtol), tol(redo_rtol),
                                            capacity, max_redo_steps, max_passes, smoothing_flags(model), method,
                                            time_poly)
    else:
        model_arrays, model_static = eqx.partition(model, eqx.is_array)
        grid_arrays, grid_static = eqx.partition(grid, eqx.is_array)
        statics = (model_static, tuple(sorted(grid_static.items())), capacity, max_redo_steps, max_passes,
                   smoothing_flags(model), method, time_poly)
        run, place = _sharded_run(n_dev, statics)
        ys, code, redone, nsub, grazed, pmax = run(*place((model_arrays, y0, grid_arrays, k_tab, te_tab, tol(atol), tol(rtol),
                                                   tol(redo_rtol))))
        pmax = pmax.reshape(())
    return DrivelineResult(ys=ys, code=code, redone=redone, redo_steps=nsub, grazed=grazed, passes_max=pmax,
                           steps=len(starts))
