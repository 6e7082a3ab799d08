"""What the XLA:CPU settings of the solver how-to page do to the fused engines: wall time and compile time per
setting, same run.

Problems (``--engines``): ``affine``, the ``peers.py`` problem (Eq. 7 paper data at zeta = 0.05, uniform pitch
deviations, one excitation period from rest) solved by ``rj.solve_affine`` at its defaults, N members; ``members``,
the ``peers_members.py`` problem (every member its own zeta, nu, amplitudes and pitch deviations) by
``rj.solve_affine_members``; ``driveline``, the ``driveline_peers.py`` problem (the periodic rattling Eq. 3
driveline, members with their own backlash and clutch, one excitation period from its orbit) by
``rj.solve_driveline_ensemble``, N / 10 members; ``solve``, one diffrax solve (``rj.solve``, Tsit5, Eq. 7 paper
case at zeta = 0.05 with its pitch deviations, 2048 saved states; N ignored). For each setting of ``XLA_FLAGS``:

- ``default``: no flags;
- ``vw512``: ``--xla_cpu_prefer_vector_width=512`` (XLA:CPU emits 512-bit vector code where it can);
- ``vw512+1thread``: that and ``--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1`` (XLA's
  thread pool kept to one core: the process then leaves the other cores to other processes or devices);
- ``classic``: ``--xla_cpu_use_fusion_emitters=false`` (XLA:CPU's older loop emitters instead of its MLIR fusion
  emitters: the compile time is what it changes).

Each setting runs in its own process (XLA reads the flags once, at start-up); the settings are run in turn,
``--rounds`` times over (interleaved, so a change of the machine's load hits all of them alike), and the median of
the per-round best walls is reported, with the process CPU time. Compile time (first call minus the median) apart.
Writes ``results/xla_settings[_TAG].json``. Usage:
``python benchmarks/xla_settings.py [--ns 1000,10000] [--engines affine,members,driveline] [--settings NAMES]
[--rounds 2] [--repeats 3] [--tag NAME]``.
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
    "classic": "--xla_cpu_use_fusion_emitters=false",
}


def _problems(engine, n):
    """``(label, run)`` of one engine at size ``n``: ``run()`` returns the result (with ``ys`` and ``code``)."""
    import jax.numpy as jnp

    import rattlejax as rj

    if engine == "affine":
        from peers import members

        batch = members(n, 0.05)[1].stacked()
        return n, lambda: rj.solve_affine(batch, 1.0)
    if engine == "members":
        from peers_members import members

        batch = rj.stack_models(members(n))
        return n, lambda: rj.solve_affine_members(batch, 1.0)
    if engine == "solve":
        model = rj.GearRattle1DOF.paper_fig4(zeta=0.05)
        return 1, lambda: rj.solve(model, 1.0, unit="excitation", save=2048)
    from driveline_peers import Y_ORBIT, ensemble, member

    n = max(n // 10, 2)
    stacked = ensemble(n)
    t1 = float(member(stacked, 0).excitation_period)
    y0 = jnp.asarray(Y_ORBIT)
    return n, lambda: rj.solve_driveline_ensemble(stacked, t1, y0=y0)


def worker(ns, engines, repeats):
    sys.path.insert(0, str(HERE))
    sys.path.insert(0, str(HERE.parent / "tests"))
    import jax
    import numpy as np

    rows = []
    for engine in engines:
        for n in ns:
            n_run, run = _problems(engine, n)
            t = time.perf_counter()
            jax.block_until_ready(run().ys)
            first = time.perf_counter() - t
            walls, cpus = [], []
            for _ in range(repeats):
                t, c = time.perf_counter(), time.process_time()
                r = run()
                jax.block_until_ready(r.ys)
                walls.append(time.perf_counter() - t)
                cpus.append(time.process_time() - c)
            rows.append(dict(engine=engine, n=n_run, wall_s=min(walls), wall_median_s=float(np.median(walls)),
                             cpu_s=float(np.median(cpus)), compile_s=first - float(np.median(walls)),
                             failed=int(np.sum(np.asarray(getattr(r, "code", getattr(r, "result", 0))) != 0))))
    print(json.dumps(rows))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ns", default="1000,10000")
    ap.add_argument("--engines", default="affine")
    ap.add_argument("--settings", default=",".join(SETTINGS))
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--tag", default="")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    ns = [int(x) for x in args.ns.split(",")]
    engines = args.engines.split(",")
    settings = {k: SETTINGS[k] for k in args.settings.split(",")}
    if args.worker:
        worker(ns, engines, args.repeats)
        return
    sys.path.insert(0, str(HERE))
    from _common import save

    runs = {k: [] for k in settings}
    for _ in range(args.rounds):
        for name, flags in settings.items():
            # no compilation cache: the compile time is measured
            env = dict(os.environ, XLA_FLAGS=flags, RATTLEJAX_COMPILATION_CACHE="off", JAX_COMPILATION_CACHE_DIR="")
            out = subprocess.run([sys.executable, __file__, "--worker", "--ns", args.ns, "--engines", args.engines,
                                  "--repeats", str(args.repeats)], env=env, capture_output=True, text=True, check=True)
            rows = json.loads(out.stdout.strip().splitlines()[-1])
            runs[name].append(rows)
            print(name, rows, flush=True)
    import numpy as np

    summary = {}
    for name, rounds in runs.items():
        summary[name] = [dict(engine=row["engine"], n=row["n"],
                              wall_s=float(np.median([r[i]["wall_s"] for r in rounds])),
                              cpu_s=float(np.median([r[i]["cpu_s"] for r in rounds])),
                              compile_s=float(np.median([r[i]["compile_s"] for r in rounds])))
                         for i, row in enumerate(rounds[0])]
    if "default" in summary:
        base = {(row["engine"], row["n"]): row for row in summary["default"]}
        for name, rows in summary.items():
            for row in rows:
                ref = base[(row["engine"], row["n"])]
                row["speedup_vs_default"] = ref["wall_s"] / row["wall_s"]
                row["compile_ratio_vs_default"] = row["compile_s"] / ref["compile_s"]
    print(json.dumps(summary, indent=1))
    load = os.getloadavg()
    save("xla_settings" + (f"_{args.tag}" if args.tag else ""),
         dict(load_average=load, problem="see the module doc: one excitation period per engine at its defaults",
              engines=engines, settings=settings, summary=summary, runs=runs))


if __name__ == "__main__":
    main()
