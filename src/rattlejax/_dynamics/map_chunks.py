"""A Lyapunov map in chunks of grid points, each stored as it finishes, so an interrupted map resumes.

:func:`rattlejax.lyapunov_map` with ``store=`` (or ``chunk_size=``) runs its grid points (the outer product of the
grid axes, last axis fastest) in chunks of ``chunk_size`` points: by default about ``TARGET_CHUNKS`` chunks of
whole rows of the last axis, so that every chunk holds the same number of members of each value of that axis (the
affine engine runs one batch per shared-coefficient group, e.g. per ``zeta``: equal groups compile once). The last
chunk is padded with copies of its last row (dropped afterwards), so every chunk runs the same compiled programs.

The store is the ensemble store (:class:`rattlejax._ensembles.ensemble._ChunkStore`): ``settings.json`` with the
settings hash, ``chunk_NNNNN.npz`` per chunk with the hash, index and point range inside (a file that does not
prove it belongs to this map is moved aside, named on stderr, and recomputed), written atomically. Ctrl-C raises
:class:`MapInterrupted` (a ``KeyboardInterrupt``) and keeps every finished chunk; a rerun with the same arguments
computes only the missing ones.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .._ensembles.ensemble import _ChunkStore, interrupted_message

#: the result arrays stored per chunk (leading axis: the chunk's grid points)
KEYS = ("exponents", "stderr", "running", "times", "block_exponents", "success")
#: default number of chunks of a stored map
TARGET_CHUNKS = 16


class MapInterrupted(KeyboardInterrupt):
    """Ctrl-C during a stored :func:`rattlejax.lyapunov_map`: every finished chunk is kept (the message says where)."""


def default_chunk_size(n_points: int, row: int) -> int:
    """About ``n_points / TARGET_CHUNKS`` points, rounded up to whole rows of ``row`` points."""
    per = max(1, math.ceil(n_points / TARGET_CHUNKS))
    return int(min(n_points, math.ceil(per / row) * row))


def run_chunks(points: np.ndarray, compute, *, chunk_size: int, row: int, store: Path | None, key: str,
               record: dict | None, progress: bool) -> dict:
    """``compute(points_chunk) -> {name: (c, ...) array}`` (the ``KEYS``) over ``points`` ``(n, n_paths)`` in chunks
    of ``chunk_size`` points (a multiple of ``row`` when ``n`` is), loaded from ``store`` where a chunk is there.
    Returns the concatenated arrays ``(n, ...)``."""
    n = points.shape[0]
    n_chunks = math.ceil(n / chunk_size)
    st = None if store is None else _ChunkStore(store, key, record)
    bar = None
    parts = []
    try:
        if st is not None:
            st.open()
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=n, unit="member", desc="rattlejax lyapunov map")
        for c in range(n_chunks):
            lo, hi = c * chunk_size, min(n, (c + 1) * chunk_size)
            data, reason = (None, None) if st is None else st.read(c, lo, hi, KEYS)
            if reason is not None:
                st.set_aside(c, reason)
            if data is None:
                chunk = points[lo:hi]
                if hi - lo < chunk_size:  # padded by copies of its last row: the same programs as the others
                    tail = chunk[-row:] if (hi - lo) % row == 0 and hi - lo >= row else chunk[-1:]
                    reps = math.ceil((chunk_size - (hi - lo)) / tail.shape[0])
                    chunk = np.concatenate([chunk, np.tile(tail, (reps, 1))])[:chunk_size]
                out = compute(chunk)
                data = {k: np.asarray(out[k])[: hi - lo] for k in KEYS}
                if st is not None:
                    # result and finite: what the store reads as results of another run (check_settings)
                    ok = data["success"].astype(bool)
                    st.save(c, lo, hi, {**data, "result": np.where(ok, 0, 1), "finite": ok})
            parts.append(data)
            if bar is not None:
                bar.update(hi - lo)
    except KeyboardInterrupt:
        raise MapInterrupted(interrupted_message(store, n_chunks)) from None
    finally:
        if bar is not None:
            bar.close()
        if st is not None:
            st.close()  # the run's lease on the store (a finished run must not keep other settings out)
    return {k: np.concatenate([p[k] for p in parts]) for k in KEYS}


__all__ = ["KEYS", "MapInterrupted", "TARGET_CHUNKS", "default_chunk_size", "run_chunks"]
