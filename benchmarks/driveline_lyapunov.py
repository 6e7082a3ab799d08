"""Lyapunov maps of the Eq. 3 driveline: the driveline engine's tangents vs the diffrax tangent flow, same run.

Problem: :func:`rattlejax.periodic_rattle_driveline` over a grid of ``n`` backlash values (0.08 to 0.16 mm) x
two clutch hysteresis values (0.05, 0.15 N m), ``rj.lyapunov_map`` from rest with a transient of 3 and a window of
``duration`` excitation periods (QR once per mesh period), ``k`` exponents, at rtol 1e-10: the driveline engine
(``engine = "auto"``; checked that it picks it) and the diffrax path (``engine = "diffrax"``, Dopri8, atol 1e-13).
Figure of merit: member-periods per second (members x (transient + duration) / wall time), timed on a second call
after a first that compiles (compile time reported apart). Accuracy: the largest difference of the exponents
between the two engines, against the largest block standard error (the finite-time spread the estimates carry).

Usage: ``python benchmarks/driveline_lyapunov.py [--n 4] [--duration 10] [--k 1] [--tag NAME]``; writes
``results/driveline_lyapunov[_TAG].json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402

import rattlejax as rj  # noqa: E402
from _common import save  # noqa: E402

TRANSIENT = 3


def timed_map(model, grid, solver, **kw):
    t0 = time.perf_counter()
    rj.lyapunov_map(model, grid=grid, solver=solver, **kw)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = rj.lyapunov_map(model, grid=grid, solver=solver, **kw)
    return res, first, time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=4, help="backlash values (x 2 hysteresis values)")
    ap.add_argument("--duration", type=float, default=10)
    ap.add_argument("--k", type=int, default=1)
    ap.add_argument("--tag", default="")
    a = ap.parse_args(argv)
    model = rj.periodic_rattle_driveline()
    grid = {"backlash": np.linspace(0.8e-4, 1.6e-4, a.n).tolist(), "clutch.hysteresis": [0.05, 0.15]}
    kw = dict(transient=TRANSIENT, duration=a.duration, k=a.k, rtol=1e-10)
    eng, eng_first, eng_wall = timed_map(model, grid, rj.SolverSettings(rtol=1e-10), **kw)
    assert eng.engine == "driveline", eng.engine
    dif, dif_first, dif_wall = timed_map(model, grid, rj.SolverSettings(engine="diffrax", method="dopri8", rtol=1e-10,
                                                                       atol=1e-13), **kw)
    members = 2 * a.n
    periods = members * (TRANSIENT + a.duration)
    ok = eng.success & dif.success
    out = {
        "problem": f"periodic_rattle_driveline, {members} members, transient {TRANSIENT} + window {a.duration} "
                   f"excitation periods, k = {a.k}, rtol 1e-10",
        "engine": {"first_call_s": eng_first, "wall_s": eng_wall, "member_periods_per_s": periods / eng_wall},
        "diffrax": {"first_call_s": dif_first, "wall_s": dif_wall, "member_periods_per_s": periods / dif_wall},
        "speedup": dif_wall / eng_wall,
        "max_exponent_difference": float(np.max(np.abs(eng.exponents - dif.exponents)[ok])),
        "max_block_stderr": float(np.max(eng.stderr[ok])),
        "largest_exponent_engine": eng.exponents[..., 0].tolist(),
        "largest_exponent_diffrax": dif.exponents[..., 0].tolist(),
        "all_succeeded": bool(np.all(ok)),
    }
    for key in ("engine", "diffrax"):
        print(f"{key:8s} first call {out[key]['first_call_s']:.1f} s, then {out[key]['wall_s']:.2f} s "
              f"({out[key]['member_periods_per_s']:.0f} member-periods/s)")
    print(f"speedup {out['speedup']:.2f}x; exponents differ by <= {out['max_exponent_difference']:.3g} / s "
          f"(block stderr up to {out['max_block_stderr']:.3g} / s)")
    save("driveline_lyapunov" + (f"_{a.tag}" if a.tag else ""), out)


if __name__ == "__main__":
    main()
