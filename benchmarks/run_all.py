"""Run every benchmark in turn: ``python benchmarks/run_all.py [--quick]`` (quick: smoke sizes, minutes).

Results land in ``benchmarks/results/*.json`` (each with machine, versions, date and command) and ``*.png``. The
full sizes are those of the runs quoted in ``benchmarks/README.md``; set ``XLA_FLAGS`` as that page says (e.g.
``--xla_force_host_platform_device_count=2 --xla_cpu_prefer_vector_width=512`` on a 2-core CPU) before running.
``gpu_throughput.py`` is left out here: it is sized for a GPU (run it there, see its docstring).
"""

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
#: (script, arguments of the full run, arguments of the quick run); quick results carry a ``quick`` tag
SCRIPTS = [
    ("solver_choice.py", [], ["--quick"]),
    ("clutch_smoothing.py", [], ["--quick"]),
    ("lyapunov_paper.py", [], ["--quick"]),
    ("peers.py", [], ["--quick"]),
    ("peers.py", ["--methods", "affine,numba", "--all-members", "--ref-members", "400"], None),
    ("peers_members.py", ["--ref-n", "200"], ["--n", "128", "--ref-n", "32", "--repeats", "1", "--settings", "16",
                                              "--tols", "1e-12", "--tag", "quick"]),
    ("driveline_peers.py", [], ["--quick"]),
    ("ensemble_throughput.py", [], ["--n-affine", "128", "--n-diffrax", "8", "--chunk", "64", "--transient", "2",
                                    "--duration", "2", "--tag", "quick"]),
    ("xla_settings.py", [], None),
    ("scaling.py", [], ["--quick"]),
    ("horizon_compiles.py", [], ["--tag", "quick"]),
    ("basins_engines.py", [], ["--nx", "4", "--ny", "4", "--y-every", "1", "--no-tight", "--tag", "quick"]),
]

if __name__ == "__main__":
    quick = "--quick" in sys.argv[1:]
    failed = []
    for name, full, short in SCRIPTS:
        args = short if quick else full
        if args is None:  # no smoke size: minutes even at its smallest
            continue
        print(f"== {name} {' '.join(args)}", flush=True)
        if subprocess.run([sys.executable, str(HERE / name), *args]).returncode:
            failed.append(name)
    if failed:
        raise SystemExit(f"failed: {', '.join(failed)}")
