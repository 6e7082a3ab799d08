"""An independent reference integrator for Eq. 7, used only by the tests.

Written from the paper's equations, not from rattlejax's kernels: scipy DOP853 at tight tolerances, restarted
at every stiffness breakpoint and mesh-cycle boundary, and at every backlash crossing, which is located as an
event. Between restarts the right-hand side is one smooth (linear-in-z) branch, so the integrator never sees
a kink. scipy's event test is a sign change between accepted steps, which misses an excursion out of a branch
and back within one step (a grazing contact); each segment's dense output is therefore also scanned for such
excursions (:func:`_grazing_event`). Without that scan ~1 % of the members of ``benchmarks/peers.py`` missed a
grazing pair and were off by up to 8e-6.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp


def sato_piecewise(tau: float, period: float, eps: float) -> float:
    """Eq. 8 as printed (with tau2 = 0.9 (eps - 1) T_z), branch by branch."""
    d = (eps - 1.0) * period
    if tau < 0.1 * d:
        return (20.0 / 3.0) * tau / d + 1.0
    if tau < 0.9 * d:
        return 5.0 / 3.0
    if tau < d:
        return -(20.0 / 3.0) * tau / d + 23.0 / 3.0
    return 1.0


def reference_solution(
    *,
    zeta,
    eta,
    nu,
    z1,
    amplitudes,
    phases=None,
    mean_force=0.0,
    eps=None,
    k_const=None,
    pinion=None,
    wheel=None,
    y0=(0.0, 0.0),
    t_end=100.0,
    t_eval=None,
    rtol=1e-12,
    atol=1e-12,
    cylinders=4,
):
    """Integrate Eq. 7 from t* = 0 to ``t_end``; return states at ``t_eval`` (shape (n, 2)) and the crossings."""
    amplitudes = np.atleast_1d(np.asarray(amplitudes, float))
    phases = np.zeros_like(amplitudes) if phases is None else np.asarray(phases, float)
    period = 2.0 * math.pi / nu
    w1 = 0.5 * cylinders * nu / z1
    orders = np.arange(1, amplitudes.size + 1)

    def forcing(t):
        return mean_force + float(np.sum(amplitudes * np.sin(orders * w1 * t + phases)))

    def error(n):
        if pinion is None:
            return 0.0
        return float(pinion[n % len(pinion)] - wheel[n % len(wheel)])

    # segment boundaries: cycle starts and the Sato breakpoints
    cuts = []
    n_cycles = int(math.ceil(t_end / period)) + 1
    for n in range(n_cycles):
        s = n * period
        cuts.append(s)
        if eps is not None:
            d = eps - 1.0
            cuts += [s + 0.1 * d * period, s + 0.9 * d * period, s + d * period]
    cuts = sorted(c for c in set(cuts) if 0.0 < c < t_end) + [t_end]

    def region_of(delta, ddelta):
        if delta > 0 or (delta == 0 and ddelta > 0):
            return "drive"
        if delta < -eta or (delta == -eta and ddelta < 0):
            return "back"
        return "gap"

    y = np.array(y0, float)
    t = 0.0
    t_eval = np.array([] if t_eval is None else t_eval, float)
    out = np.full((t_eval.size, 2), np.nan)
    crossings = []
    n_seg = 0
    region = None
    for t_cut in cuts:
        n = int(math.floor((t + t_cut) / 2.0 / period))  # cycle of the segment's midpoint
        e = error(n)
        tau_mid = 0.5 * (t + t_cut) - n * period
        if k_const is not None:
            k_of = lambda tt: k_const
        else:
            # linear inside the segment: evaluate the branch chosen at the midpoint
            d = (eps - 1.0) * period
            if tau_mid < 0.1 * d:
                k_of = lambda tt, n=n: (20.0 / 3.0) * (tt - n * period) / d + 1.0
            elif tau_mid < 0.9 * d:
                k_of = lambda tt: 5.0 / 3.0
            elif tau_mid < d:
                k_of = lambda tt, n=n: -(20.0 / 3.0) * (tt - n * period) / d + 23.0 / 3.0
            else:
                k_of = lambda tt: 1.0
        while t < t_cut:
            delta = y[0] + e
            region = region_of(delta, y[1]) if region is None or n_seg == 0 else region
            # re-derive the region from the state after a restart at a cut (the deflection jumps with e)
            if not np.isclose(delta, 0.0, atol=1e-13) and not np.isclose(delta, -eta, atol=1e-13):
                region = region_of(delta, y[1])
            if region == "drive":
                F = lambda z: z + e
                events = [lambda tt, yy: yy[0] + e]
                events[0].direction = -1
                nxt = ["gap"]
            elif region == "back":
                F = lambda z: z + e + eta
                events = [lambda tt, yy: yy[0] + e + eta]
                events[0].direction = 1
                nxt = ["gap"]
            else:
                F = lambda z: 0.0
                ev_up = lambda tt, yy: yy[0] + e
                ev_up.direction = 1
                ev_dn = lambda tt, yy: yy[0] + e + eta
                ev_dn.direction = -1
                events = [ev_up, ev_dn]
                nxt = ["drive", "back"]
            for ev in events:
                ev.terminal = True

            def rhs(tt, yy, F=F):
                return [yy[1], forcing(tt) - 2.0 * zeta * yy[1] - k_of(tt) * F(yy[0])]

            sel = (t_eval >= t) & (t_eval <= t_cut)
            sol = solve_ivp(rhs, (t, t_cut), y, method="DOP853", rtol=rtol, atol=atol, events=events,
                            dense_output=True)
            t_stop = sol.t[-1]
            hit = [i for i, te in enumerate(sol.t_events) if te.size] if sol.status == 1 else []
            event = (float(sol.t_events[hit[0]][0]), hit[0]) if hit else None
            # scipy sees an event only as a sign change between two accepted steps: a grazing excursion (out of
            # the branch and back within one step; steps in the gap are long) is missed. Search the dense output.
            missed = _grazing_event(sol.sol, events, t, t_stop)
            if missed is not None and (event is None or missed[0] < event[0] - 1e-9):
                event = missed
                t_stop = missed[0]
            if sel.any():
                take = sel & (t_eval <= t_stop)
                if take.any():
                    out[take] = sol.sol(t_eval[take]).T
            if event is not None:
                t, i = event
                y = np.array(sol.y_events[i][0] if hit and t == float(sol.t_events[hit[0]][0]) else sol.sol(t),
                             float)
                region = nxt[i]
                crossings.append((t, region))
            else:
                t = t_cut
                y = sol.y[:, -1].copy()
            n_seg += 1
    return out, crossings



#: spacing (model time t*) of the dense-output scan for grazing excursions. A sampled local minimum of a boundary
#: distance below GRAZE_SLACK is refined on the dense output to ~1e-14. Why that finds every excursion: a dip of
#: depth d under curvature a = |g''| lasts 2 sqrt(2 d / a); if no sample falls inside it, the nearest samples lie
#: within GRAZE_SAMPLE of its minimum, where the distance is below a GRAZE_SAMPLE^2 / 2 = 5e-5 a < GRAZE_SLACK for
#: a < 20 (here |g''| = |f - 2 zeta w' - k w| is a few units), so the dip is refined and found.
GRAZE_SAMPLE = 0.01
GRAZE_SLACK = 1e-3


def _grazing_event(dense, events, t0, t1):
    """The first crossing on ``(t0, t1]`` on the dense output ``dense``: ``(time, event index)`` or None.

    scipy sees an event only as a sign change between two accepted steps, so an excursion out of the branch and
    back within one step (grazing; steps in the gap are long) is missed. With ``s = -direction * g`` (positive
    inside the branch) a crossing is a sample with ``s < 0``, or a sampled local minimum whose refined minimum is
    negative; the crossing time is the root of ``s`` before it (Brent on the dense output)."""
    from scipy.optimize import brentq, minimize_scalar

    if t1 - t0 <= 1e-12:
        return None
    n = max(int(math.ceil((t1 - t0) / GRAZE_SAMPLE)), 8)
    ts = np.linspace(t0, t1, n + 1)
    ys = dense(ts)
    best = None
    for k, ev in enumerate(events):
        sgn = -float(ev.direction)
        f = lambda tt, ev=ev, sgn=sgn: sgn * ev(tt, dense(tt))  # noqa: E731
        s = sgn * np.asarray(ev(ts, ys), dtype=float)
        neg = np.flatnonzero(s[1:] < 0)
        stop = int(neg[0]) + 1 if neg.size else n + 1  # first sample outside
        found = None
        mins = np.flatnonzero((s[1:-1] <= s[:-2]) & (s[1:-1] <= s[2:]) & (s[1:-1] < GRAZE_SLACK)) + 1
        for j in mins[mins < stop]:
            lo, hi = ts[j - 1], ts[j + 1]
            res = minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": 1e-14})
            if res.fun < 0 and f(lo) > 0:
                found = brentq(f, lo, res.x, xtol=1e-15)
                break
        if found is None and stop <= n:
            a, b = ts[stop - 1], ts[stop]
            found = brentq(f, a, b, xtol=1e-15) if f(a) > 0 else a
        if found is not None and found > t0 + 1e-12 and (best is None or found < best[0]):
            best = (found, k)
    return best
