"""The ensembles' extremes against a dense run of the same engine: what taking them between the statistics'
samples changes (``rattlejax._ensembles.sample_statistics.accumulate``).

The statistics take 32 samples per mesh cycle, about three per period of the contact oscillation in the paper's
case (mesh cycle 53.8 t*, contact period 5.3 t*). Problem: the paper's Fig. 4 members (Eq. 7, pitch seeds 0-15,
chaotic) and the zeta = 0.05 orbit (periodic double-sided rattle, no pitch deviations), 4 cycles of transient
and a window of 12 mesh cycles, by the affine engine at 32 samples per cycle and at 1024 (the reference). Only
members whose states at the window's cycle starts agree to 1e-6 between the two runs are compared (a chaotic
member's two runs, on two step grids, part after a while). Each variant runs in its own process (the switch is
read when the run is traced). Writes ``results/peak_sampling.json``.

What it costs (``--timing``): 512 Fig. 4 members over 12 + 1 + 120 mesh cycles by the affine engine's statistics
path, with and without the look between samples, in one process: the two variants alternate three times (the jit
caches cleared before each, so each is traced with its switch), four timed calls after each compile; the minimum
and median wall of each.

Usage: ``python benchmarks/peak_sampling.py [--timing]``.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

CHILD = """
import json, sys
import numpy as np
import rattlejax as rj
import rattlejax._ensembles.sample_statistics as ss
from rattlejax._ensembles.affine_statistics import affine_member_statistics
ss.BETWEEN_SAMPLES = sys.argv[1] == "between"
out = {}
for name, models in (("fig4_seeds_0_15", [rj.GearRattle1DOF.paper_fig4(seed=s) for s in range(16)]),
                     ("zeta_0.05_orbit", [rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False)] * 2)):
    ms = rj.stack_models(models)
    ref = affine_member_statistics(ms, 4, 1, 12, samples_per_cycle=1024, n_poincare=12)
    new = affine_member_statistics(ms, 4, 1, 12, samples_per_cycle=32, n_poincare=12)
    same = np.max(np.abs(new["poincare"] - ref["poincare"]), axis=(1, 2)) < 1e-6
    entry = {"members_compared": int(same.sum()), "members": int(same.size)}
    for k in ("force_max", "force_min", "deflection_max", "deflection_min", "force_rms"):
        r = np.abs(new[k][same]) / np.abs(ref[k][same]) - 1  # the magnitude's relative error (negative: low)
        entry[k] = {"mean": float(r.mean()), "worst": float(r.min())}
    for k in ("drive_impacts", "back_impacts"):
        entry[k + "_missed"] = int(np.sum(ref[k][same] - new[k][same]))
        entry[k + "_reference"] = int(np.sum(ref[k][same]))
    out[name] = entry
print(json.dumps(out))
"""


TIMING = """
import json, time
import jax
import numpy as np
import rattlejax as rj
import rattlejax._ensembles.sample_statistics as ss
from rattlejax._ensembles.affine_statistics import affine_member_statistics
ms = rj.stack_models([rj.GearRattle1DOF.paper_fig4(seed=s) for s in range(512)])
f = lambda: affine_member_statistics(ms, 12, 1, 120, samples_per_cycle=32)
walls = {"samples": [], "between": []}
for _ in range(3):
    for v in walls:
        ss.BETWEEN_SAMPLES = v == "between"
        jax.clear_caches()
        f()
        for _ in range(4):
            t = time.perf_counter(); f(); walls[v].append(time.perf_counter() - t)
print(json.dumps({v: {"min_s": min(w), "median_s": float(np.median(w)),
                      "member_cycles_per_s_best": 512 * 133 / min(w)} for v, w in walls.items()}))
"""


def main():
    from _common import save

    if "--timing" in sys.argv[1:]:
        res = subprocess.run([sys.executable, "-c", TIMING], capture_output=True, text=True, check=True)
        t = json.loads(res.stdout.strip().splitlines()[-1])
        for v, e in t.items():
            print(f"{v:8s} min {e['min_s']:.3f} s, median {e['median_s']:.3f} s "
                  f"({e['member_cycles_per_s_best']:.0f} member-cycles/s at best)")
        print(f"between / samples: {t['between']['min_s'] / t['samples']['min_s']:.2f}x by minima, "
              f"{t['between']['median_s'] / t['samples']['median_s']:.2f}x by medians")
        save("peak_sampling_timing", {"problem": "512 Eq. 7 Fig. 4 members, 12 + 1 + 120 mesh cycles, affine "
                                                 "statistics, 32 samples per cycle", "walls": t})
        return
    runs = {}
    for variant in ("samples", "between"):
        res = subprocess.run([sys.executable, "-c", CHILD, variant], capture_output=True, text=True, check=True)
        runs[variant] = json.loads(res.stdout.strip().splitlines()[-1])
        for case, e in runs[variant].items():
            print(f"{variant:8s} {case}: force_max {100 * e['force_max']['mean']:+.1f} % mean, "
                  f"{100 * e['force_max']['worst']:+.1f} % worst; |force_min| {100 * e['force_min']['mean']:+.1f} %; "
                  f"force_rms {100 * e['force_rms']['mean']:+.1f} % mean, {100 * e['force_rms']['worst']:+.1f} % worst; "
                  f"impacts missed {e['drive_impacts_missed']} + {e['back_impacts_missed']} of "
                  f"{e['drive_impacts_reference']} + {e['back_impacts_reference']} "
                  f"({e['members_compared']} of {e['members']} members compared)")
    save("peak_sampling", {"problem": "Eq. 7 Fig. 4 seeds 0-15 and the zeta = 0.05 orbit, 4 + 12 mesh cycles, "
                                      "affine engine, 32 samples per cycle against 1024", "runs": runs})


if __name__ == "__main__":
    main()
