"""Batches of members: stacking models along a leading member axis, padding a batch to a fixed size (a device
count, a compiled batch width)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def stack_trees(trees):
    """The pytrees ``trees`` (same structure) with every array leaf stacked along a new leading axis."""
    return jax.tree_util.tree_map(_stack_leaves, *trees)


def _stack_leaves(*xs):
    # stacked on the host and put on the device as it is: jnp.stack of B arrays is an XLA concatenate of B operands,
    # compiled anew for every B (minutes at B = 10^4, one compile per chunk size in an ensemble), and jnp.asarray
    # compiles a copy per shape; traced leaves (stacking inside jit) stay in jnp
    if any(isinstance(x, jax.core.Tracer) for x in xs):
        return jnp.stack(xs)
    return jax.device_put(np.stack([np.asarray(x) for x in xs]))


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
