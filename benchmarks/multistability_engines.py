"""Multistability maps (``rj.multistability``) on the exact affine engine against the diffrax path, same run: wall
time and the attractors each finds per parameter value.

Problem: the paper's case (Eq. 7, no pitch deviations) at zeta = 1e-2, 2e-2 and 5e-2 (``--zetas``), a grid of
initial (z, z') over z in [-19, 2] and z' in [-2, 2] (``--n`` x ``--n``) at phase 0, ``--transient`` excitation
periods of transient and a window of 6. Runs: the affine engine twice (the first call compiles; every value
shares one compiled program), then diffrax at the default (tsit5, rtol = atol = 1e-8). At zeta = 1e-2 the
members are chaotic before they are captured (``basins_engines.py``), so the attractor counts are compared, not
the members. Writes ``results/multistability_engines.json``.

Usage: ``python benchmarks/multistability_engines.py [--n 4] [--transient 50] [--zetas 1e-2 2e-2 5e-2]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import rattlejax as rj  # noqa: E402
from _common import save  # noqa: E402


def run(m, zetas, xs, ys, transient, engine) -> dict:
    t = time.perf_counter()
    r = rj.multistability(m, "zeta", zetas, xs, ys, transient=transient, window=6, engine=engine)
    wall = time.perf_counter() - t
    print(f"{r.engine:8s}: {wall:7.1f} s\n{r.summary()}", flush=True)
    return {"engine": r.engine, "wall_s": wall, "n_attractors": r.n_attractors.tolist(), "fractions": r.fractions(),
            "failed": r.failed.tolist()}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=4)
    ap.add_argument("--transient", type=float, default=50.0)
    ap.add_argument("--zetas", type=float, nargs="*", default=[1e-2, 2e-2, 5e-2])
    args = ap.parse_args()
    m = rj.GearRattle1DOF.paper_fig4(zeta=1e-2, pitch_errors=False)
    xs, ys = np.linspace(-19.0, 2.0, args.n), np.linspace(-2.0, 2.0, args.n)
    runs = {"affine": run(m, args.zetas, xs, ys, args.transient, "affine")}
    runs["affine_second_call"] = run(m, args.zetas, xs, ys, args.transient, "affine")
    runs["diffrax_tsit5_1e-8"] = run(m, args.zetas, xs, ys, args.transient, "diffrax")
    ratio = runs["diffrax_tsit5_1e-8"]["wall_s"] / runs["affine"]["wall_s"]
    print(f"affine engine (first call, with compile) {ratio:.0f}x the diffrax path at its default tolerance")
    save("multistability_engines",
         {"problem": {"model": "GearRattle1DOF.paper_fig4(pitch_errors=False)", "param": "zeta", "values": args.zetas,
                      "x": xs.tolist(), "y": ys.tolist(), "phase": 0.0,
                      "transient_excitation_periods": args.transient, "window_excitation_periods": 6},
          "runs": runs, "speedup_first_call_vs_diffrax_default": ratio,
          "speedup_second_call_vs_diffrax_default": runs["diffrax_tsit5_1e-8"]["wall_s"]
          / runs["affine_second_call"]["wall_s"]})


if __name__ == "__main__":
    main()
