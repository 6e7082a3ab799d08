"""Gradients of the rattle intensity with respect to physical parameters, checked by central differences.

Layers: :func:`sensitivity` and :func:`sensitivity_sweep` validate on the host and convert; a jitted function of
the stacked parameter values does the work (so new values or tolerances do not recompile); underneath,
:func:`rattlejax._design.objective.objective_traced` solves one model.
"""

from __future__ import annotations

import dataclasses
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .objective import RattleObjective, objective_traced
from .._analysis.plots import plot_sensitivity_curve
from .._kernels.stiffness import SatoStiffness
from .._paths import check_points, check_tree, get_path, set_path
from .._solver.solve import SolverSettings
from .._validation import check_choice, check_int, check_positive

MODES = ("auto", "reverse", "forward")
#: ``mode = "auto"`` differentiates in forward mode up to this many parameters and in reverse mode above. Measured
#: (2-core CPU, tolerance 1e-9, best of 2 after the first call; first calls in brackets): Eq. 7, one parameter
#: 0.12 s forward (7 s) against 0.44 s reverse (19 s), three 0.16 s (7 s) against 0.56 s (22 s), seven (smoothed
#: kinks) 0.97 s (12 s) against 0.61 s (25 s); Eq. 3, two parameters 0.42 s (11 s) against 0.56 s (27 s), twelve
#: 0.91 s (15 s) against 0.82 s (31 s). Forward mode compiles in half the time at every size
FORWARD_MAX_PARAMS = 4


def resolve_mode(mode: str, n_params: int) -> str:
    """The differentiation mode of ``mode`` (``"auto"``, ``"reverse"`` or ``"forward"``) for ``n_params``
    parameters: ``"auto"`` is forward for at most :data:`FORWARD_MAX_PARAMS` parameters, reverse above."""
    check_choice("mode", mode, MODES)
    if mode != "auto":
        return mode
    return "forward" if n_params <= FORWARD_MAX_PARAMS else "reverse"


def _with_values(model, paths, values):
    for i, path in enumerate(paths):
        model = set_path(model, path, values[..., i])
    return model


def _value_and_grad_one(model, paths, values, static, numbers, mode):
    """Value, gradient (shape ``(n_params,)``) and ok flag of one model at ``values``."""
    f = lambda v: objective_traced(_with_values(model, paths, v), static, numbers)
    if mode == "reverse":
        (value, ok), grad = jax.value_and_grad(f, has_aux=True)(values)
        return value, grad, ok
    basis = jnp.eye(values.shape[0], dtype=values.dtype)
    (vals, oks), (tangents, _) = jax.vmap(lambda t: jax.jvp(f, (values,), (t,)))(basis)
    return vals[0], tangents, oks[0]


def _values_one(model, paths, values_batch, static, numbers):
    """Objective values (and ok flags) of one model at a batch of parameter vectors, shape ``(b, n_params)``."""
    return jax.vmap(lambda v: objective_traced(_with_values(model, paths, v), static, numbers))(values_batch)


_value_and_grad = eqx.filter_jit(_value_and_grad_one)
_values = eqx.filter_jit(_values_one)


@eqx.filter_jit
def _batched_value_and_grad(batch, paths, values, static, numbers, mode):
    """:func:`_value_and_grad_one` for each member of a stacked batch of models."""
    return jax.vmap(lambda m: _value_and_grad_one(m, paths, values, static, numbers, mode))(batch)


@eqx.filter_jit
def _batched_values(batch, paths, values_batch, static, numbers):
    """:func:`_values_one` for each member of a stacked batch of models: shape ``(members, b)``."""
    return jax.vmap(lambda m: _values_one(m, paths, values_batch, static, numbers))(batch)


@eqx.filter_jit
def _swept_value_and_grad(model, paths, values_batch, static, numbers, mode):
    """:func:`_value_and_grad_one` of one model at each row of ``values_batch``."""
    return jax.vmap(lambda v: _value_and_grad_one(model, paths, v, static, numbers, mode))(values_batch)


def _perturbations(values, rel_step):
    """The ``2 n`` central-difference points ``p +- h e_i`` (shape ``(2n, n)``) and the steps ``h``:
    ``rel_step |p_i|``, or ``rel_step`` where ``p_i = 0``."""
    h = rel_step * np.where(values == 0, 1.0, np.abs(values))
    return jnp.asarray(np.concatenate([values[None] + np.diag(h), values[None] - np.diag(h)])), h


def _central_difference(out, h):
    """Gradient from the objective at :func:`_perturbations` (last axis ``2n``; any leading member axes)."""
    out, n = np.asarray(out), h.shape[0]
    return (out[..., :n] - out[..., n:]) / (2.0 * h)


@dataclasses.dataclass(frozen=True)
class Sensitivity:
    """Rattle intensity and its gradient, with the central-difference check.

    Single model: ``value`` is a float, ``gradient`` and ``finite_difference`` have shape ``(n_params,)``.
    Ensemble (``realisations > 0``): leading axis ``(n_members,)`` on all three; the ensemble-mean gradient,
    the central difference of the ensemble mean (same realisations, i.e. common random numbers) and their
    standard errors are in :meth:`ensemble_summary`.

    Attributes:
        params: the parameter paths (e.g. ``("clutch.k1",)``).
        at: parameter values where the gradient was taken, shape ``(n_params,)``.
        value: rattle intensity (units of the model's mesh force).
        gradient: d(value)/d(param), by ``mode`` ("reverse": diffrax's checkpointed adjoint through the solve;
            "forward": one jvp per parameter).
        finite_difference: central differences with steps ``fd_step * |param|`` (or ``None``).
        ok: the solver succeeded (per member for ensembles).
    """

    params: tuple[str, ...]
    at: np.ndarray
    value: np.ndarray
    gradient: np.ndarray
    finite_difference: np.ndarray | None
    ok: np.ndarray
    mode: str
    fd_step: float

    @property
    def relative_error(self) -> np.ndarray | None:
        """``|gradient - finite_difference| / |finite_difference|`` per parameter (and member)."""
        if self.finite_difference is None:
            return None
        return np.abs(self.gradient - self.finite_difference) / np.maximum(np.abs(self.finite_difference), 1e-300)

    def ensemble_summary(self, z: float = 1.96) -> dict[str, np.ndarray]:
        """Ensemble mean of the AD gradients and the central difference of the ensemble mean, each with its
        standard error (over the successful members), and whether they agree within ``z`` combined standard
        errors of their per-member difference. In chaotic regimes the per-member AD gradients of a long-time
        average grow like ``exp(lambda T)``: ``ill_conditioned`` is set where their spread exceeds 100 times the
        scale of the central differences, and ``agree`` is then False (the interval would contain anything)."""
        if np.ndim(self.value) == 0:
            raise ValueError("ensemble_summary needs an ensemble sensitivity (realisations > 0)")
        g = self.gradient[self.ok]
        n = g.shape[0]
        se = lambda a: a.std(axis=0, ddof=1) / np.sqrt(n) if n > 1 else np.full(a.shape[1:], np.nan)
        out = {"members": n, "mean_gradient": g.mean(0), "gradient_se": se(g), "gradient_spread": g.std(0, ddof=1)}
        if self.finite_difference is not None:
            fd = self.finite_difference[self.ok]
            diff = g - fd
            # chaos: per-member AD gradients of a long-time average grow like exp(lambda T) (1e20-1e52 measured
            # for Eq. 7 at zeta = 1e-3) and their interval then "contains" anything; say so instead of agreeing
            scale = np.maximum(np.abs(fd.mean(0)), fd.std(0, ddof=1) if n > 1 else 0.0)
            ill = out["gradient_spread"] > 100.0 * np.maximum(scale, 1e-300)
            within = np.abs(diff.mean(0)) <= z * se(diff) + 1e-12 * np.abs(fd.mean(0))
            out.update(fd_of_mean=fd.mean(0), fd_se=se(fd), difference=diff.mean(0), difference_se=se(diff),
                       ill_conditioned=ill, agree=within & ~ill)
        return out

    def __str__(self) -> str:
        return self.text()

    def text(self, tolerance: float | None = None, unit: str = "") -> str:
        """The printed form: value, gradient, central difference and their relative difference per parameter,
        flagged ``DISAGREE`` above ``tolerance`` (default ``AGREEMENT``, 1e-3; the CLI passes its
        ``fd_tolerance``); ``unit``: the rattle intensity's unit, shown after the value."""
        tolerance = AGREEMENT if tolerance is None else float(tolerance)
        u = f" {unit}" if unit else ""
        lines = [f"rattle intensity sensitivity ({self.mode} mode, central differences at {self.fd_step:g} relative)"]
        if np.ndim(self.value) == 0:
            lines.append(f"  value = {float(self.value):.6g}{u}")
            for i, p in enumerate(self.params):
                fd = "" if self.finite_difference is None else (
                    f"   fd {self.finite_difference[i]: .6e}   rel. diff {self.relative_error[i]:.1e}"
                    + ("" if self.relative_error[i] <= tolerance else
                       f"  DISAGREE (> {tolerance:g}: loose solver tolerances, a kink the parameter moves, chaos, "
                       f"or the difference step)"))
                lines.append(f"  d/d {p:<20s} = {self.gradient[i]: .6e}{fd}")
        else:
            s = self.ensemble_summary()
            lines.append(f"  members = {s['members']} (of {len(self.value)}), mean value = {np.nanmean(self.value):.6g}")
            for i, p in enumerate(self.params):
                line = f"  d/d {p:<20s} mean {s['mean_gradient'][i]: .5e} +- {s['gradient_se'][i]:.1e} (spread {s['gradient_spread'][i]:.1e})"
                if "fd_of_mean" in s:
                    line += f"   fd of mean {s['fd_of_mean'][i]: .5e} +- {s['fd_se'][i]:.1e}   agree: {bool(s['agree'][i])}"
                    if s["ill_conditioned"][i]:
                        line += " (ill-conditioned: chaotic members, AD gradients of a time average diverge)"
                lines.append(line)
        return "\n".join(lines)


#: the relative difference between AD and central differences above which the text flags a gradient (the CLI's
#: default ``sensitivity.fd_tolerance``)
AGREEMENT = 1e-3

TIMING_PARAMS = ("nu", "engine.speed", "params.engine.speed", "stiffness.eps_alpha", "params.stiffness.eps_alpha")


def _warn_timing(model, params):
    # only the Eq. 8 trapezoid has kinks that move with these parameters (a constant stiffness has none)
    if not isinstance(model.stiffness, SatoStiffness) or float(model.stiffness.width) > 0:
        return
    moving = [p for p in params if p in TIMING_PARAMS]
    if moving:
        warnings.warn(f"gradient with respect to {moving} with exact Eq. 8 kinks is approximate (~2 %): the "
                      "breakpoints move with it; set stiffness.width > 0 (e.g. 0.02) for an exact gradient",
                      UserWarning, stacklevel=3)


def _check_params(model, params) -> tuple[tuple[str, ...], np.ndarray]:
    if isinstance(params, str):
        params = (params,)
    params = tuple(params)
    if not params:
        raise ValueError("params is empty: name at least one parameter, e.g. params=('clutch.k1',)")
    values = np.array([float(get_path(model, p)) for p in params])
    return params, values


def sensitivity(
    model,
    params,
    *,
    objective: RattleObjective | None = None,
    mode: str = "auto",
    check: bool = True,
    fd_step: float = 1e-4,
    realisations: int = 0,
    pitch=None,
    seed: int = 0,
    settings: SolverSettings | None = None,
) -> Sensitivity:
    """Gradient of the rattle intensity (:class:`RattleObjective`) with respect to ``params``.

    Method: the objective is differentiated through the diffrax solve, in reverse mode (diffrax's
    ``RecursiveCheckpointAdjoint``: one backward pass for all parameters) or forward mode (one ``jvp`` per
    parameter, diffrax's ``ForwardMode``). Forward mode is faster up to about four parameters (three times at one
    to three on Eq. 7) and compiles in half the time; ``mode = "auto"`` (default) takes it for up to
    :data:`FORWARD_MAX_PARAMS` parameters and reverse mode above (the result's ``mode`` says which). With
    ``check`` (default), every
    gradient is compared with a central difference ``(R(p + h) - R(p - h)) / 2h``, ``h = fd_step |p|``
    (``fd_step`` if ``p = 0``). The integration is adaptive: both are accurate to about ``tol / h``; with the
    defaults (tolerance 1e-9, ``fd_step`` 1e-4) they agree to ~1e-4 relative in periodic regimes.

    Kinks: the AD gradient through an exact (unsmoothed) backlash kink converges slowly with the tolerance
    (Eq. 7 at zeta = 0.05: 2e-3 relative at 1e-9, 3.5e-4 at 1e-11; 2e-6 with ``backlash_width = 0.05``).
    Parameters that move the Eq. 8 stiffness breakpoints in time (``nu``, ``engine.speed``,
    ``stiffness.eps_alpha``) need smoothed kinks (``stiffness.width > 0``): the solver's steps land on the
    breakpoints, which are held fixed for the gradient, and with exact kinks the gradient is off by ~2 %
    (a warning says so).

    With ``realisations > 0`` (and a :class:`rattlejax.PitchSampler` ``pitch``), the gradient is taken for
    each of ``realisations`` pitch-deviation realisations (member ``r`` from ``fold_in(key(seed), r)``, as in
    :func:`rattlejax.run_ensemble`); see :meth:`Sensitivity.ensemble_summary`.

    Args:
        model: any rattlejax model.
        params: a path or paths, e.g. ``"clutch.k1"`` or ``("clutch.k1", "clutch.hysteresis", "zeta")``.
        objective: :class:`RattleObjective` (default settings if ``None``).
        mode: ``"auto"`` (default), ``"reverse"`` or ``"forward"``.
        check: also compute the central differences.
        fd_step: relative finite-difference step.
        settings: :class:`rattlejax.SolverSettings` of the solves (given, it replaces ``objective``'s).

    Returns:
        :class:`Sensitivity`.
    """
    objective = (RattleObjective() if objective is None else objective).with_settings(settings)
    check_choice("mode", mode, MODES)
    check_positive("fd_step", fd_step)
    check_tree(model)
    params, values = _check_params(model, params)
    mode = resolve_mode(mode, len(params))
    realisations = check_int("realisations", realisations, lower=0)
    if realisations and pitch is None:
        raise ValueError("realisations > 0 needs a pitch sampler (pitch=PitchSampler(...))")
    _warn_timing(model, params)
    static = objective.static(model, adjoint="forward" if mode == "forward" else "recursive")
    static_fd = objective.static(model)
    numbers = objective.numbers()
    vals = jnp.asarray(values)
    pert, h = _perturbations(values, fd_step)
    fd = None
    if not realisations:
        value, grad, ok = _value_and_grad(model, params, vals, static, numbers, mode)
        ok = bool(ok)
        if check:
            out, ok_fd = _values(model, params, pert, static_fd, numbers)
            fd, ok = _central_difference(out, h), ok and bool(np.all(np.asarray(ok_fd)))
        return Sensitivity(params, values, np.asarray(value), np.asarray(grad), fd, np.asarray(ok), mode, fd_step)

    from .._ensembles.ensemble import _build_member, _stack

    batch = _stack([_build_member(model, {}, {}, r, pitch=pitch, seed=seed) for r in range(realisations)])
    value, grad, ok = _batched_value_and_grad(batch, params, vals, static, numbers, mode)
    ok = np.asarray(ok)
    if check:
        out, ok_fd = _batched_values(batch, params, pert, static_fd, numbers)
        fd, ok = _central_difference(out, h), ok & np.all(np.asarray(ok_fd), axis=1)
    return Sensitivity(params, values, np.asarray(value), np.asarray(grad), fd, ok, mode, fd_step)


#: :meth:`SensitivitySweep.slope_check`'s default tolerance, a factor of about 2: the trapezoid over a coarse sweep
#: of a curved intensity misses by tens of percent (28 % between clutch.c1 = 0.077 and 0.114 on the built-in
#: clutch_sensitivity study's sweep), an ill-conditioned gradient by orders of magnitude (1e6 and 1e10 on the same
#: sweep, where central differences give 16; 2026-12-25)
SLOPE_RTOL = 0.5


@dataclasses.dataclass(frozen=True)
class SensitivitySweep:
    """Rattle intensity and its gradient along one parameter: ``values`` ``(n,)``, ``intensity`` ``(n,)``,
    ``gradient`` ``(n,)``, ``ok`` ``(n,)`` (the solves succeeded; whether the gradients agree with the curve is
    :meth:`slope_check`)."""

    param: str
    values: np.ndarray
    intensity: np.ndarray
    gradient: np.ndarray
    ok: np.ndarray

    def slope_check(self, rtol: float | None = None) -> dict[str, np.ndarray]:
        """Whether the gradients agree with the intensity curve they differentiate. ``ok`` only says that the
        solves succeeded; in a chaotic regime the AD gradient of a time average grows like ``exp(lambda T)`` and
        means nothing, yet every solve succeeds.

        Method: over each interval between neighbouring swept values (sorted; the members with ``ok``), the
        trapezoid integral of the gradient, ``(g_k + g_k+1) (v_k+1 - v_k) / 2``, against the difference of the
        intensities ``R_k+1 - R_k``: equal up to the trapezoid error, ``h^3 / 12`` times the third derivative of
        ``R`` (the fundamental theorem of calculus, nothing of ours). An interval agrees when ``|integral -
        difference| <= rtol max(|difference|, |integral|, 1e-3 max |R|)`` (the floor: changes below 0.1 % of the
        intensity are noise); a point agrees when an interval next to it does. A disagreement means an
        ill-conditioned gradient or a curve the sweep does not resolve (a regime change between two values):
        refine the sweep there before trusting either.

        Args:
            rtol: the relative tolerance (default ``SLOPE_RTOL`` = 0.5: a coarse sweep's trapezoid misses by tens
                of percent, an ill-conditioned gradient by orders of magnitude).

        Returns:
            ``low``, ``high`` (the intervals' ends), ``difference``, ``integral``, ``agree`` (each ``(m,)``, ``m``
            the intervals between ok members), and ``point_agrees`` ``(n,)`` in the sweep's order (False where
            ``ok`` is False or no interval touches the point).
        """
        if rtol is None:
            rtol = SLOPE_RTOL
        check_positive("rtol", rtol)
        ok = np.asarray(self.ok, dtype=bool)
        idx = np.flatnonzero(ok)[np.argsort(np.asarray(self.values)[ok], kind="stable")]
        v, r, g = (np.asarray(a, dtype=float)[idx] for a in (self.values, self.intensity, self.gradient))
        diff, integral = np.diff(r), 0.5 * (g[1:] + g[:-1]) * np.diff(v)
        floor = 1e-3 * np.max(np.abs(r)) if r.size else 0.0
        with np.errstate(invalid="ignore", over="ignore"):
            agree = np.abs(integral - diff) <= rtol * np.maximum(np.maximum(np.abs(diff), np.abs(integral)), floor)
        point = np.zeros(ok.shape, bool)
        point[idx[:-1]] |= agree
        point[idx[1:]] |= agree
        return {"low": v[:-1], "high": v[1:], "difference": diff, "integral": integral, "agree": agree,
                "point_agrees": point}

    def to_dataset(self):
        """``xarray.Dataset`` with dimension ``param``; ``slope_agrees``: :meth:`slope_check`'s ``point_agrees``."""
        import xarray as xr

        dim = self.param
        return xr.Dataset({"rattle_intensity": (dim, self.intensity), "gradient": (dim, self.gradient),
                           "ok": (dim, self.ok), "slope_agrees": (dim, self.slope_check()["point_agrees"])},
                          coords={dim: self.values})


def sensitivity_sweep(model, param: str, values, *, objective: RattleObjective | None = None,
                      mode: str = "auto", settings: SolverSettings | None = None) -> SensitivitySweep:
    """Rattle intensity and d(intensity)/d(param) at each of ``values`` (one vmapped call; ``mode`` as in
    :func:`sensitivity`: forward for one parameter under ``"auto"``; ``settings`` as there)."""
    objective = (RattleObjective() if objective is None else objective).with_settings(settings)
    check_choice("mode", mode, MODES)
    params, _ = _check_params(model, param)
    mode = resolve_mode(mode, len(params))
    _warn_timing(model, params)
    vals = np.atleast_1d(np.asarray(values, dtype=float))
    if vals.ndim != 1 or vals.size == 0 or not np.all(np.isfinite(vals)):
        raise ValueError(f"values = {values!r} must be a non-empty 1-d array of finite numbers")
    check_points(model, params, vals[:, None])
    static = objective.static(model, adjoint="forward" if mode == "forward" else "recursive")
    value, grad, ok = _swept_value_and_grad(model, params, jnp.asarray(vals[:, None]), static, objective.numbers(), mode)
    return SensitivitySweep(params[0], vals, np.asarray(value), np.asarray(grad)[:, 0], np.asarray(ok))


def plot_sensitivity_sweep(sweep: SensitivitySweep, ax=None, unit: str = "", force_unit: str = ""):
    """Rattle intensity (left axis) and its gradient (right axis) against the swept parameter: the figure is
    drawn by :func:`rattlejax.plot_sensitivity_curve`, with the gradients that :meth:`SensitivitySweep.slope_check`
    does not bear out marked as red crosses (returns the left axes)."""
    return plot_sensitivity_curve(sweep.param, sweep.values, sweep.intensity, sweep.gradient, sweep.ok, ax=ax,
                                  unit=unit, force_unit=force_unit, trusted=sweep.slope_check()["point_agrees"])
