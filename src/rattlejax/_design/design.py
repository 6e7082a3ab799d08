"""Clutch (or any parameter) design: minimise the rattle intensity within bounds, and the grid search to compare.

The optimiser is scipy's L-BFGS-B fed with the exact gradient from :func:`rattlejax.sensitivity`'s jitted
value-and-gradient: box bounds are native to it (optimistix, which diffrax already brings in, has no bound
constraints, and a sigmoid reparametrisation converges slowly onto an optimum that sits on a bound, which
rattle optima often do).
"""

from __future__ import annotations

import dataclasses
import itertools

import jax.numpy as jnp
import numpy as np

from .objective import RattleObjective
from .._paths import check_points
from .._solver.batching import pad_rows
from .._solver.solve import SolverSettings
from .sensitivity import _check_params, _value_and_grad, _values, resolve_mode
from .._validation import check_int


@dataclasses.dataclass(frozen=True)
class DesignResult:
    """Outcome of :func:`minimise_rattle` or :func:`grid_search`.

    Attributes:
        params: parameter paths; x: the best point ``(n_params,)``; value: rattle intensity there.
        evaluations: objective (and gradient) evaluations; history: ``(n_eval, n_params + 1)`` rows
            ``(x..., value)`` in evaluation order; success / message: from the optimiser (grid: always True).
        gradient: at ``x`` (optimiser only; components at an active bound need not vanish).
    """

    params: tuple[str, ...]
    x: np.ndarray
    value: float
    evaluations: int
    history: np.ndarray
    success: bool
    message: str
    gradient: np.ndarray | None = None

    def __str__(self) -> str:
        xs = ", ".join(f"{p} = {v:.6g}" for p, v in zip(self.params, self.x))
        return f"{xs}: rattle intensity {self.value:.6g} after {self.evaluations} evaluations ({self.message})"


def _check_bounds(params, bounds):
    if isinstance(bounds, tuple) and len(bounds) == 2 and np.isscalar(bounds[0]):
        bounds = [bounds]
    bounds = [tuple(map(float, b)) for b in bounds]
    if len(bounds) != len(params):
        raise ValueError(f"bounds has {len(bounds)} pairs; one (low, high) pair is needed per parameter {params}")
    for p, (lo, hi) in zip(params, bounds):
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ValueError(f"bounds for {p} = ({lo}, {hi}) must be finite with low < high")
    return bounds


def minimise_rattle(model, params, bounds, *, x0=None, objective: RattleObjective | None = None,
                    max_iterations: int = 30, tolerance: float = 1e-6,
                    settings: SolverSettings | None = None, mode: str = "auto") -> DesignResult:
    """Minimise the rattle intensity over ``params`` within box ``bounds`` (L-BFGS-B with AD gradients).

    Args:
        model: the base design.
        params: path(s), e.g. ``("clutch.k1", "clutch.hysteresis")``.
        bounds: one ``(low, high)`` per parameter; every value inside is validated before any compilation.
        x0: start (default: the model's current values, clipped into the bounds).
        objective: :class:`RattleObjective`.
        max_iterations: L-BFGS-B iterations; tolerance: its relative decrease tolerance (``ftol``).
        settings: :class:`rattlejax.SolverSettings` of the solves (given, it replaces ``objective``'s).
        mode: how the gradients are taken, as in :func:`rattlejax.sensitivity` (``"auto"``: forward mode for up
            to four parameters, three times faster per evaluation there and half the compile time).

    A gradient optimiser finds a local minimum; compare with :func:`grid_search` (the gear/NVH tutorial
    and the sensitivity notebook do).
    """
    from scipy.optimize import minimize

    objective = (RattleObjective() if objective is None else objective).with_settings(settings)
    params, current = _check_params(model, params)
    mode = resolve_mode(mode, len(params))
    bounds = _check_bounds(params, bounds)
    max_iterations = check_int("max_iterations", max_iterations, lower=1)
    check_points(model, params, np.array(list(itertools.product(*bounds))))
    lo, hi = np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds])
    start = np.clip(current if x0 is None else np.asarray(x0, dtype=float), lo, hi)
    static = objective.static(model, adjoint="forward" if mode == "forward" else "recursive")
    numbers = objective.numbers()
    scale = hi - lo  # optimise in unit-box coordinates: the parameters differ by orders of magnitude
    history, gradients = [], []

    def fun(u):
        x = lo + scale * u
        value, grad, ok = _value_and_grad(model, params, jnp.asarray(x), static, numbers, mode)
        value, grad = float(value), np.asarray(grad)
        gradients.append(grad)
        if not bool(ok):
            value, grad = np.inf, np.zeros_like(grad)
        history.append(np.concatenate([x, [value]]))
        return value, grad * scale

    res = minimize(fun, (start - lo) / scale, jac=True, method="L-BFGS-B", bounds=[(0.0, 1.0)] * len(params),
                   options=dict(maxiter=max_iterations, ftol=tolerance))
    hist = np.array(history)
    best = int(np.argmin(hist[:, -1]))
    return DesignResult(params, hist[best, :-1], float(hist[best, -1]), len(history), hist, bool(res.success),
                        str(res.message), gradients[best])


def grid_search(model, params, grids, *, objective: RattleObjective | None = None,
                batch: int = 64, settings: SolverSettings | None = None) -> DesignResult:
    """Evaluate the rattle intensity on the cartesian product of ``grids`` (one 1-d array per parameter),
    ``batch`` points per vmapped call, and return the best point (``history`` holds every point);
    ``settings`` as in :func:`minimise_rattle`."""
    objective = (RattleObjective() if objective is None else objective).with_settings(settings)
    params, _ = _check_params(model, params)
    if len(params) == 1 and np.ndim(grids[0]) == 0:
        grids = [grids]
    grids = [np.atleast_1d(np.asarray(g, dtype=float)) for g in grids]
    if len(grids) != len(params):
        raise ValueError(f"grids has {len(grids)} arrays; one is needed per parameter {params}")
    points = np.array(list(itertools.product(*grids)))
    check_points(model, params, points)
    static, numbers = objective.static(model), objective.numbers()
    batch = check_int("batch", batch, lower=1)
    batch = min(batch, len(points))
    values = []
    for i in range(0, len(points), batch):
        chunk = points[i:i + batch]
        pad = pad_rows(chunk, batch)  # one compiled batch width for every chunk
        out, ok = _values(model, params, jnp.asarray(pad), static, numbers)
        out = np.where(np.asarray(ok), np.asarray(out), np.inf)
        values.append(out[: len(chunk)])
    values = np.concatenate(values)
    best = int(np.argmin(values))
    hist = np.concatenate([points, values[:, None]], axis=1)
    return DesignResult(params, points[best], float(values[best]), len(points), hist, True, "grid")
