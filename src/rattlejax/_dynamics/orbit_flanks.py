"""Where a periodic orbit runs relative to the two tooth flanks: impact class and the distance to grazing.

The mesh deflection ``d(t)`` of an orbit (Eq. 5: drive-flank contact for ``d > 0``, back-flank contact for
``d < -eta``) is sampled densely over one period. Two signed margins describe the orbit:

- ``drive_margin = max_t d(t)``: positive when the orbit enters drive-flank contact, negative when it never
  reaches the drive flank;
- ``back_margin = max_t (-eta - d(t))``: positive when it enters back-flank contact.

A margin crossing zero along a branch of orbits is a grazing bifurcation (the orbit touches a flank with zero
relative velocity; di Bernardo et al., *Piecewise-smooth Dynamical Systems*, 2008, ch. 7): the contact pattern,
and with it the orbit's impact class, changes there, and the Floquet multipliers (computed from the one-sided
pieces of the flow) are not defined at the crossing itself. The extremes are the largest (smallest) sample refined
by the parabola through it and its neighbours (sample spacing ``h``: error ``O(h^3)``; a kink keeps the
sample).
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._paths import setter as _setter
from .._solver.solve import SolveConfig, SolverSettings, solve_traced
from .._validation import check_int
from .periodic_orbit import orbit_settings


@dataclasses.dataclass(frozen=True)
class OrbitFlanks:
    """Flank margins of periodic orbits (leading axis ``(n_values,)`` for a vmapped orbit).

    Attributes:
        drive_margin: ``max d`` over the period (model length unit; > 0: drive-flank contact), shape ``(...)``.
        back_margin: ``max (-eta - d)`` (> 0: back-flank contact), shape ``(...)``.
        min_deflection: ``min d`` (> 0: the teeth never separate), shape ``(...)``.
        impact_class: 0 none, 1 single-sided, 2 double-sided (as :data:`rattlejax.IMPACT_CLASSES`), shape ``(...)``.
        ts: sample times over one period, shape ``(..., n_samples)``.
        ys: the orbit's states at ``ts``, shape ``(..., n_samples, n_state)``.
        success: the solve succeeded, shape ``(...)``.
    """

    drive_margin: np.ndarray
    back_margin: np.ndarray
    min_deflection: np.ndarray
    impact_class: np.ndarray
    ts: np.ndarray
    ys: np.ndarray
    success: np.ndarray

    @property
    def rattles(self) -> np.ndarray:
        """The orbit has impacts (impact class 1 or 2), shape ``(...)``."""
        return np.asarray(self.impact_class) > 0


def flank_margins_traced(model, y0, t0, period, rtol, atol, n_samples: int, config: SolveConfig):
    """Traced: ``(drive_margin, back_margin, min_deflection, ts, ys, ok)`` of the orbit through ``y0`` at ``t0``
    (``n_samples + 1`` samples over ``[t0, t0 + period]``; ``config.save_final`` must be ``False``)."""
    ts = t0 + period * jnp.arange(n_samples + 1, dtype=jnp.result_type(period)) / n_samples
    sol = solve_traced(model, y0, t0, t0 + period, rtol, atol, ts, None, config)
    d = jax.vmap(model.mesh_deflection)(sol.ts, sol.ys)
    gap = model.backlash_gap
    d_max, d_min = _vertex(d), -_vertex(-d)
    return d_max, -gap - d_min, d_min, sol.ts, sol.ys, sol.result == 0


def _vertex(d):
    """The largest value of the periodic samples ``d`` (first = last sample), refined by the parabola through
    the largest sample and its two neighbours: error ``O(h^3)`` instead of ``O(h^2)`` for a smooth maximum."""
    x = d[:-1]
    i = jnp.argmax(x)
    a, b, c = x[i - 1], x[i], x[(i + 1) % x.shape[0]]
    curv = a - 2 * b + c
    # the vertex value b - (c - a)^2 / (8 curv) of the parabola; a kink (curv ~ 0 or > 0) keeps the sample
    refined = b - (c - a) ** 2 / (8 * jnp.where(curv < 0, curv, -1.0))
    return jnp.where(curv < 0, jnp.maximum(refined, b), b)


def impact_class_of(drive_margin, back_margin, min_deflection) -> np.ndarray:
    """Impact class from the margins: double-sided when the back flank is reached, single-sided when the drive
    flank is reached and left again, none otherwise (always in contact, or floating in the gap)."""
    drive, back = np.asarray(drive_margin) > 0, np.asarray(back_margin) > 0
    return np.where(back, 2, np.where(drive & (np.asarray(min_deflection) < 0), 1, 0))


@eqx.filter_jit
def _margins_jit(models, y0s, t0s, periods, rtol, atol, *, n_samples, config, batched):
    one = lambda m, y, t0, p: flank_margins_traced(m, y, t0, p, rtol, atol, n_samples, config)
    if batched:
        return eqx.filter_vmap(one)(models, y0s, t0s, periods)
    return one(models, y0s, t0s, periods)


def orbit_flanks(model, orbit, *, param=None, samples_per_mesh: int = 64,
                 solver: SolverSettings | str | None = None, rtol: float | None = None, atol: float | None = None,
                 max_steps: int | None = None) -> OrbitFlanks:
    """Flank margins and impact class of the orbits in ``orbit`` (method: module docstring).

    Args:
        model: the model the orbit was found for (for a vmapped orbit: the base model, before the parameter was
            set).
        orbit: a :class:`rattlejax.PeriodicOrbit` (single or vmapped).
        param: the parameter path or setter of a vmapped orbit (default ``orbit.param``, when it is a path).
        samples_per_mesh: samples per mesh period (default 64).
        solver: :class:`rattlejax.SolverSettings` (or a method name) of the solve over one period from
            ``orbit.y0``; ``None`` (default): tsit5 at 1e-10, as in :func:`rattlejax.periodic_orbit`.
        rtol, atol, max_steps: given, they override the settings' fields.

    Returns:
        :class:`OrbitFlanks`, with the orbit's leading axis.
    """
    n_per = check_int("samples_per_mesh", samples_per_mesh, lower=4)
    settings = orbit_settings(solver, rtol=rtol, atol=atol, max_steps=max_steps)
    batched = orbit.values is not None
    if batched:
        setter = _setter(param if param is not None else orbit.param)
        models = eqx.filter_vmap(lambda v: setter(model, v))(jnp.asarray(orbit.values, dtype=float))
        mesh = float(np.min(np.asarray(models.mesh_period)))
    else:
        models, mesh = model, float(model.mesh_period)
    periods = np.asarray(orbit.period, dtype=float)
    n_mesh = int(math.ceil(float(np.max(periods)) / mesh - 1e-9))
    n_samples = n_per * max(n_mesh, 1)
    config = SolveConfig(solver=settings.method, n_cycles=n_mesh + 3, save_final=False,
                         max_steps=settings.max_steps)
    y0 = np.where(np.isfinite(orbit.y0), orbit.y0, 0.0)
    f = lambda v: jnp.asarray(v, dtype=float)
    drive, back, low, ts, ys, ok = (np.asarray(a) for a in _margins_jit(
        models, f(y0), f(orbit.t0), f(periods), f(settings.rtol), f(settings.atol), n_samples=n_samples, config=config,
        batched=batched))
    return OrbitFlanks(drive, back, low, impact_class_of(drive, back, low), ts, ys, ok)


__all__ = ["OrbitFlanks", "flank_margins_traced", "impact_class_of", "orbit_flanks"]
