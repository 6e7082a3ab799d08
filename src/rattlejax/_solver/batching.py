"""Padding a batch of members to a fixed size (a device count, a compiled batch width)."""

from __future__ import annotations

import numpy as np


def pad_rows(rows, size: int) -> np.ndarray:
    """``rows`` (shape ``(n, ...)``, ``1 <= n <= size``) with its last row repeated up to ``size`` rows: the
    padding members compute a valid copy of a real member (no NaN, no failure) and are dropped afterwards, so
    one compiled shape serves every chunk."""
    rows = np.asarray(rows)
    if not 1 <= rows.shape[0] <= size:
        raise ValueError(f"cannot pad {rows.shape[0]} rows to {size}")
    return np.concatenate([rows, np.repeat(rows[-1:], size - rows.shape[0], axis=0)])


def padded_size(n: int, multiple: int) -> int:
    """The smallest multiple of ``multiple`` that is ``>= n`` (members shard evenly over devices)."""
    return n + (-n) % multiple
