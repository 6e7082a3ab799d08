"""Throughput of ``rj.run_ensemble`` (statistics only) on the paper case: affine engine vs diffrax, same run.

Problem: the paper's Fig. 4 model (``GearRattle1DOF.paper_fig4()``: zeta = 1e-3, eta = 16.6666, uniform pitch
deviations |x_p| < 0.5, |x_w| < 0.6), ``run_ensemble`` with its defaults (transient 10 and duration 10
excitation periods, 32 samples per mesh cycle, statistics only), N pitch realisations. Figure of merit:
member-periods per second (members x (transient + duration) excitation periods / wall time), timed on a second
call after a first call that compiles (the compile time is reported apart). The diffrax path runs with the
library's default ``SolverSettings`` (tsit5, rtol = atol = 1e-8) and ``engine = "diffrax"``; the affine path with
``engine = "auto"`` (it must pick the affine engine: checked). Also reported: the largest difference of the
statistics of the members both ran (the paper case is chaotic at zeta = 1e-3: pointwise agreement is not
expected; the zeta = 0.05 check in ``tests/test_ensemble_engine.py`` is the accuracy test).

Usage: ``python benchmarks/ensemble_throughput.py [--n-affine 512] [--n-diffrax 32] [--tag NAME]``; XLA flags
from ``XLA_FLAGS`` are recorded. Writes ``results/ensemble_throughput[_TAG].json``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402

import rattlejax as rj  # noqa: E402
from _common import machine, save  # noqa: E402


def run(model, n, engine, transient, duration, chunk_size=None):
    gear = rj.default_gear_pair()
    sampler = rj.PitchSampler("uniform", 0.5, 0.6, gear.z2)
    kw = dict(realisations=n, pitch=sampler, transient=transient, duration=duration, progress=False,
              solver=rj.SolverSettings(engine=engine), chunk_size=chunk_size)
    t0 = time.perf_counter()
    rj.run_ensemble(model, **kw)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    ds = rj.run_ensemble(model, **kw)
    wall = time.perf_counter() - t0
    return ds, first, wall


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-affine", type=int, default=1024)
    ap.add_argument("--n-diffrax", type=int, default=32)
    ap.add_argument("--chunk", type=int, default=256, help="affine chunk size (the run of the JSON: 256)")
    ap.add_argument("--transient", type=float, default=10)
    ap.add_argument("--duration", type=float, default=10)
    ap.add_argument("--tag", default="")
    args = ap.parse_args(argv)
    model = rj.GearRattle1DOF.paper_fig4()
    periods = args.transient + args.duration
    out = dict(affine_chunk_size=args.chunk, machine=machine(), problem="run_ensemble, GearRattle1DOF.paper_fig4() (zeta = 1e-3, eta = 16.6666), "
               "uniform pitch 0.5/0.6, statistics only", transient=args.transient, duration=args.duration,
               xla_flags=os.environ.get("XLA_FLAGS", ""))
    res = {}
    for engine, n, chunk in (("diffrax", args.n_diffrax, None), ("auto", args.n_affine, args.chunk)):
        ds, first, wall = run(model, n, engine, args.transient, args.duration, chunk)
        rate = n * periods / wall
        res[engine] = ds
        out[ds.attrs["engine"]] = dict(members=n, wall_s=wall, first_call_s=first, compile_s=max(first - wall, 0.0),
                                       member_periods_per_s=rate, failed=int(ds.attrs["failed_members"]))
        print(f"{ds.attrs['engine']:8s} N = {n:5d}  {wall:8.2f} s  {rate:10.1f} member-periods/s  "
              f"(first call {first:.1f} s, failed {ds.attrs['failed_members']})", flush=True)
    assert res["auto"].attrs["engine"] == "affine", res["auto"].attrs["engine_reason"]
    out["speedup_affine_vs_diffrax"] = out["affine"]["member_periods_per_s"] / out["diffrax"]["member_periods_per_s"]
    k = min(args.n_affine, args.n_diffrax)
    a, d = res["auto"].isel(realisation=slice(0, k)), res["diffrax"].isel(realisation=slice(0, k))
    out["force_rms_max_abs_difference_chaotic"] = float(np.nanmax(np.abs(a.force_rms - d.force_rms)))
    print(f"speedup affine / diffrax: {out['speedup_affine_vs_diffrax']:.1f}x", flush=True)
    save("ensemble_throughput" + (f"_{args.tag}" if args.tag else ""), out)


if __name__ == "__main__":
    main()
