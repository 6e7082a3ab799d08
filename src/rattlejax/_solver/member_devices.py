"""Members of an engine run split across the local devices (``jax.shard_map``), one share per device.

The affine engines' members are independent (the buffer passes only compact within a batch), so a batch splits
into equal shares that run as one program per device. On a CPU the devices are host "devices"
(``XLA_FLAGS=--xla_force_host_platform_device_count=N``, set before jax is imported): XLA:CPU then runs each share
in its own thread. The engines' step loop is made of many small kernels, launched one after another, so one share
per core runs almost that many times faster: measured 2.3x on the 2-core CPU with 2 host devices
(``benchmarks/peers.py``, N = 1000), where XLA's own threads inside one device gave nothing.

The mesh has an explicit axis (a jitted vmapped solve fed a sharded array otherwise fails) and the inputs are
placed on it before the call. A batch that does not divide by the device count is padded with copies of its last
member (dropped again on return).
"""

from __future__ import annotations

import collections
import functools

import jax
import jax.numpy as jnp
import numpy as np

from .._validation import check_int

#: fewest members per device share: below it the split costs more than it saves
MIN_SHARE = 64


def member_devices(b: int, devices: int | None = None, *, equal_shares: bool = False) -> int:
    """How many local devices a batch of ``b`` members is split across: ``devices`` (at most the local devices),
    or by default every local device, as long as each share keeps ``MIN_SHARE`` members. ``equal_shares``: one
    device when ``b`` does not divide into equal shares (for callers that do not pad)."""
    local = jax.local_device_count()
    if devices is not None:
        devices = check_int("devices", devices, lower=1)
        if devices > local:
            raise ValueError(f"devices = {devices}: only {local} local device(s) (on a CPU, set "
                             f"XLA_FLAGS=--xla_force_host_platform_device_count=N before jax is imported)")
        n = min(devices, b)
    else:
        n = int(max(1, min(local, b // MIN_SHARE)))
    return 1 if equal_shares and b % n else n


@functools.lru_cache(maxsize=8)
def member_mesh(n_dev: int):
    from jax.sharding import AxisType

    return jax.make_mesh((n_dev,), ("members",), axis_types=(AxisType.Explicit,),
                         devices=jax.local_devices()[:n_dev])


def spec(axis: int | None):
    """The partition spec of an array whose member axis is ``axis`` (None: replicated)."""
    from jax.sharding import PartitionSpec as P

    if axis is None:
        return P()
    return P(*([None] * axis + ["members"]))


def sharded(fn, n_dev: int, in_axes, out_axes, *, keep_sharded: bool = False):
    """``fn`` jitted, and for ``n_dev > 1`` mapped over the member axes with ``jax.shard_map``.

    ``in_axes``, ``out_axes``: pytrees (matching ``fn``'s positional arguments and its outputs) of the member axis
    of every array (int) or None for arrays every share gets whole; leaves of ``out_axes`` may also be ``"sum"`` or
    ``"max"`` for per-share scalars that ``fn`` returns with a leading axis of size 1 and that are combined over
    the shares. Returns ``(function, place)``: ``place(args)`` puts the arguments on the mesh; for ``n_dev > 1``
    the function returns ordinary single-device arrays (an explicitly sharded result cannot be sliced or indexed
    freely by the callers), or with ``keep_sharded`` its results as they lie on the mesh (for a caller that only
    passes them on to another sharded function, with the same member axes: ``place`` leaves them where they are)."""
    if n_dev <= 1:
        return jax.jit(fn), lambda args: args
    from jax.sharding import NamedSharding

    mesh = member_mesh(n_dev)
    is_leaf = lambda x: x is None or isinstance(x, (int, str))  # noqa: E731
    in_specs = jax.tree_util.tree_map(spec, in_axes, is_leaf=lambda x: x is None or isinstance(x, int))
    reduce_of = jax.tree_util.tree_map(lambda a: a if isinstance(a, str) else None, out_axes, is_leaf=is_leaf)
    out_specs = jax.tree_util.tree_map(lambda a: spec(0 if isinstance(a, str) else a), out_axes, is_leaf=is_leaf)
    mapped = jax.shard_map(fn, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)

    def combined(*args):
        out = mapped(*args)
        return jax.tree_util.tree_map(
            lambda how, x: x if how is None else (x.sum(0) if how == "sum" else x.max(0)), reduce_of, out,
            is_leaf=lambda x: x is None or isinstance(x, str))

    shardings = jax.tree_util.tree_map(lambda s: NamedSharding(mesh, s), in_specs,
                                       is_leaf=lambda x: isinstance(x, jax.sharding.PartitionSpec))

    def place(args):
        return jax.tree_util.tree_map(lambda s, x: jax.device_put(x, s), shardings, args,
                                      is_leaf=lambda x: isinstance(x, NamedSharding))

    run = jax.jit(combined)
    if keep_sharded:
        return run, place

    def unsharded(*args):
        return jax.tree_util.tree_map(lambda a: jnp.asarray(np.asarray(a)), run(*args))

    return unsharded, place


#: sharded runners kept by :func:`cached_sharded` (each holds its compiled programs); the least recently used goes
#: first, so a long session of varied studies does not keep every step loop it compiled
RUNNER_CACHE_SIZE = 32
_RUNNERS: collections.OrderedDict = collections.OrderedDict()


def cached_sharded(key, fn, n_dev: int, in_axes, out_axes, *, keep_sharded: bool = False):
    """:func:`sharded` of ``fn()``, built once per hashable ``key`` and device count: ``key`` names what fixes the
    compilation (the caller, the structure of its pytrees, its static sizes; a caller that asks for
    ``keep_sharded`` has a key of its own). ``fn`` is a function that returns the function to shard (called only
    when the runner is built). At most ``RUNNER_CACHE_SIZE`` runners are kept."""
    full = (key, n_dev)
    if full in _RUNNERS:
        _RUNNERS.move_to_end(full)
        return _RUNNERS[full]
    runner = _RUNNERS[full] = sharded(fn(), n_dev, in_axes, out_axes, keep_sharded=keep_sharded)
    if len(_RUNNERS) > RUNNER_CACHE_SIZE:
        _RUNNERS.popitem(last=False)
    return runner


def leaf_member_axes(tree):
    """Member axis 0 for every array leaf of ``tree`` with a dimension, None (the same in every share) for 0-d
    leaves such as an observer's traced window bounds: the ``member_axes`` of an observer whose arrays are per
    member or scalar."""
    return jax.tree_util.tree_map(lambda x: 0 if jnp.ndim(x) else None, tree)


def pad_members(x, b_pad: int, axis: int = 0):
    """``x`` with its member axis ``axis`` padded to ``b_pad`` by copies of its last member (numpy or jax)."""
    b = x.shape[axis]
    if b == b_pad:
        return x
    idx = np.minimum(np.arange(b_pad), b - 1)
    return x[(slice(None),) * axis + (idx,)]


__all__ = ["MIN_SHARE", "cached_sharded", "leaf_member_axes", "member_devices", "member_mesh", "pad_members",
           "sharded", "spec"]
