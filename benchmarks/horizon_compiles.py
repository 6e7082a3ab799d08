"""What a study pays when it changes its transient or its averaging window: ``run_ensemble`` on each ensemble
engine (the affine engine with shared and with per-member coefficients, the Eq. 3 driveline engine), first call
(compiles), the same call again, and calls with a doubled duration and a doubled transient, with the number of
jax traces each needed (``jax.monitoring``'s trace event; 0 means the compiled program was reused).

    python benchmarks/horizon_compiles.py [--tag TAG]

Run with an empty compilation cache (``RATTLEJAX_COMPILATION_CACHE=off``, the default here) so the first call
is a cold compile. Writes ``benchmarks/results/horizon_compiles[_TAG].json``.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("RATTLEJAX_COMPILATION_CACHE", "off")

import numpy as np  # noqa: E402
from jax import monitoring  # noqa: E402

import rattlejax as rj  # noqa: E402
from _common import save  # noqa: E402

_TRACES: list[str] = []  # the functions traced so far, in order


def _count(name, duration, **kwargs):
    if name == "/jax/core/compile/jaxpr_trace_duration":
        _TRACES.append(kwargs.get("fun_name", ""))


monitoring.register_event_duration_secs_listener(_count)


def cases():
    gear = rj.GearRattle1DOF.paper_fig4(pitch_errors=False)
    pitch = rj.PitchSampler("uniform", 0.5, 0.6, 50)
    d = rj.periodic_rattle_driveline()
    return {
        "affine, shared coefficients": (gear, dict(grid={"eta": list(np.linspace(2.0, 20.0, 8))}, realisations=8,
                                                   pitch=pitch, transient=1, duration=1)),
        # 16 zeta values of 4 members each: the per-member engine (each padded group would cost more)
        "affine, per-member zeta": (gear, dict(grid={"zeta": list(np.linspace(0.01, 0.05, 16))}, realisations=4,
                                               pitch=pitch, transient=1, duration=1)),
        "driveline": (d, dict(grid={"clutch.k1": list(np.linspace(6.0, 10.0, 16))}, transient=1, duration=1)),
    }


def timed_run(model, kw):
    before = len(_TRACES)
    t = time.perf_counter()
    ds = rj.run_ensemble(model, progress=False, **kw)
    return time.perf_counter() - t, len(_TRACES) - before, ds.attrs["engine"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--tag", default="")
    args = ap.parse_args()
    rows = []
    for name, (model, kw) in cases().items():
        calls = [("first call", kw), ("same call", kw), ("duration x2", dict(kw, duration=2 * kw["duration"])),
                 ("transient x2", dict(kw, transient=2 * kw["transient"]))]
        for label, k in calls:
            wall, traces, engine = timed_run(model, k)
            rows.append(dict(case=name, call=label, engine=engine, wall_s=wall, traces=traces))
            print(f"{name:28s} {label:13s} {engine:9s} {wall:7.2f} s  traces {traces}")
    save("horizon_compiles" + (f"_{args.tag}" if args.tag else ""), {"rows": rows})


if __name__ == "__main__":
    main()
