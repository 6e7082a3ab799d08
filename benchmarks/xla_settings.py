"""What the two XLA:CPU settings of the solver how-to page do to the affine engine: wall time per setting, same run.

Problem: the ``peers.py`` problem (Eq. 7 paper data at zeta = 0.05, uniform pitch deviations, one excitation
period from rest) solved by ``rj.solve_affine`` at its defaults, N members, for each setting of ``XLA_FLAGS``:

- ``default``: no flags;
- ``vw512``: ``--xla_cpu_prefer_vector_width=512`` (XLA:CPU emits 512-bit vector code where it can);
- ``vw512+1thread``: that and ``--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1`` (XLA's
  thread pool kept to one core: the process then leaves the other cores to other processes or devices).

Each setting runs in its own process (XLA reads the flags once, at start-up); the settings are run in turn,
``--rounds`` times over (interleaved, so a change of the machine's load hits all of them alike), and the median of
the per-round best walls is reported, with the process CPU time. Compile time (first call minus the median) apart.
Writes ``results/xla_settings[_TAG].json``. Usage:
``python benchmarks/xla_settings.py [--ns 1000,10000] [--rounds 2] [--repeats 3] [--tag NAME]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SETTINGS = {
    "default": "",
    "vw512": "--xla_cpu_prefer_vector_width=512",
    "vw512+1thread": "--xla_cpu_prefer_vector_width=512 --xla_cpu_multi_thread_eigen=false "
                     "intra_op_parallelism_threads=1",
}


def worker(ns, repeats):
    sys.path.insert(0, str(HERE))
    sys.path.insert(0, str(HERE.parent / "tests"))
    import jax
    import numpy as np

    import rattlejax as rj
    from peers import members

    rows = []
    for n in ns:
        _, ms = members(n, 0.05)
        batch = ms.stacked()
        t = time.perf_counter()
        jax.block_until_ready(rj.solve_affine(batch, 1.0).ys)
        first = time.perf_counter() - t
        walls, cpus = [], []
        for _ in range(repeats):
            t, c = time.perf_counter(), time.process_time()
            r = rj.solve_affine(batch, 1.0)
            jax.block_until_ready(r.ys)
            walls.append(time.perf_counter() - t)
            cpus.append(time.process_time() - c)
        rows.append(dict(n=n, wall_s=min(walls), wall_median_s=float(np.median(walls)), cpu_s=float(np.median(cpus)),
                         compile_s=first - float(np.median(walls)), failed=int(np.sum(np.asarray(r.code) != 0))))
    print(json.dumps(rows))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ns", default="1000,10000")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--tag", default="")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    ns = [int(x) for x in args.ns.split(",")]
    if args.worker:
        worker(ns, args.repeats)
        return
    sys.path.insert(0, str(HERE))
    from _common import save

    runs = {k: [] for k in SETTINGS}
    for _ in range(args.rounds):
        for name, flags in SETTINGS.items():
            env = dict(os.environ, XLA_FLAGS=flags)
            out = subprocess.run([sys.executable, __file__, "--worker", "--ns", args.ns, "--repeats", str(args.repeats)],
                                 env=env, capture_output=True, text=True, check=True)
            rows = json.loads(out.stdout.strip().splitlines()[-1])
            runs[name].append(rows)
            print(name, rows, flush=True)
    import numpy as np

    summary = {}
    for name, rounds in runs.items():
        summary[name] = [dict(n=n, wall_s=float(np.median([r[i]["wall_s"] for r in rounds])),
                              cpu_s=float(np.median([r[i]["cpu_s"] for r in rounds])),
                              compile_s=float(np.median([r[i]["compile_s"] for r in rounds])))
                         for i, n in enumerate(ns)]
    base = {row["n"]: row["wall_s"] for row in summary["default"]}
    for name, rows in summary.items():
        for row in rows:
            row["speedup_vs_default"] = base[row["n"]] / row["wall_s"]
    print(json.dumps(summary, indent=1))
    load = os.getloadavg()
    save("xla_settings" + (f"_{args.tag}" if args.tag else ""),
         dict(load_average=load, problem="peers.py problem, rj.solve_affine defaults, 1 excitation "
              "period", settings=SETTINGS, summary=summary, runs=runs))


if __name__ == "__main__":
    main()
