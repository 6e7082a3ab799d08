"""Throughput of ``rj.run_ensemble`` on the Eq. 3 driveline (statistics only): driveline engine vs diffrax, same run.

Problem: :func:`rattlejax.periodic_rattle_driveline` (double-sided rattle, periodic from about 20 excitation
periods after rest) over a grid of ``N`` backlash values from 0.08 to 0.16 mm, ``run_ensemble`` with its defaults
over a transient of 30 and a window of 10 excitation periods (480 mesh cycles; the window on the periodic orbit,
so that the statistics of different integrators can be compared), 32 samples per mesh cycle, statistics only,
and the library's default ``SolverSettings`` (rtol = atol = 1e-8): the diffrax path (tsit5, ``engine =
"diffrax"``), the same at rtol 1e-10, atol 1e-12 (about the engine's accuracy at its default), and the driveline
engine (``engine = "auto"``; checked that it picks it). Figure of merit:
member-periods per second (members x 40 excitation periods / wall time), timed on a second call after a first
call that compiles (the compile time is reported apart).

Accuracy: a tight diffrax run (Dopri8, rtol 1e-12) of every ``N / n_ref``-th member is the reference of all three: reported are the largest
relative error of ``force_rms`` and whether the impact counts agree. Members whose statistics a second reference at
rtol 1e-11 does not reproduce to 1e-6 (sensitive: the smallest backlash is chaotic here) are reported apart.

Usage: ``python benchmarks/driveline_ensemble.py [--n-engine 64] [--n-diffrax 64] [--n-ref 8] [--tag NAME]``; XLA flags from
``XLA_FLAGS`` are recorded. Writes ``results/driveline_ensemble[_TAG].json``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import jax  # noqa: E402
import numpy as np  # noqa: E402

import rattlejax as rj  # noqa: E402
from _common import machine, save  # noqa: E402

COUNTS = ("drive_impacts", "back_impacts", "drive_losses")


def run(model, values, solver, transient, duration, batch_width=None, repeat=True):
    kw = dict(grid={"backlash": values}, transient=transient, duration=duration, progress=False, solver=solver,
              batch_width=batch_width)
    t0 = time.perf_counter()
    ds = rj.run_ensemble(model, **kw)
    first = time.perf_counter() - t0
    if not repeat:
        return ds, first, first
    t0 = time.perf_counter()
    ds = rj.run_ensemble(model, **kw)
    return ds, first, time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-engine", type=int, default=64)
    ap.add_argument("--n-diffrax", type=int, default=64)
    ap.add_argument("--n-ref", type=int, default=8, help="members of the tight references (every N / n_ref-th)")
    ap.add_argument("--transient", type=float, default=30)
    ap.add_argument("--duration", type=float, default=10)
    ap.add_argument("--tag", default="")
    args = ap.parse_args(argv)
    if args.n_engine != args.n_diffrax or args.n_engine % args.n_ref:
        raise SystemExit("--n-engine must equal --n-diffrax and be a multiple of --n-ref")
    model = rj.periodic_rattle_driveline()
    values = np.linspace(0.8e-4, 1.6e-4, args.n_engine)
    shared = values[:: args.n_engine // args.n_ref]
    periods = args.transient + args.duration
    out = dict(machine=machine(), problem="run_ensemble, periodic_rattle_driveline() over backlash 0.08-0.16 mm, "
               "statistics only, default SolverSettings (rtol = atol = 1e-8)", transient=args.transient,
               duration=args.duration, xla_flags=os.environ.get("XLA_FLAGS", ""))
    res = {}
    # the diffrax members in groups that fill every device without padding (run_ensemble pads a chunk to whole
    # groups of batch_width per device, and padding members would be timed as work)
    width = max(1, min(32, args.n_diffrax // jax.local_device_count()))
    matched = rj.SolverSettings(engine="diffrax", rtol=1e-10, atol=1e-12)
    for name, vals, solver, bw in (("diffrax", values[: args.n_diffrax], rj.SolverSettings(engine="diffrax"), width),
                                   ("diffrax_1e-10", values[: args.n_diffrax], matched, width),
                                   ("driveline", values, rj.SolverSettings(), None)):
        ds, first, wall = run(model, vals, solver, args.transient, args.duration, batch_width=bw)
        if name == "driveline":
            assert ds.attrs["engine"] == "driveline", ds.attrs["engine_reason"]
        rate = vals.size * periods / wall
        res[name] = ds
        out[name] = dict(members=int(vals.size), wall_s=wall, first_call_s=first, compile_s=max(first - wall, 0.0),
                         member_periods_per_s=rate, failed=int(ds.attrs["failed_members"]),
                         solver=str(solver))
        print(f"{name:13s} N = {vals.size:5d}  {wall:8.2f} s  {rate:10.2f} member-periods/s  "
              f"(first call {first:.1f} s, failed {ds.attrs['failed_members']})", flush=True)
    for peer in ("diffrax", "diffrax_1e-10"):
        out[f"speedup_driveline_vs_{peer}"] = (out["driveline"]["member_periods_per_s"]
                                               / out[peer]["member_periods_per_s"])
        print(f"speed-up driveline engine / {peer}: {out[f'speedup_driveline_vs_{peer}']:.2f}x", flush=True)
    tight = rj.SolverSettings(method="dopri8", rtol=1e-12, atol=1e-15, engine="diffrax")
    ref_width = max(1, args.n_ref // jax.local_device_count())
    ref, _, wall = run(model, shared, tight, args.transient, args.duration, batch_width=ref_width, repeat=False)
    # members whose statistics a tenfold looser reference does not reproduce (sensitive, chaotic) are reported
    # apart: no integrator's statistics of them are comparable pointwise
    check, _, _ = run(model, shared, tight.replace(rtol=1e-11, atol=1e-14), args.transient, args.duration,
                      batch_width=ref_width, repeat=False)
    rms = ref.force_rms.values
    sensitive = (np.abs(check.force_rms.values / rms - 1) > 1e-6) | np.any(
        [check[k].values != ref[k].values for k in COUNTS], axis=0)
    out["sensitive_members"] = dict(backlash=shared[sensitive].tolist(),
                                    force_rms_rel_difference_of_the_references=np.abs(
                                        check.force_rms.values / rms - 1)[sensitive].tolist())
    print(f"sensitive members (the two references differ): backlash {shared[sensitive].tolist()}", flush=True)
    every = slice(None, None, args.n_engine // args.n_ref)
    keep = ~sensitive
    acc = {}
    for name in ("driveline", "diffrax", "diffrax_1e-10"):
        ds = res[name].isel(backlash=every)
        rel = np.abs(ds.force_rms.values / rms - 1)
        acc[name] = dict(force_rms_max_rel_error=float(rel[keep].max()),
                         force_rms_rel_error_sensitive=rel[sensitive].tolist(),
                         counts_equal=bool(all(np.array_equal(ds[k].values[keep], ref[k].values[keep])
                                               for k in COUNTS)))
        print(f"{name:13s} vs Dopri8 rtol 1e-12 (other members): force_rms max rel error "
              f"{acc[name]['force_rms_max_rel_error']:.2e}, impact counts equal: {acc[name]['counts_equal']}; "
              f"sensitive members {np.round(rel[sensitive], 4).tolist()}", flush=True)
    out["accuracy"] = acc
    out["reference_wall_s"] = wall
    # the physics the numbers name: impacts on both flanks in the averaging window
    out["regime"] = dict(drive_impacts_min=float(ref.drive_impacts.min()), back_impacts_min=float(ref.back_impacts.min()),
                         fraction_gap_mean=float(ref.fraction_gap.mean()))
    print(f"regime (reference): drive impacts >= {out['regime']['drive_impacts_min']:.0f}, back impacts >= "
          f"{out['regime']['back_impacts_min']:.0f} per member in the window, "
          f"{100 * out['regime']['fraction_gap_mean']:.1f} % of samples in the gap", flush=True)
    save("driveline_ensemble" + (f"_{args.tag}" if args.tag else ""), out)


if __name__ == "__main__":
    main()
