"""Multistability over a parameter: how many attractors each parameter point has, from a grid of initial states.

Method: :func:`rattlejax.basins` at every value of one parameter, each value's members then classified and grouped
as in :func:`rattlejax.basins`. For an Eq. 7 model in the affine engine's scope whose phases start on mesh cycles
(``engine = "auto"``, the default) every value's members run on the exact affine engine
(:mod:`rattlejax._dynamics.basins_affine`, one compiled program for all values of one grid size); otherwise all
(value, initial state, initial phase) members of a batch run in one vmapped diffrax solve (the models are vmapped
with the members). A value is "multistable" when its grid reaches more than
one attractor. What counts as one attractor follows :mod:`rattlejax._dynamics.basins`: distinct periodic
orbits are told apart by their Poincare cycles, members without a period are one "aperiodic" group per impact
class, so two coexisting chaotic attractors count once, and a long chaotic transient beside a periodic orbit
counts as a second attractor (lengthen ``transient`` to tell a transient from an attractor). A regime map that
reports one regime per parameter point (the end state of one run) cannot see any of this.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._models.model_base import AbstractRattleModel
from .._paths import check_points
from .._validation import check_int, check_positive, finite_float
from .basins import Attractor, basins_engine, classify_members, sample_from
from .basins_affine import affine_basin_members
from .continuation import parameter_setter


@dataclasses.dataclass(frozen=True)
class MultistabilityMap:
    """Attractors per parameter value (arrays of leading shape ``(n_values,)``).

    Attributes:
        param: the parameter's name.
        values: the parameter values, shape ``(n_values,)``.
        n_attractors: attractors found per value (an aperiodic group counts as one).
        multistable: ``n_attractors > 1`` per value.
        attractors: per value, the :class:`rattlejax.Attractor` tuple by decreasing basin fraction.
        failed: failed members per value.
        n_members: members per value (grid points times phases).
        engine: the engine that sampled the members (``"affine"`` or ``"diffrax"``; :func:`multistability`'s
            ``engine``).
    """

    param: str
    values: np.ndarray
    n_attractors: np.ndarray
    multistable: np.ndarray
    attractors: tuple[tuple[Attractor, ...], ...]
    failed: np.ndarray
    n_members: int
    engine: str = "diffrax"

    def fractions(self) -> list[dict[str, float]]:
        """Per value, ``{attractor name: basin fraction}``; several periodic attractors with one name are
        numbered (``"period 12, double-sided #2"``)."""
        out = []
        for atts in self.attractors:
            d: dict[str, float] = {}
            for a in atts:
                name, k = a.name, 2
                while name in d:
                    name, k = f"{a.name} #{k}", k + 1
                d[name] = a.fraction
            out.append(d)
        return out

    def summary(self) -> str:
        lines = [f"attractors against {self.param} ({self.n_members} initial conditions per value, {self.engine} "
                 f"engine)"]
        for v, n, atts in zip(self.values, self.n_attractors, self.attractors):
            flag = "multistable" if n > 1 else "single"
            lines.append(f"  {self.param} = {v:.6g}: {n} ({flag}): "
                         + "; ".join(f"{a.name} {100 * a.fraction:.0f} %" for a in atts))
        return "\n".join(lines)

    def plot(self, path=None, axes=None):
        """Two panels: the number of attractors per value (multistable values marked), and the basin fraction of
        each attractor kind (stacked). Returns the axes."""
        from .._analysis.plots import plot_attractor_counts

        return plot_attractor_counts(self.values, self.n_attractors, self.multistable, self.fractions(), self.param,
                                     path=path, axes=axes)


@eqx.filter_jit
def _run_batch(models, y0s, t0s, rtol, atol, transient_cycles: int, n_cycles: int, spc: int, max_steps: int):
    """One vmapped batch of (model, initial state, start time) members."""

    def member(m, y, t0):
        ts, ys_, res = sample_from(m, y, t0, transient_cycles, n_cycles, rtol, atol, spc, max_steps)
        defl = jax.vmap(m.mesh_deflection)(ts, ys_)
        rate = jax.vmap(lambda t, q: jax.jvp(lambda s: m.mesh_deflection(t, s), (q,), (m.vector_field(t, q),))[1])(
            ts, ys_)
        return ts, ys_[::spc], defl, rate, res

    return eqx.filter_vmap(member)(models, y0s, t0s)


def multistability(
    model: AbstractRattleModel,
    param,
    values,
    x_values,
    y_values,
    *,
    components: tuple[int, int] = (0, 1),
    phases=None,
    transient: float = 100.0,
    window: float = 6.0,
    rtol: float = 1e-8,
    atol: float = 1e-8,
    period_rtol: float = 1e-4,
    batch: int = 256,
    samples_per_cycle: int = 32,
    max_steps: int = 50_000_000,
    engine: str = "auto",
) -> MultistabilityMap:
    """Attractors and basin fractions at every value of ``param`` (method: module docstring).

    Args:
        model: a rattlejax model.
        param: a parameter path (``"eta"``, ``"zeta"``), ``"B1"``/``"B2"`` or a callable ``(model, value) -> model``.
        values: the parameter values, shape ``(n_values,)``.
        x_values, y_values, components, phases, transient, window, rtol, atol, period_rtol, samples_per_cycle, max_steps: the grid of initial conditions and the classification, as in :func:`rattlejax.basins`
            (the same for every value; the rest state of each value's model supplies the other components).
        batch: members per vmapped solve (diffrax: values times grid points are batched together; affine: the
            members of one value, in chunks of ``batch``); one compilation.
        engine: ``"auto"`` (default), ``"affine"`` or ``"diffrax"``, as in :func:`rattlejax.basins`, decided for
            the model at every value (``"auto"`` keeps diffrax when one value is out of the affine engine's scope).

    Returns:
        :class:`MultistabilityMap`.
    """
    if not isinstance(model, AbstractRattleModel):
        raise ValueError(f"model = {type(model).__name__} must be a rattlejax model (e.g. GearRattle1DOF)")
    vals = np.atleast_1d(np.asarray(values, dtype=float))
    if vals.ndim != 1 or vals.size == 0 or not np.all(np.isfinite(vals)):
        raise ValueError("values must be a non-empty 1-d sequence of finite parameter values")
    setter = parameter_setter(param)
    name = param if isinstance(param, str) else getattr(param, "__name__", "param")
    check_points(model, [setter], vals[:, None])  # every value on the host, before compiling
    members = [setter(model, v) for v in vals]
    xs = np.atleast_1d(np.asarray(x_values, dtype=float))
    ys = np.atleast_1d(np.asarray(y_values, dtype=float))
    if xs.ndim != 1 or ys.ndim != 1 or xs.size == 0 or ys.size == 0:
        raise ValueError("x_values and y_values must be non-empty 1-d sequences")
    n_state = len(model.state_names)
    i = check_int("components[0]", components[0], lower=0, upper=n_state - 1)
    j = check_int("components[1]", components[1], lower=0, upper=n_state - 1)
    if i == j:
        raise ValueError(f"components = {components} must name two different state components")
    transient, window = finite_float("transient", transient), finite_float("window", window)
    for k, v in (("transient", transient), ("window", window), ("rtol", rtol), ("atol", atol),
                 ("period_rtol", period_rtol)):
        check_positive(k, v)
    batch = check_int("batch", batch, lower=1)
    spc = check_int("samples_per_cycle", samples_per_cycle, lower=2)
    phase_list = np.zeros(1) if phases is None else np.atleast_1d(np.asarray(phases, dtype=float))
    if not np.all((phase_list >= 0) & (phase_list < 1)):
        raise ValueError(f"phases = {phases!r} is out of range: allowed 0 <= phase < 1 (excitation periods)")
    if phases is not None and transient < 1.0:
        raise ValueError(f"transient = {transient!r} is out of range: allowed transient >= 1 with phases")
    exc = [float(m.excitation_period) for m in members]
    mesh = [float(m.mesh_period) for m in members]
    ratio = exc[0] / mesh[0]
    if not np.allclose(np.array(exc) / np.array(mesh), ratio, rtol=1e-9):
        raise ValueError(f"param = {name!r} changes the number of mesh periods per excitation period; the members of "
                         "one batch share the sampling")
    transient_cycles = int(math.ceil(transient * ratio - 1e-9))
    n_cycles = max(4, int(math.ceil(window * ratio - 1e-9)))
    max_period = n_cycles // 2 - 1
    shift = int(round(ratio)) if abs(ratio - round(ratio)) < 1e-9 else 1

    used, starts = basins_engine(members, engine, phase_list, ratio)

    gp, gx, gy = np.meshgrid(phase_list, xs, ys, indexing="ij")
    per_value = gx.size
    y0 = np.concatenate([np.tile(np.asarray(m.rest_state()), (per_value, 1)) for m in members])
    y0[:, i] = np.tile(gx.ravel(), vals.size)
    y0[:, j] = np.tile(gy.ravel(), vals.size)
    if used == "affine":
        member_starts = starts[np.repeat(np.arange(phase_list.size), xs.size * ys.size)]
        runs = [affine_basin_members(m, y0[k * per_value : (k + 1) * per_value], member_starts, transient_cycles,
                                     n_cycles, spc, batch) for k, m in enumerate(members)]
        return _classified(name, vals, members, runs, per_value, max_period, period_rtol, shift, used)
    v_of = np.repeat(vals, per_value)
    t0 = np.concatenate([gp.ravel() * e for e in exc])
    total = y0.shape[0]
    size = min(batch, total)
    pad = (-total) % size
    y0 = np.concatenate([y0, np.repeat(y0[-1:], pad, axis=0)])
    t0 = np.concatenate([t0, np.repeat(t0[-1:], pad)])
    v_of = np.concatenate([v_of, np.repeat(v_of[-1:], pad)])
    f = lambda v: jnp.asarray(v, dtype=float)
    outs = []
    for s in range(0, total + pad, size):
        models = eqx.filter_vmap(lambda v: setter(model, v))(f(v_of[s : s + size]))
        out = _run_batch(models, f(y0[s : s + size]), f(t0[s : s + size]), f(rtol), f(atol), transient_cycles,
                         n_cycles, spc, max_steps)
        outs.append([np.asarray(a) for a in out])
    sampled = [np.concatenate([o[k] for o in outs])[:total] for k in range(5)]
    runs = [tuple(a[k * per_value : (k + 1) * per_value] for a in sampled) for k in range(vals.size)]
    return _classified(name, vals, members, runs, per_value, max_period, period_rtol, shift, used)


def _classified(name, vals, members, runs, per_value, max_period, period_rtol, shift, used) -> MultistabilityMap:
    """Classify each value's sampled members ``(ts, poincare, deflection, rate, code)`` into attractors."""
    atts, n_att, failed = [], [], []
    for m, (ts, poincare, defl, rate, res) in zip(members, runs):
        labels, _, _, _, _, a = classify_members(ts, poincare, defl, rate, res, np.asarray(m.backlash_gap),
                                                 max_period=max_period, period_rtol=period_rtol, shift=shift)
        atts.append(a)
        n_att.append(len(a))
        failed.append(int((labels < 0).sum()))
    n_att = np.array(n_att)
    return MultistabilityMap(name, vals, n_att, n_att > 1, tuple(atts), np.array(failed), per_value, used)


__all__ = ["MultistabilityMap", "multistability"]
