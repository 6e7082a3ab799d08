"""Lyapunov exponents of the paper's Fig. 4 data without pitch deviations (Eq. 7), beside the paper's values,
and a map of the largest exponent over eta x zeta.

Paper: largest exponent 0.0097319731 at zeta = 1e-3 (from a time history); "negative values practically near
zero" at zeta = 1e-2. Writes results/lyapunov_paper.json and results/lyapunov_map.png.

Besides the single-trajectory estimates (whose block standard error does not see which attractor a run is on),
the exponent per attractor: basins over a grid of initial states and two initial phases (rj.basins), each
attractor's members continued with the tangent method (rj.attractor_lyapunov) on the exact affine engine (from the
member's state and from it shifted by 1e-9) and, as its peer on the same members, on diffrax at two tolerances,
reported as the mean with its spread over initial conditions and over the two runs; at zeta = 1e-2 also the stable period-1 orbit's
largest Floquet exponent (rj.periodic_orbit, the exact value on that attractor).
The engines section times ``rj.lyapunov_map`` with the diffrax tangent flow against the exact affine tangent
engine (``rj.lyapunov_affine``) on the map's grid in one run (two calls each: the first includes compilation),
and reports the exponents' agreement against the block spread; written to results/lyapunov_engines*.json.
Usage: ``python benchmarks/lyapunov_paper.py [--quick] [--part all|cases|attractors|map|engines]``.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import rattlejax as rj
from _common import RESULTS, save


#: a state on the stable period-1 orbit of zeta = 1e-2 at t = 0 (its Newton basin is ~1e-3 wide)
ORBIT_GUESS = [-16.72817494, 0.05576209]


def per_attractor(zeta: float, quick: bool) -> dict:
    """The largest exponent per attractor with its spreads over initial conditions and tolerance."""
    m = rj.GearRattle1DOF.paper_fig4(zeta=zeta, pitch_errors=False)
    n, transient, members, duration = (3, 10, 2, 5) if quick else (8, 100, 4, 100)
    t = time.perf_counter()
    b = rj.basins(m, np.linspace(-19.0, 2.0, n), np.linspace(-2.0, 2.0, n), phases=[0.0, 0.5], transient=transient,
                  window=6)
    t_basins = time.perf_counter() - t
    runs = {}
    for engine in ("affine", "diffrax"):  # the default engine and its peer, on the same members
        t = time.perf_counter()
        runs[engine] = (b.lyapunov(m, members=members, duration=duration, rtols=(1e-8, 1e-10), engine=engine),
                        time.perf_counter() - t)
    r, t_lyap = runs["affine"]
    out = {"grid": [n, n], "phases": [0.0, 0.5], "transient_excitation_periods": transient,
           "duration_excitation_periods": duration, "members_per_attractor": members, "basins_engine": b.engine,
           "basins_wall_s": t_basins, "lyapunov_engine": r.engine, "lyapunov_runs": list(r.runs),
           "lyapunov_wall_s": t_lyap, "diffrax_lyapunov_wall_s": runs["diffrax"][1],
           "diffrax_rtols": [1e-8, 1e-10], "attractors": []}

    def entry(res, k):
        return {"mean": float(res.mean[k]), "spread_members": float(res.spread_members[k]),
                "spread_runs": float(res.spread_tolerance[k]), "block_stderr": float(np.nanmean(res.block_stderr[k])),
                "exponents": np.asarray(res.exponents[k]).tolist()}

    for k, a in enumerate(b.attractors):
        d = runs["diffrax"][0]
        out["attractors"].append({"name": a.name, "fraction": a.fraction, "members": a.count, **entry(r, k),
                                  "diffrax": entry(d, k),
                                  "affine_minus_diffrax_max": float(np.nanmax(np.abs(r.exponents[k, :, 0]
                                                                                     - d.exponents[k, :, -1])))})
    if zeta == 1e-2:
        o = rj.periodic_orbit(m, 1.0, y0=ORBIT_GUESS, rtol=1e-10, atol=1e-10)
        out["period_1_orbit"] = {"converged": bool(o.converged), "multipliers_real": o.multipliers.real.tolist(),
                                 "largest_floquet_exponent": float(o.floquet_exponents.real.max()),
                                 "liouville_plus_2zeta": float(o.liouville + 2 * zeta)}
    print(zeta, b.summary())
    print("affine:", r.summary(), "\ndiffrax:", runs["diffrax"][0].summary())
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--part", choices=("all", "cases", "attractors", "map", "engines"), default="all")
    args = ap.parse_args()
    duration, transient = (20, 10) if args.quick else (200, 20)
    name = "lyapunov_paper" + ("_quick" if args.quick else "") + ("" if args.part == "all" else f"_{args.part}")
    report = {"paper": {"zeta=1e-3": 0.0097319731, "zeta=1e-2": "negative, practically near zero"}}
    if args.part in ("all", "attractors"):
        report["per_attractor"] = {str(z): per_attractor(z, args.quick) for z in (1e-3, 1e-2)}
    if args.part in ("all", "cases"):
        report["cases"] = single_runs(duration, transient)
    if args.part in ("all", "map"):
        report["map"] = lyapunov_map_section(args.quick)
    if args.part in ("all", "engines"):
        save("lyapunov_engines" + ("_quick" if args.quick else ""), engines_section(args.quick))
    if args.part != "engines":
        save(name, report)


def single_runs(duration, transient) -> dict:
    """One trajectory per case: the tangent method and the two-trajectory estimate."""
    cases = {}
    for zeta in (1e-3, 1e-2):
        m = rj.GearRattle1DOF.paper_fig4(zeta=zeta, pitch_errors=False)
        t = time.perf_counter()
        r = rj.lyapunov_spectrum(m, duration=duration, transient=transient, unit="excitation")
        wall = time.perf_counter() - t
        two = rj.largest_lyapunov_two_trajectory(m, duration=duration * float(m.excitation_period) / 4,
                                                 transient=transient * float(m.excitation_period))
        cases[str(zeta)] = {
            "exponents": np.asarray(r.exponents).tolist(),
            "stderr": np.asarray(r.stderr).tolist(),
            "sum": float(np.sum(r.exponents)),
            "minus_two_zeta": -2 * zeta,
            "two_trajectory_largest": two,
            "success": bool(r.success),
            "wall_s": wall,
            "duration_excitation_periods": duration,
            "transient_excitation_periods": transient,
        }
        print(zeta, cases[str(zeta)])
    return cases


def _map_grid(quick: bool):
    etas = np.array([2.0, 4.0, 8.0, 12.0, 16.6666, 24.0]) if not quick else np.array([4.0, 16.6666])
    zetas = np.array([1e-3, 2e-3, 5e-3, 1e-2, 2e-2, 5e-2]) if not quick else np.array([1e-3, 1e-2])
    d_map, tr_map = (20, 10) if not quick else (10, 5)
    return etas, zetas, d_map, tr_map


def engines_section(quick: bool) -> dict:
    """lyapunov_map by the diffrax tangent flow (default tolerances, and 1e-12) and by the affine tangent engine,
    same grid, same run: wall time of two calls each and the largest exponent's agreement."""
    etas, zetas, d_map, tr_map = _map_grid(quick)
    if not quick:  # the map's grid over a shorter horizon: diffrax alone takes minutes per call at full length
        d_map, tr_map = 5, 5
    base = rj.GearRattle1DOF.paper_fig4(pitch_errors=False)
    out = {"eta": etas.tolist(), "zeta": zetas.tolist(), "members": int(etas.size * zetas.size),
           "duration_excitation_periods": d_map, "transient_excitation_periods": tr_map, "k": 2,
           "load_before": os.getloadavg()[0], "engines": {}}
    runs = {"affine": rj.SolverSettings(engine="affine"), "diffrax": rj.SolverSettings(engine="diffrax")}
    if quick:
        runs["diffrax_1e-12"] = rj.SolverSettings(engine="diffrax", rtol=1e-12, atol=1e-12)
    res = {}
    for name, settings in runs.items():
        walls = []
        # two calls each: the first includes compilation (diffrax's second call took 8.3 s on the quiet 2-core
        # machine; under load it took minutes, when this ran diffrax once)
        for _ in range(2):
            t = time.perf_counter()
            res[name] = rj.lyapunov_map(base, eta=etas, zeta=zetas, duration=d_map, transient=tr_map, k=2,
                                        solver=settings)
            walls.append(time.perf_counter() - t)
        r = res[name]
        out["engines"][name] = {"engine": r.engine, "rtol": settings.rtol, "wall_first_s": walls[0],
                                "wall_second_s": walls[-1] if len(walls) > 1 else None,
                                "success": int(np.sum(r.success)),
                                "largest": np.asarray(r.exponents[..., 0]).tolist(),
                                "stderr": np.asarray(r.stderr[..., 0]).tolist(),
                                "max_abs_sum_plus_2zeta": float(np.max(np.abs(r.exponents.sum(-1) + 2 * zetas)))}
        print(name, {k: v for k, v in out["engines"][name].items() if k not in ("largest", "stderr")})
    a = np.asarray(res["affine"].exponents[..., 0])
    for name in [n for n in runs if n != "affine"]:
        d = np.abs(a - np.asarray(res[name].exponents[..., 0]))
        out[f"affine_vs_{name}"] = {"max_abs_diff": float(d.max()), "median_abs_diff": float(np.median(d)),
                                    "max_diff_over_stderr": float(np.max(d / np.asarray(res[name].stderr[..., 0])))}
    e = out["engines"]
    # diffrax's run without compilation: its second call (quick) or its first call (full, compilation included:
    # a lower bound of the ratio)
    out["speedup_vs_affine_second_call"] = {n: (e[n]["wall_second_s"] or e[n]["wall_first_s"])
                                            / e["affine"]["wall_second_s"] for n in e}
    out["speedup_vs_affine_first_call"] = {n: e[n]["wall_first_s"] / e["affine"]["wall_first_s"] for n in e}
    out["load_after"] = os.getloadavg()[0]
    print({k: v for k, v in out.items() if k.startswith(("affine_vs", "speedup"))})
    return out


def lyapunov_map_section(quick: bool) -> dict:
    """The largest exponent over eta x zeta (one lyapunov_map call, the default engine)."""
    etas, zetas, d_map, tr_map = _map_grid(quick)
    base = rj.GearRattle1DOF.paper_fig4(pitch_errors=False)
    t = time.perf_counter()
    res = rj.lyapunov_map(base, eta=etas, zeta=zetas, duration=d_map, transient=tr_map)
    wall = time.perf_counter() - t
    rj.plot_lyapunov_map(res, etas, zetas, path=RESULTS / ("lyapunov_map" + ("_quick" if quick else "") + ".png"))
    return {"eta": etas.tolist(), "zeta": zetas.tolist(), "largest": np.asarray(res.exponents[..., 0]).tolist(),
            "stderr": np.asarray(res.stderr[..., 0]).tolist(), "success": np.asarray(res.success).tolist(),
            "duration_excitation_periods": d_map, "transient_excitation_periods": tr_map, "wall_s": wall,
            "members": int(etas.size * zetas.size)}


if __name__ == "__main__":
    main()
