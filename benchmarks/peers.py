"""Work-precision against the peers a user would pick: N Eq. 7 members over one excitation period.

Problem: the paper's Fig. 4 data (eta = 16.6666, B1 = 0.25932, B2 = B1/4, Eq. 8 stiffness, z1 = 24) in the
periodic-regime variant zeta = 0.05 (where a pointwise error is meaningful: at zeta = 1e-3 the response from rest
amplifies any error ~1e3-fold within one period), each member with its own uniform pitch deviations
(|x_p| < 0.5, |x_w| < 0.6, realisation r of seed 0). Error: max over a subset of members of
``max |y(T) - y_ref(T)| / max(|y_ref|, 1)`` against the event-located scipy DOP853 reference at 1e-12
(``tests/reference.py``). Methods, each at several accuracy settings:

- rattlejax ``affine`` (``rj.solve_affine``: exact per-branch affine step maps shared by all members, the
  members that cross compacted and resolved exactly), steps per mesh period (exact at every setting: the
  setting trades main-path work against buffered members); with ``--all-members`` its error and numba's are
  taken over *every* member against the reference;
- rattlejax ``event-rk`` (``solve_event_rk``: fused fixed grid, event-located crossings), steps per mesh period;
- rattlejax vmapped diffrax Tsit5 (adaptive) and Kvaerno5 (implicit), tolerances;
- numba adaptive Dormand-Prince with ``prange`` over members (``_numba_peer.py``), tolerances;
- scipy ``solve_ivp`` LSODA, DOP853, BDF, Radau in a Python loop, tolerances (timed on a few members, scaled).

Writes ``results/peers.json`` (with ``speedup_vs_numba`` and ``speedup_vs_scipy_lsoda``: time at matched
error 1e-6, interpolated in log-log between measured points) and ``results/work_precision.png``.
Usage: ``python benchmarks/peers.py [--quick] [--n 1000] [--methods affine,numba] [--all-members] [--repeats 5]
[--horizon 1] [--affine-settings 24,48] [--numba-tolerances 1e-10,1e-11] [--tag NAME] [--replot TAG]``; XLA settings are read
from ``XLA_FLAGS`` and recorded in the JSON, with the load average.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests"))

import jax  # noqa: E402
import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import rattlejax as rj  # noqa: E402
from _common import machine, save, timed  # noqa: E402
from rattlejax import realisation_key, solve_event_rk, with_pitch  # noqa: E402
from rattlejax._solver.event_rk import steps_for  # noqa: E402
from rattlejax import solve_affine  # noqa: E402
from rattlejax import SolveConfig, solve_traced  # noqa: E402

TARGET = 1e-6
#: the numba peer's tolerances (rtol = atol): wide enough that its worst error over all members brackets TARGET
NUMBA_TOLERANCES = [1e-8, 1e-9, 1e-10, 1e-11, 1e-12]
#: the affine engine's steps per mesh period (exact at each: the setting only moves work between the main path
#: and the crossing buffer)
AFFINE_SETTINGS = [24, 32, 48, 64]


class Members:
    """The benchmark's members as arrays (indexable like a list of models): building 10^5 models one by one, and
    stacking them, took longer than the runs. Member ``r`` has the pitch deviations of realisation ``r`` of seed 0
    (the same draws as ``PitchDeviations.uniform`` one member at a time)."""

    def __init__(self, base, pinion, wheel):
        self.base, self.pinion, self.wheel = base, np.asarray(pinion), np.asarray(wheel)

    def __len__(self):
        return self.pinion.shape[0]

    def __getitem__(self, i):
        if isinstance(i, slice):
            return Members(self.base, self.pinion[i], self.wheel[i])
        return with_pitch(self.base, rj.PitchDeviations(jnp.asarray(self.pinion[i]), jnp.asarray(self.wheel[i])))

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    @property
    def zeta(self):
        return np.full(len(self), float(self.base.zeta))

    @property
    def eta(self):
        return np.full(len(self), float(self.base.eta))

    def stacked(self):
        """The members as one stacked model (leading axis N)."""
        n = len(self)
        arrays = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + jnp.shape(x)) if eqx.is_array(x) else x,
                                        self.base)
        return with_pitch(arrays, rj.PitchDeviations(jnp.asarray(self.pinion), jnp.asarray(self.wheel)))


def members(n: int, zeta: float):
    base = rj.GearRattle1DOF.paper_fig4(zeta=zeta, pitch_errors=False)
    gear = rj.default_gear_pair()
    draw = jax.jit(jax.vmap(lambda r: rj.PitchDeviations.uniform(realisation_key(0, r), gear.z1, gear.z2, 0.5, 0.6)))
    pd = draw(jnp.arange(n))
    return base, Members(base, pd.pinion, pd.wheel)


REFERENCE_TIMEOUT_S = 60
#: 2: the reference finds grazing excursions on its dense output (v1 missed ~1 % of members' grazing pairs, up to
#: 8e-6 off at this problem)
REFERENCE_VERSION = 2


def _reference_one(kw):
    """One member's reference; NaN if it takes longer than ``REFERENCE_TIMEOUT_S`` (the event-located reference
    can stall at a grazing contact: scipy's event at the start of a restart segment)."""
    import signal

    from reference import reference_solution

    def stop(*_):
        raise TimeoutError

    old = signal.signal(signal.SIGALRM, stop)
    signal.alarm(REFERENCE_TIMEOUT_S)
    try:
        y, _ = reference_solution(**kw)
        return y[-1]
    except TimeoutError:
        return np.full(2, np.nan)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def references(ms, t_end, processes: int = 1, cache: Path | None = None):
    """Event-located reference final states ``(len(ms), 2)``; with ``processes > 1`` in a process pool, and kept
    in ``cache`` (an ``.npz`` keyed by the members' data) when given, since 1000 members take ~10 CPU minutes."""
    kws = [dict(zeta=float(m.zeta), eta=float(m.eta), nu=float(m.nu), z1=m.z1, amplitudes=np.asarray(m.amplitudes),
                eps=float(m.stiffness.eps_alpha), pinion=np.asarray(m.pitch.pinion), wheel=np.asarray(m.pitch.wheel),
                t_end=t_end, t_eval=np.array([t_end])) for m in ms]
    key = None
    if cache is not None:
        import hashlib

        h = hashlib.sha256()
        h.update(f"reference v{REFERENCE_VERSION}".encode())  # a fixed reference invalidates the cached one
        for kw in kws:
            for v in kw.values():
                h.update(np.asarray(v, dtype=float).tobytes())
        key = h.hexdigest()[:16]
        path = cache / f"peers_reference_{len(ms)}_{key}.npz"
        if path.exists():
            return np.load(path)["ys"]
    if processes > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(processes) as pool:
            out = np.array(pool.map(_reference_one, kws, chunksize=1))
    else:
        out = np.array([_reference_one(kw) for kw in kws])
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)
        np.savez(path, ys=out)
    return out


def error_of(ys, ref):
    """Worst relative final-state error over the members whose reference finished (NaN rows skipped)."""
    ok = np.all(np.isfinite(ref), axis=-1)
    return float(np.max(np.abs(ys[ok] - ref[ok]) / np.maximum(np.abs(ref[ok]), 1.0)))


def run_event_rk(batch, n_sub, settings, horizon=1.0):
    rows = []
    for spm in settings:
        fn = lambda: jax.block_until_ready(solve_event_rk(batch, horizon, steps_per_mesh=spm)[0])  # noqa: E731
        first, best, ys = timed(fn, repeats=2)
        rows.append(dict(setting=spm, wall_s=best, compile_s=first - best, ys=np.asarray(ys)[:n_sub]))
    return rows


def run_affine(batch, settings, repeats, horizon=1.0):
    """``rj.solve_affine`` (exact branch maps, compacted exact crossings) at several steps per mesh period; all
    members' final states kept (its error is checked over every member). Wall time: best and median of
    ``repeats`` calls after the first (which includes compilation and building the tables)."""
    rows = []
    for spm in settings:
        def fn():
            r = solve_affine(batch, horizon, steps_per_mesh=spm)
            jax.block_until_ready(r.ys)
            return r

        t = time.perf_counter()
        r = fn()
        first = time.perf_counter() - t
        walls = []
        for _ in range(repeats):
            t = time.perf_counter()
            r = fn()
            walls.append(time.perf_counter() - t)
        code = np.asarray(r.code)
        n = code.size
        rows.append(dict(setting=spm, wall_s=min(walls), wall_median_s=float(np.median(walls)),
                         compile_s=first - float(np.median(walls)), ys=np.asarray(r.ys), steps=r.steps,
                         buffered_fraction=int(r.buffered) / (n * r.steps), passes_max=int(r.passes_max),
                         failed_members=int(np.sum(code != 0)), crossings_mean=float(np.mean(r.crossings)),
                         multi_crossing_steps=int(np.sum(r.multi_crossing_steps)), grazing=int(np.sum(r.grazing))))
    return rows


def run_diffrax(batch, n_sub, settings, solver, t_end, n_cycles):
    cfg = SolveConfig(solver=solver, n_cycles=n_cycles, save_final=True, max_steps=10_000_000)

    @jax.jit
    def go(b, tol):
        sol = jax.vmap(lambda m: solve_traced(m, m.rest_state(), 0.0, t_end, tol, tol, None, None, cfg))(b)
        return sol.ys[:, -1], sol.num_steps

    rows = []
    for tol in settings:
        first, best, (ys, steps) = timed(go, batch, jnp.asarray(tol), repeats=2)
        rows.append(dict(setting=tol, wall_s=best, compile_s=first - best, ys=np.asarray(ys)[:n_sub],
                         max_steps_member=int(np.max(steps)), mean_steps=float(np.mean(steps))))
    return rows


def run_numba(ms, n_sub, settings, t_end, repeats=2):
    from _numba_peer import breakpoints, solve_members

    base = ms[0]
    period, eps = float(base.mesh_period), float(base.stiffness.eps_alpha)
    br = breakpoints(period, eps, t_end)
    zeta, eta, pin, whl = ms.zeta, ms.eta, ms.pinion, ms.wheel
    amps, w1 = np.asarray(base.amplitudes), float(base.excitation_frequency)
    t = time.perf_counter()
    solve_members(br, zeta[:2], eta[:2], pin[:2], whl[:2], eps, period, amps, w1, 1e-6, 1e-6)
    compile_s = time.perf_counter() - t
    rows = []
    for tol in settings:
        walls = []
        for _ in range(repeats):
            t = time.perf_counter()
            ys, steps = solve_members(br, zeta, eta, pin, whl, eps, period, amps, w1, tol, tol)
            walls.append(time.perf_counter() - t)
        rows.append(dict(setting=tol, wall_s=min(walls), wall_median_s=float(np.median(walls)), compile_s=compile_s,
                         ys=ys, mean_steps=float(steps.mean())))
    return rows


def run_scipy(ms, n_sub, settings, method, t_end, n_total):
    """A plain Python right-hand side (the numba peer's, uncompiled: what a scipy user writes), one
    ``solve_ivp`` call per member over the whole span."""
    from scipy.integrate import solve_ivp

    from _numba_peer import _accel

    accel = _accel.py_func
    rows = []
    for tol in settings:
        ys, t = [], time.perf_counter()
        for m in ms[:n_sub]:
            period, eps = float(m.mesh_period), float(m.stiffness.eps_alpha)
            amps, w1 = np.asarray(m.amplitudes), float(m.excitation_frequency)
            zeta, eta = float(m.zeta), float(m.eta)
            xp, xw = np.asarray(m.pitch.pinion), np.asarray(m.pitch.wheel)

            def fun(tt, y):
                c = int(tt // period)
                e = xp[c % xp.size] - xw[c % xw.size]
                return [y[1], accel(tt, y[0], y[1], zeta, eta, e, eps, period, amps, w1)]

            sol = solve_ivp(fun, (0.0, t_end), [0.0, 0.0], method=method, rtol=tol, atol=tol)
            ys.append(sol.y[:, -1])
        per = (time.perf_counter() - t) / n_sub
        rows.append(dict(setting=tol, wall_s=per * n_total, per_member_s=per, ys=np.array(ys), scaled_from=n_sub))
    return rows


def interleaved_ratio(batch, ms, wp, t_end, repeats, horizon=1.0):
    """The headline ratio measured robustly on a shared, noisy machine: the fastest affine setting and the two
    numba tolerances that bracket the target error, called alternately ``repeats`` times; numba's time at the
    target is interpolated (log-log) between the medians. Returns the medians and the ratio."""
    from _numba_peer import breakpoints, solve_members

    spm = min(wp["rattlejax affine"], key=lambda r: r["wall_s"])["setting"]
    rows = sorted(wp["numba dopri5 prange"], key=lambda r: r["error"])
    lo = max((r for r in rows if r["error"] <= TARGET), key=lambda r: r["error"], default=None)
    hi = min((r for r in rows if r["error"] > TARGET), key=lambda r: r["error"], default=None)
    pair = [r for r in (lo, hi) if r is not None]
    base = ms[0]
    period, eps = float(base.mesh_period), float(base.stiffness.eps_alpha)
    br = breakpoints(period, eps, t_end)
    zeta, eta, pin, whl = ms.zeta, ms.eta, ms.pinion, ms.wheel
    amps, w1 = np.asarray(base.amplitudes), float(base.excitation_frequency)
    t_aff, t_num = [], [[] for _ in pair]
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(solve_affine(batch, horizon, steps_per_mesh=spm).ys)
        t_aff.append(time.perf_counter() - t)
        for k, r in enumerate(pair):
            t = time.perf_counter()
            solve_members(br, zeta, eta, pin, whl, eps, period, amps, w1, r["setting"], r["setting"])
            t_num[k].append(time.perf_counter() - t)
    med = [float(np.median(x)) for x in t_num]
    numba_at = matched_time([dict(error=r["error"], wall_s=m) for r, m in zip(pair, med)])
    a = float(np.median(t_aff))
    return dict(affine_steps_per_mesh=spm, affine_median_s=a, numba_settings=[r["setting"] for r in pair],
                numba_median_s=med, numba_at_target_s=numba_at, ratio=None if numba_at is None else numba_at / a)


def matched_time(rows, target=TARGET):
    """Wall time at achieved error ``target`` by log-log interpolation between bracketing points (None if the
    method never reached it)."""
    pts = sorted((r["error"], r["wall_s"]) for r in rows if np.isfinite(r["error"]) and r["error"] > 0)
    for (e1, t1), (e2, t2) in zip(pts, pts[1:]):
        if e1 <= target <= e2:
            w = (math.log(target) - math.log(e1)) / (math.log(e2) - math.log(e1))
            return math.exp(math.log(t1) + w * (math.log(t2) - math.log(t1)))
    below = [t for e, t in pts if e <= target]
    return min(below) if below else None


METHODS = ("affine", "event-rk", "tsit5", "numba", "kvaerno5", "scipy")


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="CI smoke size")
    ap.add_argument("--n", type=int, default=None)
    ap.add_argument("--methods", default=",".join(METHODS), help=f"comma-separated subset of {METHODS}")
    ap.add_argument("--all-members", action="store_true",
                    help="reference for every member (cached in ~/.cache/rattlejax; ~10 CPU minutes for 1000)")
    ap.add_argument("--ref-members", type=int, default=None, help="with --all-members: only the first N members")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats of the affine engine and numba")
    ap.add_argument("--horizon", type=float, default=1.0, help="excitation periods from rest (default 1)")
    ap.add_argument("--affine-settings", default=None, help="comma-separated steps per mesh period of the affine engine")
    ap.add_argument("--numba-tolerances", default=None, help="comma-separated tolerances of the numba peer")
    ap.add_argument("--no-interleave", action="store_true", help="skip the interleaved ratio (long runs)")
    ap.add_argument("--tag", default=None, help="results file peers_<tag>.json (default: peers / peers_quick)")
    ap.add_argument("--replot", default=None, help="only redraw the figure of results/peers_<REPLOT>.json")
    args = ap.parse_args(argv)
    if args.replot:
        import json

        name = f"peers_{args.replot}"
        print("wrote", plot(json.loads((HERE / "results" / f"{name}.json").read_text()), name))
        return
    chosen = set(args.methods.split(","))
    if chosen - set(METHODS):
        ap.error(f"unknown methods {sorted(chosen - set(METHODS))}; choose from {METHODS}")
    n = args.n or (40 if args.quick else 1000)
    n_sub = 4 if args.quick else 16
    zeta = 0.05
    base, ms = members(n, zeta)
    t_end = float(base.excitation_period) * args.horizon
    n_cycles = int(math.ceil(t_end / float(base.mesh_period))) + 2
    batch = ms.stacked()
    t = time.perf_counter()
    n_ref = (args.ref_members or n) if args.all_members else n_sub
    ref = references(ms[:n_ref], t_end, processes=(os.cpu_count() or 1) if args.all_members else 1,
                     cache=Path.home() / ".cache" / "rattlejax" if args.all_members else None)
    ref_s = time.perf_counter() - t
    q = args.quick
    methods = {}
    # the affine engine and numba first and interleaved with nothing else: the ratio of these two is the headline
    if "affine" in chosen:
        spms = [int(x) for x in args.affine_settings.split(",")] if args.affine_settings else (
            [24, 48] if q else AFFINE_SETTINGS)
        methods["rattlejax affine"] = run_affine(batch, spms, args.repeats, args.horizon)
    if "numba" in chosen:
        tols = [float(x) for x in args.numba_tolerances.split(",")] if args.numba_tolerances else (
            [1e-8] if q else NUMBA_TOLERANCES)
        # down to 1e-12: over all members numba's worst error first drops below the 1e-6 target between 1e-10
        # (1.5e-6) and 1e-11 (1.6e-7), so the matched time is an interpolation, not an extrapolation
        methods["numba dopri5 prange"] = run_numba(ms, n_sub, tols, t_end,
                                                   repeats=args.repeats)
    if "event-rk" in chosen:
        methods["rattlejax event-rk"] = run_event_rk(batch, n_sub, [96, 160] if q else [128, 192, 256, 384, 512],
                                                     args.horizon)
    if "tsit5" in chosen:
        methods["rattlejax diffrax tsit5 (vmap)"] = run_diffrax(batch, n_sub, [1e-8] if q else [1e-7, 1e-8, 1e-9, 1e-10],
                                                                "tsit5", t_end, n_cycles)
    if "kvaerno5" in chosen:
        nk = min(n, 100)
        kv = run_diffrax(ms[:nk].stacked(), n_sub, [1e-8] if q else [1e-8, 1e-10], "kvaerno5", t_end, n_cycles)
        for r in kv:
            r["wall_s"] *= n / nk
            r["scaled_from"] = nk
        methods["rattlejax diffrax kvaerno5 (vmap)"] = kv
    if "scipy" in chosen:
        n_scipy = 2 if q else 6
        for method in ("LSODA", "DOP853", "BDF", "Radau"):
            tols = [1e-8] if q else ([1e-7, 1e-9, 1e-11] if method in ("LSODA", "DOP853") else [1e-7, 1e-9])
            methods[f"scipy {method} loop"] = run_scipy(ms, n_scipy, tols, method, t_end, n)
    wp = {}
    for name, rows in methods.items():
        k = min(len(r["ys"]) for r in rows)
        for r in rows:
            ys = r.pop("ys")
            r["error"] = error_of(ys[:min(k, n_sub)], ref[:min(k, n_sub)])
            if args.all_members and len(ys) == n:
                # the error over every member with a reference: this is the one compared with the target
                r["error_subset"], r["error"] = r["error"], error_of(ys[:n_ref], ref)
        wp[name] = rows
        print(f"{name:36s} " + "  ".join(f"[{r['setting']:g}: err {r['error']:.1e}, {r['wall_s']:.3g} s]" for r in rows))
    matched = {name: matched_time(rows) for name, rows in wp.items()}
    ours = matched.get("rattlejax event-rk")
    best_ours = min((v for k, v in matched.items() if k.startswith("rattlejax") and v is not None), default=None)
    speed = lambda peer: None if matched.get(peer) is None or best_ours is None else matched[peer] / best_ours  # noqa: E731
    affine = matched.get("rattlejax affine")
    numba_t = matched.get("numba dopri5 prange")
    interleaved = None
    if affine is not None and numba_t is not None and not args.no_interleave:
        interleaved = interleaved_ratio(batch, ms, wp, t_end, args.repeats, args.horizon)
        print("interleaved:", interleaved)
    payload = {
        "problem": f"Eq. 7 paper data, zeta = {zeta}, uniform pitch deviations, {args.horizon:g} excitation "
                   f"period(s) from rest", "horizon_excitation_periods": args.horizon, "load_average": os.getloadavg(),
        "n_members": n, "error_subset": n_sub, "reference": "scipy DOP853 1e-12 event-located (tests/reference.py)",
        "reference_s": ref_s, "target_error": TARGET, "work_precision": wp, "time_at_target_s": matched,
        "event_rk_steps": {str(r["setting"]): steps_for(base, 1.0, r["setting"]) for r in wp.get("rattlejax event-rk", [])},
        "speedup_vs_numba": speed("numba dopri5 prange"),
        "speedup_vs_scipy_lsoda": speed("scipy LSODA loop"),
        "speedup_event_rk_vs_diffrax_tsit5": None if ours is None or matched.get("rattlejax diffrax tsit5 (vmap)") is None
        else matched["rattlejax diffrax tsit5 (vmap)"] / ours,
        "speedup_affine_vs_numba": None if affine is None or numba_t is None else numba_t / affine,
        "interleaved": interleaved,
        "error_over_all_members": bool(args.all_members), "members_with_reference": int(np.sum(np.all(np.isfinite(ref), axis=-1))), "methods": sorted(chosen), "repeats": args.repeats,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "quick": q,
    }
    print({k: payload[k] for k in ("time_at_target_s", "speedup_vs_numba", "speedup_vs_scipy_lsoda",
                                   "speedup_affine_vs_numba")})
    name = f"peers_{args.tag}" if args.tag else ("peers_quick" if q else "peers")
    save(name, payload)
    plot(payload, name)


def plot(payload: dict, name: str) -> Path:
    """The work-precision figure of a ``peers.py`` result (``results/<name>_work_precision.png``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5.5), constrained_layout=True)
    for k, rows in payload["work_precision"].items():
        ax.loglog([max(r["error"], 1e-13) for r in rows], [r["wall_s"] for r in rows], "o-", label=k)
    ax.axvline(TARGET, color="k", ls=":", lw=0.8)
    over = "all members with a reference" if payload.get("error_over_all_members") else "a member subset"
    flags = payload.get("xla_flags") or "no XLA flags"
    ax.set(xlabel=f"achieved error (max relative, final state, over {over})",
           ylabel=f"wall time for N = {payload['n_members']} [s]")
    ax.set_title(f"work-precision, {payload.get('machine', machine())['cpu_count']}-core CPU\n{payload['problem']}\n{flags}",
                 fontsize=9)
    ax.legend(fontsize=7)
    out = HERE / "results" / f"{name}_work_precision.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out

if __name__ == "__main__":
    main()
