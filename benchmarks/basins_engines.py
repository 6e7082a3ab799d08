"""Basins of attraction (``rj.basins``) on the exact affine engine against the diffrax path, same run: wall time
and what each finds.

Problem: the paper's zeta = 1e-2 case (Eq. 7, no pitch deviations), where a stable period-12 orbit coexists with
long chaotic transients: a grid of initial (z, z') over z in [-19, 2] and z' in [-2, 2] at phase 0, 100
excitation periods of transient, a window of 6 (the built-in ``zeta1e-2_basins`` study's settings, with its
y grid thinned by ``--y-every``). Every member is integrated and classified by period (the orbit: 12 mesh periods)
and impact class.

Each member's trajectory is chaotic before it is captured by the orbit (or not), so no two integrators follow the
same trajectory past a few tens of mesh periods, and the members are not compared one by one: what is compared is
the number of members on the orbit at the end, a property of the flow that an integrator must not bias. Runs:
the affine engine (exact to rounding; also from initial states shifted by ``--shifts``, other typical
trajectories), diffrax at the basins' default (tsit5, rtol = atol = 1e-8), and diffrax Dopri8 at rtol = atol =
1e-10 (``--tight``, the accuracy reference). The first affine call includes its compilation (about 2 s);
diffrax compiles in its first chunk too. Writes ``results/basins_engines[_TAG].json``.

Usage: ``python benchmarks/basins_engines.py [--nx 16] [--ny 16] [--y-every 2] [--no-tight] [--tag NAME]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import rattlejax as rj  # noqa: E402
from rattlejax._dynamics import basins as basins_module  # noqa: E402
from _common import save  # noqa: E402


def run(m, xs, ys, **kw) -> dict:
    t = time.perf_counter()
    b = rj.basins(m, xs, ys, transient=100, window=6, **kw)
    wall = time.perf_counter() - t
    on_orbit = int(np.sum((b.period == 12) & (b.impact_class == 2)))
    out = {"engine": b.engine, "wall_s": wall, "load_after": os.getloadavg()[0], "members": int(b.period.size),
           "on_orbit": on_orbit,
           "fraction_on_orbit": on_orbit / b.period.size, "failed": int(np.sum(~b.success)),
           "attractors": [{"name": a.name, "fraction": a.fraction} for a in b.attractors]}
    print(f"{b.engine:8s} {kw}: {wall:7.1f} s, {on_orbit} of {b.period.size} members on the period-12 orbit",
          flush=True)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--nx", type=int, default=16)
    ap.add_argument("--ny", type=int, default=16)
    ap.add_argument("--y-every", type=int, default=2)
    ap.add_argument("--shifts", type=float, nargs="*", default=[1e-9, 1e-6])
    ap.add_argument("--no-tight", action="store_true")
    ap.add_argument("--tag", default="")
    args = ap.parse_args()
    m = rj.GearRattle1DOF.paper_fig4(zeta=1e-2, pitch_errors=False)
    xs, ys = np.linspace(-19.0, 2.0, args.nx), np.linspace(-2.0, 2.0, args.ny)[:: args.y_every]
    runs = {"affine": run(m, xs, ys, engine="affine")}
    runs["affine_second_call"] = run(m, xs, ys, engine="affine")
    for s in args.shifts:
        runs[f"affine_shift_{s:g}"] = run(m, xs + s, ys, engine="affine")
    runs["diffrax_tsit5_1e-8"] = run(m, xs, ys, engine="diffrax", rtol=1e-8, atol=1e-8)
    if not args.no_tight:
        default = basins_module.DEFAULT_SOLVER
        basins_module.DEFAULT_SOLVER = "dopri8"  # the diffrax path's method (basins takes tolerances only)
        try:
            runs["diffrax_dopri8_1e-10"] = run(m, xs, ys, engine="diffrax", rtol=1e-10, atol=1e-10)
        finally:
            basins_module.DEFAULT_SOLVER = default
    ratio = runs["diffrax_tsit5_1e-8"]["wall_s"] / runs["affine"]["wall_s"]
    print(f"affine engine (first call, with compile) {ratio:.0f}x the diffrax path at its default tolerance")
    save("basins_engines" + (f"_{args.tag}" if args.tag else ""),
         {"problem": {"model": "GearRattle1DOF.paper_fig4(zeta=1e-2, pitch_errors=False)", "x": xs.tolist(),
                      "y": ys.tolist(), "phase": 0.0, "transient_excitation_periods": 100,
                      "window_excitation_periods": 6},
          "runs": runs, "speedup_first_call_vs_diffrax_default": ratio})


if __name__ == "__main__":
    main()
