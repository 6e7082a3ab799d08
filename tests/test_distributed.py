"""Multi-host: two processes joined by jax.distributed on loopback share the members of one ensemble."""

import json
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
from xla_flags import subprocess_env

HERE = Path(__file__).resolve().parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_split_the_chunks_and_match_one_process(tmp_path):
    store = tmp_path / "shared"
    store.mkdir()
    port = str(_free_port())
    # one device per process, XLA's default flags: the results are compared bit for bit with a single process
    # (tests/xla_flags.py)
    env = subprocess_env(1, xla_defaults=True, JAX_PLATFORMS="cpu", PYTHONPATH=str(HERE))
    procs = [subprocess.Popen([sys.executable, str(HERE / "distributed_job.py"), port, str(i), str(store)], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for i in range(2)]
    outs = [p.communicate(timeout=600)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    alone = tmp_path / "single.json"
    subprocess.run([sys.executable, str(HERE / "ensemble_job.py"), "-", "2", str(alone)], env=env, check=True)
    single = json.loads(alone.read_text())["2"]
    computed = []
    for i in range(2):
        got = json.loads((store / f"out{i}.json").read_text())
        computed.append(got.pop("chunks_computed"))
        for key, value in got.items():
            np.testing.assert_array_equal(np.asarray(value), np.asarray(single[key]))
    # both processes computed chunks: 8 members in chunks of 2 -> 4 chunk files, none left as temporaries
    assert len(list(store.glob("chunk_*.npz"))) == 4 and computed == [2, 2]
    assert not list(store.glob("*.tmp*"))
    assert (store / "ensemble.nc").exists()
