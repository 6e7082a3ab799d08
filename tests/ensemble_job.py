"""A small ensemble run as a separate process (used by the kill/resume and multi-device tests)."""

import json
import sys

import numpy as np

import rattlejax as rj


GRID = {"eta": [6.0, 16.6666], "zeta": [1e-2, 5e-2]}
SEED = 3


def run(store, chunk_size, max_steps=10_000_000, batch_width=1):
    m = rj.GearRattle1DOF.paper_fig4(pitch_errors=False)
    ds = rj.run_ensemble(
        m, grid=GRID, realisations=2, pitch=rj.PitchSampler("uniform", 0.5, 0.6, z2=50), seed=SEED,
        transient=1, duration=1, chunk_size=chunk_size, store=store, progress=False, max_steps=max_steps,
        batch_width=batch_width,
    )
    return ds


def summary(ds):
    """Every statistic as nested lists (JSON keeps float64 exactly) and the chunk count."""
    result = {k: np.asarray(ds[k]).tolist() for k in rj.STAT_NAMES}
    result["chunks_computed"] = int(ds.attrs.get("chunks_computed", -1))
    return result


if __name__ == "__main__":
    # ensemble_job.py STORE|- CHUNK[,CHUNK...] [OUT]: one run per chunk size; OUT gets {chunk: summary}
    store = None if sys.argv[1] == "-" else sys.argv[1]
    result = {c: summary(run(store, int(c))) for c in sys.argv[2].split(",")}
    if len(sys.argv) > 3:
        json.dump(result, open(sys.argv[3], "w"))
