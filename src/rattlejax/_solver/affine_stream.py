"""The affine engine over long horizons with memory independent of the horizon: periodic tables and an observer.

:func:`rattlejax.solve_affine` builds its tables for every step of the run. For ensembles (statistics over
hundreds of mesh cycles) that is wasteful: the tables depend on time only through the forcing, which repeats
after ``p`` mesh cycles (the forcing period in mesh cycles, ``p = 2 z1 / gcd(2 z1, N_e)``; 12 for the paper's
``z1 = 24`` and four cylinders), and on the stiffness, which repeats every cycle. So the tables are built for
``p`` cycles once per shared-coefficient set (cached) and indexed with ``n mod p``; the transmission error of
cycle ``n`` is gathered from the members' pitch deviations (``x_p[n mod z1] - x_w[n mod z2]``) in the loop.

Every cycle has the same steps (:func:`rattlejax._solver.affine_maps.cycle_grid`): they end on every sample
``j T_z / samples_per_cycle`` and every Eq. 8 kink, so the states at the samples are the engine's exact step-end
states. After each step an *observer* (an ``eqx.Module`` called with the step-end state, the transmission error
and stiffness at the step end, the global sample index and whether the step ends on a sample) updates its own
carry: the ensemble statistics (:mod:`rattlejax._ensembles.affine_statistics`), Poincare samples, ...

The step itself is :func:`rattlejax._solver.affine_engine.advance` (the same code as ``solve_affine``).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .affine_engine import EngineSetup, advance, branch_tables, coefficients_of, default_capacity, init_carry
from .member_devices import cached_sharded, member_devices
from .affine_maps import cycle_grid, stiffness_values


def forcing_period_cycles(z1: int, cylinders: int) -> int:
    """Mesh cycles after which the forcing repeats: the excitation period ``2 z1 / N_e`` mesh periods, made whole."""
    return 2 * int(z1) // math.gcd(2 * int(z1), int(cylinders))


@dataclasses.dataclass(frozen=True)
class CycleTables:
    """Device tables for ``p`` cycles of ``S`` steps (flattened, leading axis ``p * S``; see
    :class:`rattlejax._solver.affine_maps.AffineTables` for the per-step shapes), ``sample`` ``(S,)``: the sample
    at each step end (0: none), ``k_end`` ``(S,)``: the stiffness at each step end."""

    xs: dict
    sample: np.ndarray
    k_end: np.ndarray
    p: int
    steps: int
    samples_per_cycle: int


@functools.lru_cache(maxsize=16)
def _cycle_tables(key: tuple, samples_per_cycle: int, nodes: int, detect_nodes: int) -> CycleTables:
    c = coefficients_of(key)
    stiff, period = c["stiffness"], c["period"]
    p = forcing_period_cycles(c["z1"], c["cylinders"])
    grid, sample = cycle_grid(stiff, period, p, samples_per_cycle)
    tab = branch_tables(c, grid, nodes, detect_nodes)
    S = sample.size
    ends = grid.t0[:S] + grid.h[:S]
    # the stiffness at a step end, from the left (Eq. 8 is continuous, so either side)
    k_end = stiffness_values(stiff, ends - 1e-12 * period, period)
    xs = dict(h=jnp.asarray(grid.h), maps=jnp.asarray(tab.maps), detect=jnp.asarray(tab.detect),
              rho=jnp.asarray(tab.rho_coarse), nodes=jnp.asarray(tab.nodes), local=jnp.asarray(tab.local),
              rho_fine=jnp.asarray(tab.rho_fine))
    return CycleTables(xs, sample, k_end, p, S, int(samples_per_cycle))


def cycle_tables(setup: EngineSetup, samples_per_cycle: int, *, nodes: int = 8, detect_nodes: int = 3) -> CycleTables:
    """The periodic tables of ``setup``'s shared coefficients (cached per coefficient set and sampling)."""
    return _cycle_tables(setup.key(), int(samples_per_cycle), int(nodes), int(detect_nodes))


def _stream(z0, v0, eta, pinion, wheel, xs, sample, k_end, observer, obs0, max_passes, max_iterations, first,
            n_cycles, *, steps: int, p: int, spc: int, capacity: int):
    z1, z2 = pinion.shape[1], wheel.shape[1]

    def error(n):
        return (jax.lax.dynamic_index_in_dim(pinion, n % z1, axis=1, keepdims=False)
                - jax.lax.dynamic_index_in_dim(wheel, n % z2, axis=1, keepdims=False))

    def step(carry, g):
        eng, obs = carry
        n = first + g // steps
        s = g % steps
        row = (n % p) * steps + s
        x = jax.tree_util.tree_map(lambda a: jax.lax.dynamic_index_in_dim(a, row, keepdims=False), xs)
        e = error(n)
        eng = advance(eng, eta, e, x, max_passes, max_iterations, capacity=capacity)
        j = sample[s]
        e_end = jnp.where(j == spc, error(n + 1), e)  # the end of the cycle is the next cycle's start
        obs = observer(obs, eng[0], eng[1], e_end, k_end[s], n * spc + j, j > 0)
        return (eng, obs), None

    # the horizon is traced (a loop of dynamic length): a run of another length does not recompile
    eng, obs = jax.lax.fori_loop(0, n_cycles * steps, lambda g, carry: step(carry, g)[0], (init_carry(z0, v0), obs0))
    return eng[:6] + (eng[6][None], eng[7][None]), obs


_stream_jit = eqx.filter_jit(_stream)


def _stream_sharded(n_dev, observer, obs0, statics):
    """``_stream`` over ``n_dev`` device shares, for an observer that names its member axes (``member_axes``);
    cached per observer structure (its static fields) and static sizes."""
    obs_axes, acc_axes = observer.member_axes(obs0)
    key = (jax.tree_util.tree_structure(observer), jax.tree_util.tree_structure(obs0),
           str(jax.tree_util.tree_leaves(obs_axes, is_leaf=lambda x: x is None)),
           str(jax.tree_util.tree_leaves(acc_axes, is_leaf=lambda x: x is None)), statics)
    return cached_sharded(("stream",) + key, lambda: functools.partial(_stream, **dict(statics)), n_dev,
                          (0, 0, 0, 0, 0, None, None, None, obs_axes, acc_axes, None, None, None, None),
                          ((0, 0, 0, 0, 0, 0, "sum", "max"), acc_axes))


def stream_affine(setup: EngineSetup, y0, n_cycles: int, observer, obs0, *, samples_per_cycle: int,
                  first_cycle=0, capacity: int | None = None, max_passes: int = 8, max_iterations: int = 32,
                  nodes: int = 8, detect_nodes: int = 3, devices: int | None = None):
    """Run ``setup``'s ``B`` members from the start of cycle ``first_cycle`` (time ``first_cycle T_z``) over
    ``n_cycles`` mesh cycles (both traced, so a continuation or a run of another length does not recompile),
    calling ``observer`` after every step.

    Args:
        setup: from :func:`rattlejax._solver.affine_engine.engine_setup`.
        y0: initial states ``(B, 2)``.
        observer: an ``eqx.Module`` ``(obs, z, v, e, k, sample_index, is_sample) -> obs`` (per-member ``(B,)``
            arrays ``z``, ``v``, ``e``; scalars ``k``, ``sample_index`` = ``n * samples_per_cycle + j`` for the
            step ending on sample ``j`` of cycle ``n``, ``is_sample``); ``obs0`` its initial carry.

        devices: local devices to split the members across (:func:`rattlejax._solver.member_devices.member_devices`;
            default all, at least 64 members each), for an observer with a ``member_axes(obs0)`` method returning
            the member axis (int, or None: the same in every share) of its own array leaves and of ``obs0``'s;
            other observers run on one device.

    Returns:
        ``(carry, obs)``: the engine carry (:func:`rattlejax._solver.affine_engine.init_carry`) and the observer's.
    """
    tab = cycle_tables(setup, samples_per_cycle, nodes=nodes, detect_nodes=detect_nodes)
    b = setup.b
    pin = np.zeros((b, 1)) if setup.pinion is None else setup.pinion
    whe = np.zeros((b, 1)) if setup.wheel is None else setup.wheel
    y0 = np.asarray(y0, dtype=np.float64)
    # the ensemble layer sends batches of a fixed width; an odd batch runs on one device
    n_dev = member_devices(b, devices, equal_shares=True) if hasattr(observer, "member_axes") else 1
    statics = (("steps", tab.steps), ("p", tab.p), ("spc", tab.samples_per_cycle),
               ("capacity", default_capacity(b // n_dev, capacity)))
    args = (y0[:, 0], y0[:, 1], np.asarray(setup.eta), np.asarray(pin), np.asarray(whe), tab.xs,
            np.asarray(tab.sample, np.int32), np.asarray(tab.k_end), observer, obs0, np.int32(max_passes),
            np.int32(max_iterations), np.int32(first_cycle), np.int32(n_cycles))
    if n_dev == 1:
        eng, obs = _stream_jit(*jax.tree_util.tree_map(jnp.asarray, args[:8]), observer, obs0,
                               *map(jnp.asarray, args[10:]), **dict(statics))
    else:
        run, place = _stream_sharded(n_dev, observer, obs0, statics)
        eng, obs = run(*place(args))
    return eng[:6] + (eng[6].reshape(()), eng[7].reshape(())), obs


__all__ = ["CycleTables", "cycle_tables", "forcing_period_cycles", "stream_affine"]
