"""Continuation of a branch of periodic orbits in one parameter, with its bifurcation points.

Method (natural-parameter continuation with a secant predictor; Seydel, *Practical Bifurcation and Stability
Analysis*, 3rd ed. 2010, ch. 4 and 7; Allgower and Georg, *Introduction to Numerical Continuation Methods*,
1990): from an orbit ``y_0`` at ``p_0`` (found by :func:`rattlejax.periodic_orbit`'s Newton shooting), each step
predicts the next orbit on the secant through the last two, ``y_pred = y_k + (y_k - y_{k-1}) h_k / h_{k-1}``,
and corrects it by Newton's method on the multiple-shooting system at ``p_{k+1} = p_k + h_k``
(:mod:`rattlejax._dynamics.multiple_shooting`, one segment per mesh period by default: single shooting fails
on the paper's zeta = 1e-2 orbit within a parameter step of 1e-5; one compiled function for every step, the
segments of a step in one vmapped solve). A step whose Newton iteration fails is halved, down to ``min_step``; an accepted step
that converged in at most two updates grows by 1.5, up to ``step``. The parameter is the continuation
variable, so the branch ends at a fold (a multiplier at +1: ``M - I`` singular, the branch turns back); the end
and its reason are reported (pseudo-arclength, which would turn the fold, is not implemented).

Stability and bifurcations from the Floquet multipliers ``mu`` of each point (the eigenvalues of the monodromy;
Kuznetsov, *Elements of Applied Bifurcation Theory*, 3rd ed. 2004, ch. 7.5 and 9): a point is stable when every
``|mu| < 1``. Between consecutive points the number of multipliers outside the unit circle is counted by kind
(real positive, real negative, complex); a change of the real-negative count is a period doubling (a multiplier
through -1), of the real-positive count a fold (+1; at a fold the branch usually ends instead), of the complex
count a Neimark-Sacker point (a complex pair through the circle). Each is located by bisection in the parameter
(``locate_iter`` halvings, each point by Newton from the interpolated orbit) and then by linear interpolation of
``|mu| - 1`` of the crossing multiplier over the last bracket. For Eq. 7 (two states, damping always acting)
``|mu_1 mu_2| = exp(-2 zeta T) < 1``, so a complex pair has ``|mu| < 1`` and no Neimark-Sacker point exists.

Grazing: the largest and smallest mesh deflection of every branch point over one period (sampled
``samples_per_mesh`` times per mesh period, :mod:`rattlejax._dynamics.orbit_flanks`; one vmapped solve for the
whole branch); where ``max d`` or ``min d`` crosses a flank (0 or ``-eta``) between two points, the orbit grazes
that flank (it starts or stops touching it, or starts or stops leaving it), located by bisection on the sign of
that margin (``locate_iter`` halvings) and linear interpolation over the last bracket.
A grazing at an interior turning point of ``d`` (a local extremum touching a flank while the global ones do not)
changes the number of contacts per period without moving ``max d`` or ``min d`` through a flank: it is not
detected.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._models.gear_model import GearRattle1DOF
from .._models.model_base import AbstractRattleModel
from .._paths import check_tree, setter as _path_setter
from .._solver.solve import SolveConfig, SolverSettings, solve_traced
from .._validation import check_choice, check_int, check_positive, finite_float
from .multiple_shooting import multiple_shooting_traced
from .orbit_flanks import flank_margins_traced, impact_class_of
from .periodic_orbit import _check_periodic, _unit_period, orbit_settings

#: kinds of :class:`BifurcationPoint`
KINDS = ("period-doubling", "fold", "neimark-sacker", "grazing-drive", "grazing-back")


def parameter_setter(param):
    """``(model, value) -> model`` for a parameter path (``"eta"``, ``"zeta"``, ``"clutch.k1"``), ``"B1"``, ``"B2"``,
    ... (the ``l``-th harmonic amplitude of Eq. 7, ``model.amplitudes[l - 1]``), or a callable passed through.
    The setter of a name is made once (the same function object each call), so that the compiled steps, which
    take it as a static argument, are reused by later branches in the same parameter."""
    if isinstance(param, str):
        return _named_setter(param)
    return _path_setter(param)


@functools.lru_cache(maxsize=None)
def _named_setter(param: str):
    if re.fullmatch(r"B[1-9]\d*", param):
        index = int(param[1:]) - 1

        def set_amplitude(model, value):
            # Only Eq. 7 carries the harmonic amplitudes B_l as such (the dimensional models carry torques).
            n_amps = np.shape(model.amplitudes)[0] if isinstance(model, GearRattle1DOF) else 0
            if index >= n_amps:
                raise ValueError(f"param = {param!r}: the model has no harmonic amplitude B{index + 1} (allowed: "
                                 f"B1..B{n_amps})")
            amps = jnp.asarray(model.amplitudes, dtype=float).at[index].set(value)
            return eqx.tree_at(lambda m: m.amplitudes, model, amps)

        set_amplitude.__name__ = param
        return set_amplitude
    return _path_setter(param)


@dataclasses.dataclass(frozen=True)
class BifurcationPoint:
    """A bifurcation point located on a branch.

    Attributes:
        kind: one of :data:`KINDS`.
        value: the located parameter value.
        bracket: ``(low, high)``, the last parameter bracket (for grazing: the two branch points).
        multiplier: the crossing multiplier at the bracket end nearest the circle (``nan`` for grazing).
        y0: the orbit's state at the section time at the bracket end nearest the point, shape ``(n_state,)``.
    """

    kind: str
    value: float
    bracket: tuple[float, float]
    multiplier: complex
    y0: np.ndarray


@dataclasses.dataclass(frozen=True)
class Branch:
    """A branch of periodic orbits against one parameter (arrays with leading axis ``(n_points,)``, in
    continuation order).

    Attributes:
        param: the parameter's name.
        values: parameter values of the points.
        y0: the orbit's state at the section time ``t0``, shape ``(n_points, n_state)``.
        t0: the section time (model time).
        period: each orbit's period (model time), shape ``(n_points,)``.
        multipliers: Floquet multipliers by decreasing modulus (complex), shape ``(n_points, n_state)``.
        residual, iterations: Newton's last residual and updates per point.
        drive_margin, back_margin: flank margins (``max d``, ``max(-eta - d)``; > 0: that flank is hit).
        impact_class: 0 none, 1 single-sided, 2 double-sided per point.
        section: the orbit at every mesh-cycle start over one period (the bifurcation diagram's Poincare
            samples), shape ``(n_points, n_section, n_state)``.
        bifurcations: the located :class:`BifurcationPoint` list, in continuation order.
        end: why the branch ended (``"reached stop"`` or a failure with its parameter value).
        state_names: the model's state names.
    """

    param: str
    values: np.ndarray
    y0: np.ndarray
    t0: float
    period: np.ndarray
    multipliers: np.ndarray
    residual: np.ndarray
    iterations: np.ndarray
    drive_margin: np.ndarray
    back_margin: np.ndarray
    impact_class: np.ndarray
    section: np.ndarray
    bifurcations: tuple[BifurcationPoint, ...]
    end: str
    state_names: tuple[str, ...]

    @property
    def spectral_radius(self) -> np.ndarray:
        return np.abs(self.multipliers).max(axis=-1)

    @property
    def stable(self) -> np.ndarray:
        """Every ``|mu| < 1``, shape ``(n_points,)``."""
        return self.spectral_radius < 1.0

    @property
    def liouville(self) -> np.ndarray:
        """``sum log |mu| / T`` per point (``-2 zeta`` for Eq. 7 with damping acting always)."""
        with np.errstate(divide="ignore"):
            return np.sum(np.log(np.abs(self.multipliers)), axis=-1) / self.period

    def of_kind(self, kind: str) -> tuple[BifurcationPoint, ...]:
        check_choice("kind", kind, KINDS)
        return tuple(b for b in self.bifurcations if b.kind == kind)

    def summary(self) -> str:
        lines = [f"branch in {self.param}: {len(self.values)} points from {self.values[0]:.6g} to "
                 f"{self.values[-1]:.6g} ({self.end}); stable at {int(self.stable.sum())} points"]
        for b in self.bifurcations:
            mu = "" if not np.isfinite(b.multiplier) else f", multiplier {b.multiplier:.4g}"
            lines.append(f"  {b.kind} at {self.param} = {b.value:.6g} (bracket {b.bracket[0]:.6g} .. "
                         f"{b.bracket[1]:.6g}{mu})")
        return "\n".join(lines)

    def plot(self, ax=None, path=None, diagram=None, component: int = 0):
        """The branch, over a brute-force bifurcation diagram (Fig. 5 type) when one is given: the orbit's Poincare
        samples once per mesh period, solid where stable, open where unstable, with the bifurcation points marked,
        and, where the branch ended before ``stop`` (a fold, where the branch turns back, or a Newton failure), its
        last point marked with the reason. The legend names only what is drawn.

        Args:
            diagram: a :class:`rattlejax.BifurcationDiagram` (or a tuple of them) drawn underneath, optional.
            component: the state component drawn (default 0: ``z`` for Eq. 7).
        """
        from .._analysis.plots import _axes, plot_bifurcation

        ax = _axes(ax, (8, 5), path)
        if diagram is not None:
            plot_bifurcation(*(diagram if isinstance(diagram, tuple) else (diagram,)), ax=ax, component=component)
        n = self.section.shape[1]
        x = np.repeat(self.values, n).reshape(-1, n)
        y = self.section[..., component]
        st = self.stable
        if st.any():
            ax.plot(x[st].ravel(), y[st].ravel(), "o", color="C2", ms=2.5, label="branch, stable")
        if (~st).any():
            ax.plot(x[~st].ravel(), y[~st].ravel(), "o", mfc="none", color="C1", ms=2.5, label="branch, unstable")
        style = {"period-doubling": ("C3", "v"), "fold": ("C4", "s"), "neimark-sacker": ("C5", "D"),
                 "grazing-drive": ("k", "x"), "grazing-back": ("k", "+")}
        for kind, (c, mk) in style.items():
            pts = self.of_kind(kind)
            if pts:
                for b in pts:
                    ax.axvline(b.value, color=c, lw=0.8, ls=":")
                ax.plot([b.value for b in pts], [b.y0[component] for b in pts], mk, color=c, ms=8, label=kind)
        if self.end != "reached stop":
            why = ("ends: a fold (multiplier near +1)" if "fold" in self.end
                   else "ends: max_points" if self.end.startswith("max_points") else "ends: Newton failed")
            ax.axvline(self.values[-1], color="0.3", lw=1.0, ls="--")
            ax.plot(self.values[-1], self.y0[-1, component], ">", color="0.3", ms=8, label=f"branch {why}")
        title = f"Periodic branch in {self.param}"
        ax.set(xlabel=self.param, ylabel=f"{self.state_names[component]} (Poincare, once per mesh period)",
               title=title + (" over the bifurcation diagram" if diagram is not None else ""))
        ax.legend(fontsize=8, markerscale=1.5)
        if path is not None:
            ax.figure.savefig(path, dpi=110)
        return ax


@eqx.filter_jit
def _correct(model, value, ys_guess, t0, count, rtol, atol, tol, *, setter, unit, max_iter, config):
    m = setter(model, value)
    period = count * _unit_period(m, unit)
    ys, mono, res, conv, it, ok = multiple_shooting_traced(m, ys_guess, t0, period, rtol, atol, tol,
                                                           max_iter=max_iter, config=config)
    return ys, mono, res, conv & ok, it, period


@eqx.filter_jit
def _first_segments(model, value, y0, t0, count, rtol, atol, *, setter, unit, n_seg, config):
    """The segment starts of the first guess: ``y0`` integrated over one period, saved at the segment starts."""
    m = setter(model, value)
    period = count * _unit_period(m, unit)
    ts = t0 + period * jnp.arange(n_seg + 1, dtype=y0.dtype) / n_seg
    sol = solve_traced(m, y0, t0, ts[-1], rtol, atol, ts, None, config)
    return sol.ys[:-1]


@eqx.filter_jit
def _margins(model, values, y0s, t0, periods, rtol, atol, *, setter, n_samples, config):
    def one(v, y, p):
        return flank_margins_traced(setter(model, v), y, t0, p, rtol, atol, n_samples, config)

    return eqx.filter_vmap(one)(values, y0s, periods)


#: Branch points per call of the compiled flank-margin solve: the whole branch and every grazing bisection step go
#: through batches of this one shape (the last padded by repetition), so the solve compiles once per branch
#: structure, not once per branch length and again for the single points of the bisection.
MARGIN_BATCH = 8


def _margins_batched(model, values, y0s, t0, periods, rtol, atol, *, setter, n_samples, config):
    """:func:`_margins` over any number of points (host arrays of leading axis ``n``), in :data:`MARGIN_BATCH`
    chunks; returns numpy arrays of leading axis ``n``."""
    f = lambda v: jnp.asarray(v, dtype=float)
    values, y0s, periods = np.asarray(values, dtype=float), np.asarray(y0s, dtype=float), np.asarray(periods, dtype=float)
    n = values.shape[0]
    parts = []
    for start in range(0, n, MARGIN_BATCH):
        idx = np.minimum(np.arange(start, start + MARGIN_BATCH), n - 1)
        out = _margins(model, f(values[idx]), f(y0s[idx]), t0, f(periods[idx]), rtol, atol, setter=setter,
                       n_samples=n_samples, config=config)
        parts.append([np.asarray(a)[: min(MARGIN_BATCH, n - start)] for a in out])
    return tuple(np.concatenate(chunks) for chunks in zip(*parts))


def _multipliers(mono) -> np.ndarray:
    mu = np.linalg.eigvals(np.asarray(mono)).astype(complex)  # complex as documented, also when all are real
    return mu[np.argsort(-np.abs(mu), kind="stable")]


def _counts(mu) -> tuple[int, int, int]:
    """Multipliers outside the unit circle: (real positive, real negative, complex)."""
    out = np.abs(mu) > 1.0
    real = np.abs(np.imag(mu)) <= 1e-12 * np.maximum(np.abs(mu), 1e-300)
    return (int(np.sum(out & real & (np.real(mu) > 0))), int(np.sum(out & real & (np.real(mu) < 0))),
            int(np.sum(out & ~real)))


def _crossing(mu, kind) -> complex:
    """The multiplier nearest the circle of the kind that crosses."""
    real = np.abs(np.imag(mu)) <= 1e-12 * np.maximum(np.abs(mu), 1e-300)
    pick = {"fold": real & (np.real(mu) > 0), "period-doubling": real & (np.real(mu) < 0),
            "neimark-sacker": ~real}[kind]
    if not pick.any():
        return complex("nan")
    cand = mu[pick]
    return complex(cand[np.argmin(np.abs(np.abs(cand) - 1.0))])


def continue_orbit(
    model: AbstractRattleModel,
    param,
    start: float,
    stop: float,
    y0,
    *,
    step: float | None = None,
    min_step: float | None = None,
    period: float = 1.0,
    unit: str = "excitation",
    t0: float = 0.0,
    max_points: int = 200,
    locate_iter: int = 8,
    solver: SolverSettings | str | None = None,
    rtol: float | None = None,
    atol: float | None = None,
    tol: float = 1e-8,
    max_iter: int = 12,
    max_steps: int | None = None,
    samples_per_mesh: int = 64,
    segments: int | None = None,
) -> Branch:
    """Continue a periodic orbit of ``model`` in ``param`` from ``start`` to ``stop`` (method: module docstring).

    Args:
        model: a rattlejax model; its vector field must be periodic with the orbit's period (as for
            :func:`rattlejax.periodic_orbit`).
        param: ``"eta"``, ``"zeta"``, any scalar parameter path (``"clutch.k1"``), ``"B1"``/``"B2"`` (Eq. 7's
            harmonic amplitudes) or a callable ``(model, value) -> model``.
        start, stop: the parameter range, continued from ``start`` towards ``stop``.
        y0: a guess of the orbit's state at ``t0`` for ``param = start``, shape ``(n_state,)`` (e.g. a
            :func:`rattlejax.periodic_orbit` result's ``y0``, or an attractor's state from
            :func:`rattlejax.basins` when ``t0`` is its ``t_end`` modulo the period).
        step: first and largest parameter step (default ``|stop - start| / 40``); min_step: smallest (default
            ``step / 64``). A step whose Newton iteration fails is halved (the branch ends when it would fall below
            ``min_step``); an accepted step that converged in at most two updates grows by 1.5, back up to ``step``.
        period, unit, t0: the orbit's period in ``unit`` (``"excitation"``, ``"mesh"``, ``"time"``) and the
            section time (model time), as in :func:`rattlejax.periodic_orbit`.
        max_points: most branch points.
        locate_iter: bisection halvings per bifurcation point.
        solver: :class:`rattlejax.SolverSettings` (or a method name) of every solve (shooting, flank margins):
            method, tolerances, ``max_steps``. ``None`` (default): tsit5 at rtol = atol = 1e-10, as in
            :func:`rattlejax.periodic_orbit` (a method name alone keeps those tolerances; ``engine`` is not read).
        rtol, atol, max_steps: given, they override the settings' fields (the older loose form).
        tol, max_iter: Newton's tolerance and most updates at every point.
        samples_per_mesh: samples per mesh period of the flank margins (grazing).
        segments: shooting segments per period (default: the period's whole number of mesh periods at
            ``start``, else 1); with one per mesh period, :attr:`Branch.section` holds the segment starts.

    Returns:
        :class:`Branch`.

    Raises:
        ValueError: bad arguments, or no orbit near ``y0`` at ``start``.
    """
    if not isinstance(model, AbstractRattleModel):
        raise ValueError(f"model = {type(model).__name__} must be a rattlejax model (e.g. GearRattle1DOF)")
    check_choice("unit", unit, ("time", "mesh", "excitation"))
    settings = orbit_settings(solver, rtol=rtol, atol=atol, max_steps=max_steps)
    rtol, atol, method, max_steps = settings.rtol, settings.atol, settings.method, settings.max_steps
    start, stop = finite_float("start", start), finite_float("stop", stop)
    if start == stop:
        raise ValueError(f"start = stop = {start!r}: allowed start != stop")
    span = abs(stop - start)
    step = span / 40 if step is None else finite_float("step", step)
    check_positive("step", step)
    min_step = step / 64 if min_step is None else finite_float("min_step", min_step)
    check_positive("min_step", min_step)
    if min_step > step:
        raise ValueError(f"min_step = {min_step!r} is out of range: allowed 0 < min_step <= step = {step!r}")
    check_positive("period", period)
    check_positive("tol", tol)
    max_points = check_int("max_points", max_points, lower=2)
    locate_iter = check_int("locate_iter", locate_iter, lower=0)
    max_iter = check_int("max_iter", max_iter, lower=1)
    n_per = check_int("samples_per_mesh", samples_per_mesh, lower=4)
    t0 = finite_float("t0", t0)
    count = finite_float("period", period)
    from .lyapunov import _check_smooth_clutch

    _check_smooth_clutch(model)
    setter = parameter_setter(param)
    name = param if isinstance(param, str) else getattr(param, "__name__", "param")
    ends = [setter(model, v) for v in (start, stop)]  # the range's ends are checked on the host
    for m in ends:
        check_tree(m)
        _check_periodic(m, count * m.time_scale(unit), unit, period)
    n_state = len(model.state_names)
    guess = np.asarray(y0, dtype=float)
    if guess.shape != (n_state,) or not np.all(np.isfinite(guess)):
        raise ValueError(f"y0 = {y0!r} must be a finite state of shape ({n_state},) for states {model.state_names}")
    periods_end = [count * m.time_scale(unit) for m in ends]
    mesh = min(float(m.mesh_period) for m in ends)
    if segments is None:
        per_mesh = periods_end[0] / float(ends[0].mesh_period)
        segments = int(round(per_mesh)) if abs(per_mesh - round(per_mesh)) < 1e-9 and per_mesh >= 1 else 1
    n_seg = check_int("segments", segments, lower=1)
    # room for a period that grows along the branch
    n_cycles = int(math.ceil(1.5 * max(periods_end) / mesh / n_seg)) + 3
    config = SolveConfig(solver=method, n_cycles=n_cycles, save_final=True, max_steps=max_steps)
    f = lambda v: jnp.asarray(v, dtype=float)

    def correct(value, ys_guess):
        y, mono, res, ok, it, per = _correct(model, f(value), f(ys_guess), f(t0), f(count), f(rtol), f(atol), f(tol),
                                             setter=setter, unit=unit, max_iter=max_iter, config=config)
        ok = bool(ok) and bool(np.all(np.isfinite(np.asarray(mono))))
        return ok, np.asarray(y), np.asarray(mono), float(res), int(it), float(per)

    first_config = SolveConfig(solver=method, n_cycles=n_cycles * n_seg + 3, save_final=False, max_steps=max_steps)
    ys_first = np.asarray(_first_segments(model, f(start), f(guess), f(t0), f(count), f(rtol), f(atol), setter=setter,
                                          unit=unit, n_seg=n_seg, config=first_config))
    ok, y, mono, res, it, per = correct(start, ys_first)
    if not ok:
        raise ValueError(f"no periodic orbit converged near y0 = {guess.tolist()} at {name} = {start!r} (residual "
                         f"{res:.3g}): give a better guess, e.g. a periodic_orbit or basins result")
    pts = [(start, y, _multipliers(mono), res, it, per)]
    direction = 1.0 if stop > start else -1.0
    h = step
    end = "reached stop"
    bifs: list[BifurcationPoint] = []

    def locate(lo, hi, kind):
        """Bisection between accepted points lo and hi (tuples as in pts) on the count of ``kind``."""
        index = {"fold": 0, "period-doubling": 1, "neimark-sacker": 2}[kind]
        c_lo = _counts(lo[2])[index]
        for _ in range(locate_iter):
            v = 0.5 * (lo[0] + hi[0])
            w = (v - lo[0]) / (hi[0] - lo[0])
            ok_m, y_m, mono_m, res_m, it_m, per_m = correct(v, (1 - w) * lo[1] + w * hi[1])
            if not ok_m:
                break
            mid = (v, y_m, _multipliers(mono_m), res_m, it_m, per_m)
            if _counts(mid[2])[index] == c_lo:
                lo = mid
            else:
                hi = mid
        m_lo, m_hi = _crossing(lo[2], kind), _crossing(hi[2], kind)
        g_lo, g_hi = abs(m_lo) - 1.0, abs(m_hi) - 1.0
        if np.isfinite(g_lo) and np.isfinite(g_hi) and g_lo != g_hi:
            value = lo[0] + (hi[0] - lo[0]) * g_lo / (g_lo - g_hi)
        else:
            value = 0.5 * (lo[0] + hi[0])
        near = lo if abs(value - lo[0]) <= abs(value - hi[0]) else hi
        mu = m_lo if near is lo else m_hi
        return BifurcationPoint(kind, float(value), (float(min(lo[0], hi[0])), float(max(lo[0], hi[0]))), mu,
                                near[1][0])

    def left(v):  # distance still to go, below rounding (of the values, or of a step) counted as none
        d = direction * (stop - v)
        return d if d > 1e-9 * min_step + 4 * np.finfo(float).eps * abs(stop) else 0.0

    while len(pts) < max_points and left(pts[-1][0]) > 0:
        v_k = pts[-1][0]
        v_next = stop if left(v_k) <= h * (1 + 1e-9) else v_k + direction * h
        if len(pts) >= 2:
            ratio = (v_next - v_k) / (v_k - pts[-2][0])
            y_pred = pts[-1][1] + ratio * (pts[-1][1] - pts[-2][1])
        else:
            y_pred = pts[-1][1]
        ok, y, mono, res, it, per = correct(v_next, y_pred)
        if not ok:
            h *= 0.5
            if h < min_step:
                mu = pts[-1][2]
                near_fold = np.any((np.abs(mu - 1.0) < 0.1))
                end = (f"Newton failed beyond {name} = {v_k:.6g} with step {2 * h:.3g} < min_step "
                       + ("(a multiplier near +1: a fold)" if near_fold else "(largest |mu| "
                          f"{np.abs(mu).max():.4g})"))
                break
            continue
        new = (v_next, y, _multipliers(mono), res, it, per)
        before, after = _counts(pts[-1][2]), _counts(new[2])
        for index, kind in enumerate(("fold", "period-doubling", "neimark-sacker")):
            if before[index] != after[index]:
                bifs.append(locate(pts[-1], new, kind))
        pts.append(new)
        if it <= 2:
            h = min(1.5 * h, step)
    else:
        if left(pts[-1][0]) > 0:
            end = f"max_points = {max_points} reached at {name} = {pts[-1][0]:.6g}"

    values = np.array([p[0] for p in pts])
    segs = np.stack([p[1] for p in pts])
    ys = segs[:, 0]
    mus = np.stack([p[2] for p in pts])
    periods = np.array([p[5] for p in pts])
    n_mesh = int(math.ceil(float(periods.max()) / mesh - 1e-9))
    mconfig = SolveConfig(solver=method, n_cycles=n_mesh + 3, save_final=False, max_steps=max_steps)
    drive, back, low, _, traj, _ = _margins_batched(model, values, ys, f(t0), periods, f(rtol), f(atol), setter=setter,
                                                    n_samples=n_per * n_mesh, config=mconfig)
    section = traj[:, :-1:n_per]  # the orbit at every mesh-cycle start (the segment starts when one per mesh period)

    def crossing_margins(drive, back, low):
        # a flank is grazed where the orbit's largest or smallest deflection crosses it: max d or min d
        # through 0 (drive flank), min d or max d through -eta (back flank)
        e = -back - low
        return np.stack([drive, low, low + e, drive + e], axis=-1)

    kinds = ("grazing-drive", "grazing-drive", "grazing-back", "grazing-back")
    g_all = crossing_margins(drive, back, low)

    def margins_at(value, ys_guess):
        ok_m, y_m, _, _, _, per_m = correct(value, ys_guess)
        if not ok_m:
            return None
        out = _margins_batched(model, [value], y_m[None, 0], f(t0), [per_m], f(rtol), f(atol), setter=setter,
                               n_samples=n_per * n_mesh, config=mconfig)
        d_hi, b_m, d_lo = (float(a[0]) for a in out[:3])
        return y_m, crossing_margins(d_hi, b_m, d_lo)

    for j, kind in enumerate(kinds):
        for k in np.nonzero(np.sign(g_all[:-1, j]) * np.sign(g_all[1:, j]) < 0)[0]:
            lo_v, hi_v, lo_g, hi_g = values[k], values[k + 1], g_all[k, j], g_all[k + 1, j]
            lo_y, hi_y = segs[k], segs[k + 1]
            for _ in range(locate_iter):  # bisection on the margin's sign, each point by Newton
                v = 0.5 * (lo_v + hi_v)
                got = margins_at(v, 0.5 * (lo_y + hi_y))
                if got is None:
                    break
                y_m, g_m = got
                if np.sign(g_m[j]) == np.sign(lo_g):
                    lo_v, lo_g, lo_y = v, g_m[j], y_m
                else:
                    hi_v, hi_g, hi_y = v, g_m[j], y_m
            w = lo_g / (lo_g - hi_g)
            value = lo_v + w * (hi_v - lo_v)
            near = lo_y if w <= 0.5 else hi_y
            bifs.append(BifurcationPoint(kind, float(value), (float(min(lo_v, hi_v)), float(max(lo_v, hi_v))),
                                         complex("nan"), near[0]))
    bifs.sort(key=lambda b: direction * b.value)
    return Branch(name, values, ys, t0, periods, mus, np.array([p[3] for p in pts]), np.array([p[4] for p in pts]),
                  drive, back, impact_class_of(drive, back, low), section, tuple(bifs), end, tuple(model.state_names))


__all__ = ["Branch", "BifurcationPoint", "KINDS", "continue_orbit", "parameter_setter"]
