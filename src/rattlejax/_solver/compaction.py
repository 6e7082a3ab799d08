"""Compaction of the members that need a buffer pass: the engines' fixed-capacity buffers take the first
``size`` flagged members, in index order, and the next pass takes the next ones.

``jnp.nonzero(mask, size=...)`` does this with a cumulative sum and a scatter: about 15 kernels on XLA:CPU, where
the engines' step loops are made of many small kernels. A sort of ``B`` integer keys (the index where the mask
holds, ``B`` where not) is one kernel and gives the same indices: in a loop of 400 compactions at ``B = 500``,
``size = 128`` it took 10 against 21 us each (``benchmarks/README.md``, issue 16). Because the taken indices are
the lowest ones, the members still left after a pass are those above the last index taken: no scatter to clear
them either.
"""

from __future__ import annotations

import jax.numpy as jnp


def compact(mask, size: int):
    """The indices of the first ``size`` members where ``mask`` ``(B,)`` holds, ascending, padded with ``B``:
    ``(size,)`` int32 (the same as ``jnp.nonzero(mask, size=size, fill_value=B)[0]``)."""
    b = mask.shape[0]
    keys = jnp.sort(jnp.where(mask, jnp.arange(b, dtype=jnp.int32), b))
    if size > b:  # a buffer wider than the batch (capacities are rounded up to 8): padded like nonzero's
        return jnp.concatenate([keys, jnp.full((size - b,), b, jnp.int32)])
    return keys[:size]


def left_after(mask, idx):
    """The members of ``mask`` ``(B,)`` that a pass over ``idx = compact(mask, size)`` did not take."""
    return mask & (jnp.arange(mask.shape[0], dtype=idx.dtype) > idx[-1])


__all__ = ["compact", "left_after"]
