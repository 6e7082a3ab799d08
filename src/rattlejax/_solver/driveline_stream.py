"""The driveline engine over long horizons with memory independent of the horizon, with an observer.

:func:`rattlejax.solve_driveline_ensemble` lays out its step grid (and the stiffness and engine torque at every
stage) for the whole run. For ensembles (statistics over hundreds of mesh cycles) that grows with the horizon.
Here every mesh cycle has the same steps (:func:`cycle_template`): they land on every Eq. 8 kink and on every
sample ``j T_z / samples_per_cycle``, ``steps_per_mesh`` steps per period spread over the pieces by length. The
stiffness at the stage times repeats every cycle (computed once); the engine torque at the stage times of a
cycle is computed at the start of that cycle, for all members at once (shared). Cycle ``n``'s transmission error
is gathered from the members' pitch deviations. The step is the engine's own
(:func:`rattlejax._solver.driveline_engine.stepper`: the same code as ``solve_driveline_ensemble``).

After every step an *observer* (an ``eqx.Module``) is called with the step-end state, the transmission error and
the stiffness at the step end, the global sample index and whether the step ends on a sample; it updates its
own carry (the ensemble statistics, :mod:`rattlejax._ensembles.driveline_statistics`).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .driveline_engine import (_tableau, check_settings, default_redo_capacity, init_carry, pair_error, step_grid,
                               stepper, tolerances)
from .driveline_members import members_of, shared_terms, smoothing_flags
from .driveline_time_terms import piece_phases, polynomial_degrees
from .member_devices import cached_sharded, member_devices
from .._kernels.forcing import harmonic_sum
from .._models.driveline import Driveline3DOF
from .._validation import check_int


def cycle_template(period: float, kink_phases, samples_per_cycle: int, steps_per_mesh: int):
    """The steps of one mesh cycle ``[0, T_z]``: ``(starts, h, sample)``, ``sample[s]`` the sample ``j`` (1 ..
    ``samples_per_cycle``) step ``s`` ends on, 0 for none. Every kink and every sample time is a step end."""
    spc = int(samples_per_cycle)
    phases = np.concatenate([np.asarray(kink_phases, dtype=float) % 1.0, np.arange(1, spc) / spc])
    starts, hs, _ = step_grid(0.0, period, period, phases, steps_per_mesh)
    ends = (starts + hs) / period * spc
    j = np.rint(ends).astype(np.int64)
    sample = np.where(np.abs(ends - j) < 1e-9, j, 0)
    if sorted(sample[sample > 0].tolist()) != list(range(1, spc + 1)):
        raise AssertionError("cycle template misses a sample time")
    return starts, hs, sample


class CycleSetup(eqx.Module):
    """What every mesh cycle of a streamed run shares: the engine's step (``advance``, from
    :func:`rattlejax._solver.driveline_engine.stepper`), the mesh period, the stiffness at the template's stage times
    ``k_tab`` ``(S, stages)`` and step ends ``k_end`` ``(S,)`` (the same every cycle), and the shared time terms."""

    advance: object = eqx.field(static=True)
    period: jax.Array
    rel: jax.Array  # (S, stages) stage times within a cycle
    k_tab: jax.Array
    k_end: jax.Array
    engine: object

    def torque_at(self, start):
        """The engine torque at the stage times of the cycle that starts at ``start`` ``(S, stages)`` (shared)."""
        e = self.engine
        return harmonic_sum((start + self.rel)[..., None], 0.0, e.amplitudes, e.phases, e.fundamental)


def cycle_setup(model, tmpl, shared, atol_rel, rtol, redo_rtol, *, capacity: int, max_redo_steps: int,
                max_passes: int, smooth, method: str, time_poly=None, tangents: int = 0,
                quadrature: bool = False) -> CycleSetup:
    """The :class:`CycleSetup` of the stacked ``model`` on the cycle template ``tmpl`` (traced); ``tangents``,
    ``quadrature``: see :func:`rattlejax._solver.driveline_engine.stepper`."""
    m = members_of(model)
    stiffness, engine, period = shared["stiffness"], shared["engine"], shared["period"]
    tab = _tableau(method)
    atol = tolerances(m, engine, atol_rel, rtol)
    advance = stepper(m, atol, rtol, redo_rtol, stiffness=stiffness, engine=engine, period=period,
                      mode=model.params.damping_mode, smooth=smooth, tab=tab, capacity=capacity,
                      max_redo_steps=max_redo_steps, max_passes=max_passes, time_poly=time_poly, tangents=tangents,
                      quadrature=quadrature)
    rel = tmpl["t0"][:, None] + tmpl["h"][:, None] * jnp.asarray(tab[0])[None, :]
    ends = tmpl["t0"] + tmpl["h"]
    # Eq. 8 is continuous: either side of a kink will do
    return CycleSetup(advance, period, rel, stiffness(rel, period), stiffness(ends - 1e-12 * period, period), engine)


def _stream(model, y0, tmpl, shared, observer, obs0, atol_rel, rtol, redo_rtol, first, n_cycles, *,
            capacity: int, max_redo_steps: int, max_passes: int, smooth, method: str, spc: int, time_poly=None,
            quadrature: bool = False):
    s = cycle_setup(model, tmpl, shared, atol_rel, rtol, redo_rtol, capacity=capacity, max_redo_steps=max_redo_steps,
                    max_passes=max_passes, smooth=smooth, method=method, time_poly=time_poly, quadrature=quadrature)
    B = y0.shape[0]
    pitch = model.params.pitch

    def cycle(carry, n):
        eng, obs = carry
        start = n * s.period
        te_tab = s.torque_at(start)
        e = pair_error(pitch, n, B)
        e_next = pair_error(pitch, n + 1, B)

        def step(carry, x):
            eng, obs = carry
            eng = s.advance(eng, start + x["t0"], x["h"], e, x["k"], x["te"])
            j = x["sample"]
            e_end = jnp.where(j == spc, e_next, e)  # the end of the cycle is the next cycle's start
            obs = observer(obs, eng[0], e_end, x["k_end"], n * spc + j, j > 0)
            return (eng, obs), None

        xs = dict(t0=tmpl["t0"], h=tmpl["h"], k=s.k_tab, te=te_tab, sample=tmpl["sample"], k_end=s.k_end)
        return jax.lax.scan(step, (eng, obs), xs)[0], None

    # the horizon is traced (a loop of dynamic length): a run of another length does not recompile
    eng, obs = jax.lax.fori_loop(0, n_cycles, lambda i, carry: cycle(carry, first + i)[0], (init_carry(y0, quadrature),
                                                                                        obs0))
    y, code, redone, nsub, grazed, pmax = eng
    return jnp.stack(y[:6], axis=-1), code, redone, nsub, grazed, pmax[None], obs


_stream_jit = eqx.filter_jit(_stream)


def _stream_sharded(n_dev, observer, obs0, statics, model_static):
    """``_stream`` over ``n_dev`` device shares (the members' array leaves split, the observer naming its member
    axes with ``member_axes``); cached per observer structure, model structure and static sizes."""
    obs_axes, acc_axes = observer.member_axes(obs0)
    key = ("driveline_stream", jax.tree_util.tree_structure(observer), jax.tree_util.tree_structure(obs0),
           str(jax.tree_util.tree_leaves(obs_axes, is_leaf=lambda x: x is None)),
           str(jax.tree_util.tree_leaves(acc_axes, is_leaf=lambda x: x is None)), statics, model_static)

    def make():
        def share(model_arrays, y0, tmpl, shared, observer, obs0, atol_rel, rtol, redo_rtol, first, n_cycles):
            return _stream(eqx.combine(model_arrays, model_static), y0, tmpl, shared, observer, obs0, atol_rel, rtol,
                           redo_rtol, first, n_cycles, **dict(statics))
        return share

    return cached_sharded(key, make, n_dev, (0, 0, None, None, obs_axes, acc_axes, None, None, None, None, None),
                          (0, 0, 0, 0, 0, "max", acc_axes))


def stream_settings(model, n_cycles, samples_per_cycle, engine: dict, *, member_split: bool,
                    quadrature: bool = False):
    """Validate a streamed run's settings (host side, naming the bad one) and lay out its cycle template:
    ``(B, n_dev, statics, tmpl, shared, tolerances)``. ``engine``: ``steps_per_mesh``, ``rtol``, ``redo_rtol``,
    ``atol``, ``capacity``, ``max_redo_steps``, ``method``, ``devices`` (absent keys take
    :func:`stream_driveline`'s defaults); ``member_split``: whether the members may be split across devices."""
    if not isinstance(model, Driveline3DOF):
        raise ValueError(f"model = {type(model).__name__} is not supported: allowed a stacked Driveline3DOF")
    unknown = sorted(set(engine) - set(_ENGINE_DEFAULTS))
    if unknown:
        raise ValueError(f"engine setting(s) {unknown} unknown: allowed {sorted(_ENGINE_DEFAULTS)}")
    o = {**_ENGINE_DEFAULTS, **{key: v for key, v in engine.items() if v is not None}}
    check_int("n_cycles", n_cycles, lower=1)
    spc = check_int("samples_per_cycle", samples_per_cycle, lower=1)
    redo_rtol = check_settings(o["steps_per_mesh"], o["rtol"], o["atol"], o["redo_rtol"], o["max_redo_steps"],
                               o["method"])
    B = int(model.params.inertia1.shape[0])
    stiffness, engine_torque, period = shared_terms(model)
    # every kink and rounding-band edge of k(t) a step end: on each step k is one polynomial
    starts, hs, sample = cycle_template(float(period), piece_phases(stiffness), spc, o["steps_per_mesh"])
    tmpl = dict(t0=jnp.asarray(starts), h=jnp.asarray(hs), sample=jnp.asarray(sample, jnp.int32))
    shared = dict(stiffness=stiffness, engine=engine_torque, period=jnp.asarray(period))
    n_dev = member_devices(B, o["devices"], equal_shares=True) if member_split else 1
    b_share = B // n_dev
    capacity = default_redo_capacity(b_share) if o["capacity"] is None else check_int("capacity", o["capacity"],
                                                                                      lower=1)
    capacity = min(capacity, b_share)
    statics = (("capacity", capacity), ("max_redo_steps", int(o["max_redo_steps"])),
               ("max_passes", max(1, -(-b_share // capacity)) + 1), ("smooth", smoothing_flags(model)),
               ("method", o["method"]), ("spc", spc), ("quadrature", bool(quadrature)),
               ("time_poly", polynomial_degrees(stiffness, engine_torque, float(np.max(hs)))))
    tol = lambda v: jnp.asarray(float(v))  # noqa: E731
    return B, n_dev, statics, tmpl, shared, (tol(o["atol"]), tol(o["rtol"]), tol(redo_rtol))


_ENGINE_DEFAULTS = dict(steps_per_mesh=32, rtol=1e-8, redo_rtol=None, atol=1.0, capacity=None, max_redo_steps=4000,
                        method="dopri8", devices=None)


def stream_driveline(model: Driveline3DOF, y0, n_cycles: int, observer, obs0, *, samples_per_cycle: int,
                     first_cycle: int = 0, steps_per_mesh: int = 32, rtol: float = 1e-8,
                     redo_rtol: float | None = None, atol: float = 1.0, capacity: int | None = None,
                     max_redo_steps: int = 4000, method: str = "dopri8", devices: int | None = None,
                     force_integrals: bool = False):
    """Run the ``B`` members of a stacked :class:`rattlejax.Driveline3DOF` from the start of mesh cycle
    ``first_cycle`` (time ``first_cycle T_z``) over ``n_cycles`` mesh cycles (both traced: a continuation or a
    run of another length does not recompile) with the driveline engine, calling ``observer`` after every step.

    Args:
        model: stacked members (as :func:`rattlejax.solve_driveline_ensemble`); y0: states ``(B, 6)``.
        observer: an ``eqx.Module`` ``(obs, y, e, k, sample_index, is_sample) -> obs`` (``y`` a tuple of six
            ``(B,)`` arrays, ``e`` ``(B,)`` the transmission error at the step end, ``k`` the stiffness there,
            ``sample_index = n * samples_per_cycle + j`` for the step ending on sample ``j`` of cycle ``n``);
            ``obs0`` its initial carry. With a ``member_axes(obs0)`` method (the member axis of its own array
            leaves and of ``obs0``'s) the members are split across ``devices``; without, one device.
        samples_per_cycle: sample times per mesh cycle (every one a step end; >= 1).
        steps_per_mesh, rtol, redo_rtol, atol, capacity, max_redo_steps, method: as
            :func:`rattlejax.solve_driveline_ensemble` (``capacity`` per device share).
        devices: local devices (default all, at least 64 members each, equal shares).
        force_integrals: the observer's ``y`` also holds ``int F dt`` and ``int F^2 dt`` of the mesh force from the
            run's start (two more ``(B,)`` arrays after the six states), integrated by the engine's own steps, which
            resolve the impacts (a sampled mean or RMS aliases pulses shorter than the sample spacing); the steps
            and states are those of a run without them.

    Returns:
        ``(ys, code, redone, redo_steps, grazed, passes_max, obs)``: final states ``(B, 6)`` (as the engine left them; a
        failed member's last good state), the engine's per-member bit flags and counters
        (:class:`rattlejax._solver.driveline_engine.DrivelineResult`), and the observer's carry.
    """
    b, n_dev, statics, tmpl, shared, tol = stream_settings(
        model, n_cycles, samples_per_cycle, dict(steps_per_mesh=steps_per_mesh, rtol=rtol, redo_rtol=redo_rtol,
                                                 atol=atol, capacity=capacity, max_redo_steps=max_redo_steps,
                                                 method=method, devices=devices),
        member_split=hasattr(observer, "member_axes"), quadrature=force_integrals)
    y0 = jnp.broadcast_to(jnp.asarray(y0, dtype=float), (b, 6))
    args = (y0, tmpl, shared, observer, obs0) + tol + (jnp.asarray(first_cycle), jnp.asarray(n_cycles, jnp.int32))
    if n_dev == 1:
        ys, code, redone, nsub, grazed, pmax, obs = _stream_jit(model, *args, **dict(statics))
    else:
        model_arrays, model_static = eqx.partition(model, eqx.is_array)
        run, place = _stream_sharded(n_dev, observer, obs0, statics, model_static)
        ys, code, redone, nsub, grazed, pmax, obs = run(*place((model_arrays,) + args))
    return ys, code, redone, nsub, grazed, pmax.reshape(()), obs


__all__ = ["CycleSetup", "cycle_setup", "cycle_template", "stream_driveline", "stream_settings"]
