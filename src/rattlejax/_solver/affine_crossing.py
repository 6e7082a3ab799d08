"""Exact resolution of one grid step for the members that (may) change backlash branch inside it.

Called on a compacted buffer of ``C`` members (see :mod:`rattlejax._solver.affine_engine`). A member is carried as its
branch ``b`` (0 drive flank, 1 gap, 2 back flank), a *virtual initial state* ``Y = (Y_w, Y_v)`` at the step start
for the flow of that branch (so that its trajectory is ``w(theta) = Y_w A(theta) + Y_v B(theta) + P(theta)`` with
the shared series of :mod:`rattlejax._solver.affine_maps`), and the point ``theta_s`` up to which the step is resolved.
Each iteration of a ``while_loop`` (all buffer members together, masked):

1. evaluates the distance ``g >= 0`` to each boundary of the branch (``w`` on the drive flank, ``-w`` on the back
   flank; ``-w`` and ``w + eta`` in the gap) at the ``M + 1`` nodes;
2. takes the first node interval after ``theta_s`` whose right end is outside (``g < 0``: a crossing) or which
   comes closer to a boundary than the interpolation bound ``rho_fine`` allows to exclude (a possible grazing
   excursion), unless ``w`` is provably monotone on it (the linear interpolant of ``w_t`` through the nodes
   clears zero by its own bound: then the distance has its minimum at an end);
3. on that interval, in the local Taylor series (exact to ~1e-16): a crossing is located by a safeguarded
   Newton-bisection; a possible grazing excursion is resolved by locating the minimum of ``g`` (Newton on
   ``g'``) and, if it lies outside, the first root before it (a double crossing inside one node interval: it is
   *counted* as grazing and handled exactly, never dropped);
4. at a crossing the member switches branch and flow; ``Y`` for the new flow follows from the crossing state by
   inverting the new flow's 2x2 fundamental matrix at the crossing (determinant ``exp(-2 zeta t)``, Liouville);
   without crossing the member advances to the interval's right node.

A member is finished when no interval is flagged; one that needs more than ``max_iterations`` iterations is
returned as unresolved (flagged by the caller). An iteration costs in proportion to its slots, used or not, and
most members finish in one or two: with ``sizes`` (:func:`tail_sizes`) an iteration whose active slots fit a
smaller buffer runs there, gathered and scattered back. Shapes: per-member arrays ``(C,)``; tables as in
:class:`rattlejax._solver.affine_maps.AffineTables` for one step (leading ``T`` dropped).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .compaction import compact

#: at most this many Newton updates per located root: a near-tangent crossing converges linearly at first, and 6
#: left one of the peers_members.py members 1e-9 off at 8 steps/mesh (10: 7e-11, the level of the reference)
NEWTON_ITERATIONS = 10
#: a Newton update below this (in units of the node interval) ends the root search: the next is below rounding
NEWTON_TOLERANCE = 1e-9
MIN_ITERATIONS = 4


def _poly(c, x):
    """Horner: ``sum_n c[..., n] x^n`` and its derivative in ``x``; ``c`` (C, D+1), ``x`` (C,)."""
    v = c[:, -1]
    d = jnp.zeros_like(x)
    for n in range(c.shape[1] - 2, -1, -1):
        d = d * x + v
        v = v * x + c[:, n]
    return v, d


def _poly2(c, x):
    """Value, first and second derivative of the polynomial ``c`` at ``x``."""
    n = jnp.arange(c.shape[1], dtype=c.dtype)
    v, d = _poly(c, x)
    _, dd = _poly(c[:, 1:] * n[1:], x)
    return v, d, dd


def _interval(local, f, q):
    """``local[f, q]`` per member: ``local`` (2, M, 3, D+1) -> (C, 3, D+1)."""
    M = local.shape[1]
    return jnp.take(local.reshape((2 * M,) + local.shape[2:]), f * M + q, axis=0)


def tail_sizes(C: int) -> tuple[int, ...]:
    """The buffer sizes of :func:`resolve_step`'s iterations for a buffer of ``C`` slots: ``(C, C / 4)`` (a multiple
    of 8) from 64 slots, else ``(C,)``.

    An iteration costs in proportion to its slots, used or not, and after the first one or two few slots are still
    active (28 % of the slot-iterations did work in ``benchmarks/peers_members.py``), so the later iterations run
    on the quarter buffer, gathered. Each size is one more compiled copy of the iteration (about 4 s), so there are
    two, and one below 64 slots, where the saving is small. Measured in one process, interleaved (496 buffer passes
    of 128 slots, 9 rounds): 1007-1243 us per pass on one size, 713-895 on ``(C, C / 4)``, 691-892 on ``(C, C / 4,
    C / 16)``, 719-921 on ``(C, C / 8)`` (``benchmarks/README.md``, issue 16)."""
    if C < 64:
        return (C,)
    return (C, max(8, (C // 4 + 7) // 8 * 8))


def resolve_step(z, v, e, eta, nodes, local, rho_fine, h, active, *, max_iterations: int,
                 sizes: tuple[int, ...] | None = None):
    """Resolve one step exactly for ``C`` members.

    Args:
        z, v: states at the step start, ``(C,)``.
        e: transmission error of the step's mesh cycle, ``(C,)``; eta: backlash ``(C,)``.
        nodes ``(2, 6, M + 1)``, local ``(2, M, 3, D + 1)`` (or a pair ``(build, data)``: ``data`` a pytree of
            per-slot arrays, leading axis ``C``, and ``build(nodes, data)`` a function ``local(f, q, weights=None,
            at=None)`` of the flows and node intervals ``(C,)`` that returns their series ``(C, 3, D + 1)``; with
            ``weights = (yw, yv)`` the trajectory's ``yw A + yv B + P`` ``(C, D + 1)``; with ``at = phi`` ``(C,)``
            the series' values and ``phi``-derivatives there, ``(C, 3)`` each), rho_fine ``(2, 3)`` or ``(2, 6)``
            (with the bounds of the time derivatives: then node intervals on which ``w`` is provably monotone are
            not searched): this step's tables.
        h: step length (scalar, model time). Per-slot tables (each member its own step, the per-member engine):
            ``nodes`` ``(C, 2, 6, M + 1)``, ``rho_fine`` ``(C, 2, 3)``, ``h`` ``(C,)`` and ``local`` a pair.
        active: ``(C,)`` bool, the buffer slots holding a member (the others are padding and stay idle).
        sizes: the buffer sizes an iteration may run on, largest first (default ``(C,)``; see :func:`tail_sizes`):
            each iteration runs on the smallest that holds the active slots, gathered from the buffer. A member's
            result does not depend on the size (every operation is per slot).

    Returns:
        ``(z1, v1, crossings, grazing, unresolved)``: end states ``(C,)``, branch changes in the step (int),
        crossings found by the grazing test (no sign change at the nodes), and a bool for members left unresolved.
    """
    M = nodes.shape[-1] - 1
    hl = h / M
    u = z + e
    drive = (u > 0) | ((u == 0) & (v > 0))
    back = ~drive & ((u < -eta) | ((u == -eta) & (v < 0)))
    b = jnp.where(drive, 0, jnp.where(back, 2, 1))
    c = e + jnp.where(back, eta, 0.0)
    w = z + c
    g1 = jnp.where(b == 0, w, -w)
    g2 = jnp.where(b == 1, w + eta, jnp.inf)
    zero_i = jnp.zeros(z.shape, dtype=jnp.int32)
    # tables shared by the buffer get a leading slot axis of 1, per-slot tables (the per-member engine) have C:
    # nodes (1 or C, 2, 6, M + 1), rho_fine (1 or C, 2, 3 or 6); both broadcast against the (C,) members
    if nodes.ndim == 3:
        nodes, rho_fine = nodes[None], rho_fine[None]
    if isinstance(local, tuple):
        build, data = local
        table = None
    else:
        build, data, table = None, (), local
    # rho_fine (2, 6) carries the bounds of the time derivatives too (affine_maps); (2, 3): values only
    monotone = rho_fine.shape[-1] == 6

    def flags(b, yw, yv, qs, gs1, gs2, t):
        """The first node interval at or after ``theta_s`` that holds a crossing or a possible grazing excursion:
        ``(has, q, w_r)`` per member (any flagged, its index, ``w`` at its right node).

        Laid out ``(M, C)`` (slots minor) and reduced row by row after one materialisation: XLA:CPU emitted the
        ``(C, M)`` form's ``argmax`` along the minor axis as a scalar loop that recomputed its fused producer per
        element, and copied the test into each result's kernel; that made it most of a resolve iteration."""
        gap = b == 1
        s1 = jnp.where(b == 0, 1.0, -1.0)
        eta = t["eta"]

        def branch(table):  # the member's branch entry of a (1 or C, 2, n) table, per member
            return lambda i: jnp.where(gap, table[:, 1, i], table[:, 0, i])

        def at_nodes(table):  # (1 or C, 2, 3, M + 1) series values at the nodes -> the trajectory, (M + 1, C)
            pick = lambda k: jnp.where(gap[None, :], table[:, 1, k].T, table[:, 0, k].T)  # noqa: E731
            return yw[None, :] * pick(0) + yv[None, :] * pick(1) + pick(2)

        wn = at_nodes(t["nodes"][:, :, 0::2])
        # distance to the nearer boundary at every node (one value for both of the gap's boundaries)
        gn = jnp.where(gap[None, :], jnp.minimum(-wn, wn + eta[None, :]), s1[None, :] * wn)
        rf = branch(t["rho_fine"])
        rho = jnp.abs(yw) * rf(0) + jnp.abs(yv) * rf(1) + rf(2)
        gs = jnp.minimum(gs1, gs2)
        jj = jnp.arange(M)[:, None]
        first = jj == qs[None, :]
        left = jnp.where(first, gs[None, :], gn[:-1])
        right = gn[1:]
        # in the interval where the member has just crossed into the branch (g = 0 at theta_s, moving inward)
        # only a sign change counts: a dip needs a maximum and a minimum inside one node interval
        entered = first & (gs == 0)[None, :]
        near = jnp.minimum(left, right) < rho[None, :]
        if monotone:
            # an interval on which the distance to each boundary is provably monotone (its derivative's linear
            # interpolant clears zero by the derivative bound) holds no crossing when both ends are inside:
            # this clears the intervals right after a crossing, where the member starts on the boundary
            wd = at_nodes(t["nodes"][:, :, 1::2])  # w_t at the nodes
            rho_d = (jnp.abs(yw) * rf(3) + jnp.abs(yv) * rf(4) + rf(5))[None, :]
            lo_d = jnp.minimum(wd[:-1], wd[1:]) - rho_d
            hi_d = jnp.maximum(wd[:-1], wd[1:]) + rho_d
            # w monotone on the interval: then each boundary distance is monotone too, and its minimum is at an end
            mono = (lo_d > 0) | (hi_d < 0)
            near = near & ~(mono & (left >= 0) & (right >= 0))
        flagged = (jj >= qs[None, :]) & ((right < 0) | (near & ~entered))
        # materialised once: XLA:CPU otherwise copies the whole test into each of the three results' kernels
        flagged, w_right = jax.lax.optimization_barrier((flagged, wn[1:]))
        has = jnp.zeros(b.shape, bool)
        q = jnp.zeros(b.shape, jnp.int32)
        w_r = w_right[0]
        for j in reversed(range(M)):  # the first flagged interval wins
            has = has | flagged[j]
            q = jnp.where(flagged[j], j, q)
            w_r = jnp.where(flagged[j], w_right[j], w_r)
        return has, q, w_r

    def body(s, t):
        eta, hl = t["eta"], t["hl"]
        b, yw, yv, ths, active, q = s["b"], s["yw"], s["yv"], s["ths"], s["active"], s["q"]
        # every member in the loop has a flagged interval q (found by the previous iteration's look-ahead: a member
        # whose rest of the step is clear leaves the loop without another iteration)
        has = active
        f = (b == 1).astype(jnp.int32)
        s1 = jnp.where(b == 0, 1.0, -1.0)
        gap = b == 1
        # the node interval holding theta_s, carried: floor(theta_s M) of a point at a node (theta_s = (q + 1) / M
        # after an advance, or a crossing at phi ~ 0) can round into the interval before, which the search has left
        qs = s["qs"]
        w_r = s["w_r"]
        # which boundary: in the gap the back flank's when the node lies in its half
        use2 = gap & (w_r < -0.5 * eta)
        # the distance polynomial on interval q, in phi in [0, 1]
        if build is not None:  # the member's trajectory series directly (one recurrence, not three)
            local = build(t["nodes"], t["data"])
            wc = local(f, q, (yw, yv))
        else:
            L = _interval(table, f, q)  # (C, 3, D+1)
            wc = yw[:, None] * L[:, 0] + yv[:, None] * L[:, 1] + L[:, 2]
        sig = jnp.where(use2, 1.0, s1)
        gc = sig[:, None] * wc
        gc = gc.at[:, 0].add(jnp.where(use2, eta, 0.0))
        phi_a = jnp.where(q == qs, jnp.clip(ths * M - q, 0.0, 1.0), 0.0)
        g_a, gp_a = _poly(gc, phi_a)
        g_b, gp_b = _poly(gc, jnp.ones_like(phi_a))
        exit_ = g_b < 0
        has_min = ~exit_ & (gp_a < 0) & (gp_b > 0)
        # minimum of g: Newton on g' from the root of its linear interpolant (only when some member needs it)

        def minimum(_):
            p = jnp.clip(phi_a - gp_a * (1.0 - phi_a) / jnp.where(gp_b != gp_a, gp_b - gp_a, 1.0), phi_a, 1.0)
            for _ in range(MIN_ITERATIONS):
                _, d1, d2 = _poly2(gc, p)
                p = jnp.clip(p - d1 / jnp.where(d2 != 0, d2, 1.0), phi_a, 1.0)
            gm, _, d2 = _poly2(gc, p)
            # start for the root before the minimum: the parabola through it (exact in the grazing limit)
            start = jnp.clip(p - jnp.sqrt(jnp.maximum(-2.0 * gm / jnp.where(d2 > 0, d2, 1.0), 0.0)), phi_a, p)
            return p, gm, start

        phi_m, g_m, dip_start = jax.lax.cond(jnp.any(has_min & has), minimum,
                                             lambda _: (jnp.ones_like(g_b), g_b, jnp.ones_like(g_b)), None)
        dip = has_min & (g_m < 0)
        event = has & (exit_ | dip)
        # the root and the new flow only when some member has an event (often none: a pass's last iteration
        # only confirms that nothing is left, and grazing checks mostly advance)

        def locate(_):
            lo = phi_a
            hi = jnp.where(exit_, 1.0, phi_m)
            g_hi = jnp.where(exit_, g_b, g_m)
            ga = jnp.maximum(g_a, 0.0)
            phi = lo + (hi - lo) * ga / jnp.where(ga - g_hi > 0, ga - g_hi, 1.0)
            # right after a crossing g(phi_a) = 0 is the old root: search the next one from the right end
            just_crossed = (q == qs) & (jnp.where(use2, s["gs2"], s["gs1"]) == 0)
            # (start there from the parabola with the slope at theta_s through the right end)
            span = jnp.maximum(1.0 - phi_a, 1e-300)
            curv = (g_b - gp_a * span) / (span * span)
            back_start = jnp.clip(phi_a - gp_a / jnp.where(curv < 0, curv, -1.0), phi_a, 1.0)
            phi = jnp.where(just_crossed, back_start, jnp.where(exit_, phi, dip_start))
            def newton(bracket):
                phi, lo, hi, going, it = bracket
                gv, gd = _poly(gc, phi)
                lo = jnp.where(gv > 0, phi, lo)
                hi = jnp.where(gv <= 0, phi, hi)
                nxt = phi - gv / jnp.where(gd != 0, gd, 1.0)
                new = jnp.where((nxt >= lo) & (nxt <= hi), nxt, 0.5 * (lo + hi))
                # a member whose own root has settled keeps it (its bracket is not read again): updating it while
                # others converge made its last bits depend on its neighbours in the buffer, i.e. on the batch
                return jnp.where(going, new, phi), lo, hi, going & (jnp.abs(new - phi) > NEWTON_TOLERANCE), it + 1

            # a loop, not unrolled: its carry is materialised between iterations, where XLA:CPU fused each
            # unrolled iteration's bracket into the next ones' (the work grew with the square of the iterations);
            # each member stops once its root moves by at most NEWTON_TOLERANCE (of the node interval), all after
            # NEWTON_ITERATIONS: Newton converges quadratically, so the step after that one is below rounding
            phi, lo, hi, _, _ = jax.lax.while_loop(
                lambda b: jnp.any(b[3]) & (b[4] < NEWTON_ITERATIONS), newton,
                (phi, lo, hi, event, jnp.zeros((), jnp.int32)))
            # crossing state and the new branch
            _, wd = _poly(wc, phi)
            vc = wd / hl
            up = ~use2  # crossed the boundary g1 (drive/back contact boundary or the gap's drive side)
            b_new = jnp.where(b == 1, jnp.where(up, 0, 2), 1)
            w_new = jnp.where((b == 2) & (b_new == 1), -eta, 0.0)
            f_new = (b_new == 1).astype(jnp.int32)
            if build is not None:  # the three series' values at phi only, summed as they are generated
                val, der = local(f_new, q, at=phi)
                (A, B, P), (Ad, Bd, Pd) = val.T, der.T
            else:
                Ln = _interval(table, f_new, q)
                A, Ad = _poly(Ln[:, 0], phi)
                B, Bd = _poly(Ln[:, 1], phi)
                P, Pd = _poly(Ln[:, 2], phi)
            Ad, Bd, Pd = Ad / hl, Bd / hl, Pd / hl
            det = A * Bd - B * Ad
            rw, rv = w_new - P, vc - Pd
            yw_new = (rw * Bd - B * rv) / det
            yv_new = (A * rv - Ad * rw) / det
            th_c = (q + phi) / M
            gs1_new = jnp.where(b_new == 1, jnp.where(b == 2, eta, 0.0), 0.0)
            gs2_new = jnp.where(b_new == 1, jnp.where(b == 2, 0.0, eta), jnp.inf)
            return b_new, yw_new, yv_new, th_c, gs1_new, gs2_new

        b_new, yw_new, yv_new, th_c, gs1_new, gs2_new = jax.lax.cond(
            jnp.any(event), locate, lambda _: (b, yw, yv, ths, s["gs1"], s["gs2"]), None)
        # no event: advance to the right node of interval q
        th_r = (q + 1.0) / M
        gr1 = s1 * w_r
        gr2 = jnp.where(gap, w_r + eta, jnp.inf)
        ev = event
        adv = has & ~event
        pick = lambda a, new, old: jnp.where(a, new, old)  # noqa: E731
        b2, yw2, yv2 = pick(ev, b_new, b), pick(ev, yw_new, yw), pick(ev, yv_new, yv)
        ths2 = pick(ev, th_c, pick(adv, th_r, ths))
        gs1_2 = pick(ev, gs1_new, pick(adv, gr1, s["gs1"]))
        gs2_2 = pick(ev, gs2_new, pick(adv, gr2, s["gs2"]))
        qs2 = pick(ev, q, pick(adv, jnp.minimum(q + 1, M - 1), qs))
        has2, q2, w_r2 = flags(b2, yw2, yv2, qs2, gs1_2, gs2_2, t)
        done = active & (~has2 | (adv & (q == M - 1)))
        return dict(b=b2, yw=yw2, yv=yv2, ths=ths2, qs=qs2, gs1=gs1_2, gs2=gs2_2, q=q2, w_r=w_r2,
                    active=active & ~done, cross=s["cross"] + ev.astype(jnp.int32),
                    graze=s["graze"] + (ev & dip).astype(jnp.int32), it=s["it"] + 1)

    full = dict(eta=eta, hl=hl, nodes=nodes, rho_fine=rho_fine, data=data)
    # the tables with a slot axis (gathered into a smaller buffer); the shared ones are broadcast as they are
    slot_keys = ("eta", "data") + (("hl",) if jnp.ndim(hl) else ()) + (
        ("nodes", "rho_fine") if nodes.shape[0] > 1 else ())
    ths0 = jnp.zeros_like(z)
    has0, q0, w_r0 = flags(b, w, v, zero_i, g1, g2, full)
    state = dict(b=b, yw=w, yv=v, ths=ths0, qs=zero_i, gs1=g1, gs2=g2, q=q0, w_r=w_r0,
                 active=active & has0, cross=zero_i, graze=zero_i, it=jnp.zeros((), jnp.int32))
    C = z.shape[0]
    sizes = (C,) if sizes is None else tuple(sizes)

    def at_size(size):
        """An iteration on the ``size`` lowest active slots, gathered (``size = C``: on the buffer as it is)."""
        if size == C:
            return lambda s: body(s, full)

        def run(s):
            idx = compact(s["active"], size)
            take = lambda a: jnp.take(a, idx, axis=0, mode="clip")  # noqa: E731
            sub = {k: take(a) for k, a in s.items() if k not in ("it", "active")}
            sub["active"] = jnp.take(s["active"], idx, mode="fill", fill_value=False)  # padding slots stay idle
            sub["it"] = s["it"]
            t = {k: (jax.tree_util.tree_map(take, a) if k in slot_keys else a) for k, a in full.items()}
            out = body(sub, t)
            new = {k: s[k].at[idx].set(out[k], mode="drop") for k in sub if k != "it"}
            new["it"] = out["it"]
            return new

        return run

    def step(s):
        n = jnp.sum(s["active"])
        which = sum((n <= size).astype(jnp.int32) for size in sizes[1:])
        return jax.lax.switch(which, [at_size(size) for size in sizes], s) if len(sizes) > 1 else body(s, full)

    s = jax.lax.while_loop(lambda s: jnp.any(s["active"]) & (s["it"] < max_iterations), step, state)
    f = (s["b"] == 1).astype(jnp.int32)
    nv = jnp.where((f == 1)[:, None], nodes[:, 1, :, -1], nodes[:, 0, :, -1])  # (C, 6)
    w1 = s["yw"] * nv[:, 0] + s["yv"] * nv[:, 2] + nv[:, 4]
    v1 = s["yw"] * nv[:, 1] + s["yv"] * nv[:, 3] + nv[:, 5]
    c1 = e + jnp.where(s["b"] == 2, eta, 0.0)
    return w1 - c1, v1, s["cross"], s["graze"], s["active"]


__all__ = ["resolve_step", "tail_sizes"]
