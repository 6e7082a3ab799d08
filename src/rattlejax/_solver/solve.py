"""Integrating a model with diffrax.

Layers (as in dynamiqs): :func:`solve` validates and converts on the host, then calls a jitted function of a
single model whose structure (solver, save mode, breakpoint count) is static and whose numbers (parameters,
tolerances, span) are traced arrays, so changing a tolerance or a parameter does not recompile. The inner
function :func:`solve_traced` is pure and can itself be ``vmap``-ed, ``grad``-ed or called under ``jit``.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._models.model_base import AbstractRattleModel
from .solution import Solution
from .._typing import Array, Float, ScalarLike
from .._validation import check_choice, check_int, check_positive, finite_float, is_concrete

EXPLICIT_SOLVERS = {
    "tsit5": diffrax.Tsit5,
    "dopri5": diffrax.Dopri5,
    "dopri8": diffrax.Dopri8,
    "bosh3": diffrax.Bosh3,
    "heun": diffrax.Heun,
    "ralston": diffrax.Ralston,
    "midpoint": diffrax.Midpoint,
    "euler": diffrax.Euler,
}
IMPLICIT_SOLVERS = {
    "kvaerno3": diffrax.Kvaerno3,
    "kvaerno4": diffrax.Kvaerno4,
    "kvaerno5": diffrax.Kvaerno5,
}
# KenCarp (IMEX) is left out on purpose: run all-implicit on Eq. 7 (an empty explicit term) diffrax 0.7.2's
# KenCarp3/4/5 needed 1e6 steps where Kvaerno5 needed 1.6e4 (benchmarks/results/solver_choice.json, first run),
# and a damped linear oscillator took ~100x the steps of Kvaerno. The models have no stiff/non-stiff split
# that IMEX could exploit.
SOLVERS = {**EXPLICIT_SOLVERS, **IMPLICIT_SOLVERS}
#: Classical order of each solver's solution (used by the convergence tests and docs).
SOLVER_ORDER = {
    "tsit5": 5, "dopri5": 5, "dopri8": 8, "bosh3": 3, "heun": 2, "ralston": 2, "midpoint": 2, "euler": 1,
    "kvaerno3": 3, "kvaerno4": 4, "kvaerno5": 5,
}
#: The default solver; see the docs page "Choosing an engine and a solver" for the measurement behind it.
DEFAULT_SOLVER = "tsit5"
UNITS = ("time", "mesh", "excitation")
#: Engines of the ensemble entry points: ``"auto"`` uses the fast engine of the model where it is valid for the
#: model and the call (Eq. 7: the exact affine engine, :func:`rattlejax.solve_affine`; Eq. 3: the driveline
#: engine, :func:`rattlejax.solve_driveline_ensemble`, in :func:`rattlejax.run_ensemble` and what is built on it,
#: :func:`rattlejax.bifurcation_diagram` and :func:`rattlejax.regime_map`)
#: and diffrax otherwise; ``"diffrax"`` always integrates with diffrax (the general, reference and differentiable
#: path); ``"affine"`` or ``"driveline"`` insists on that engine (an error names why it does not apply). Entry
#: points with no fast engine accept ``"auto"`` and ``"diffrax"`` only.
ENGINES = ("auto", "diffrax", "affine", "driveline")


#: Default tolerances and step limit of every entry point (defined here once; see :class:`SolverSettings`).
DEFAULT_RTOL = 1e-8
DEFAULT_ATOL = 1e-8
DEFAULT_MAX_STEPS = 1_000_000


@dataclasses.dataclass(frozen=True)
class SolverSettings:
    """One value for the solver choices of every entry point (``solve``, ``run_ensemble``, ``monte_carlo``,
    ``bifurcation_diagram``, ``regime_map``, ``sample_cycles``, ``lyapunov_spectrum``, ``lyapunov_map``) and of the
    ``[solver]`` table of a study file. The defaults are defined once, here.

    Attributes:
        method: a name in ``rattlejax.SOLVERS`` (explicit ``tsit5`` by default, implicit ``kvaerno3/4/5``, ...).
        rtol, atol: tolerances of the adaptive step-size controller (``> 0``).
        max_steps: step limit of each integration call (a member that reaches it fails, it is not raised).
        engine: one of ``rattlejax.ENGINES`` (``"auto"`` by default): which engine the ensemble entry points use;
            ``method``, ``rtol`` and ``atol`` apply to the diffrax path.
    """

    method: str = DEFAULT_SOLVER
    rtol: float = DEFAULT_RTOL
    atol: float = DEFAULT_ATOL
    max_steps: int = DEFAULT_MAX_STEPS
    engine: str = "auto"

    def __post_init__(self):
        check_choice("solver", self.method, SOLVERS)
        check_choice("engine", self.engine, ENGINES)
        check_positive("rtol", self.rtol)
        check_positive("atol", self.atol)
        object.__setattr__(self, "rtol", float(self.rtol))
        object.__setattr__(self, "atol", float(self.atol))
        object.__setattr__(self, "max_steps", check_int("max_steps", self.max_steps, lower=1))

    def replace(self, **changes) -> "SolverSettings":
        """A copy with ``changes`` (entries that are ``None`` are left as they are)."""
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})

    def asdict(self) -> dict:
        return dataclasses.asdict(self)


def solver_settings(solver=None, *, rtol=None, atol=None, max_steps=None, default: SolverSettings | None = None
                    ) -> SolverSettings:
    """The :class:`SolverSettings` of a call: ``solver`` is a :class:`SolverSettings`, a method name or ``None``
    (``default``, else ``SolverSettings()``); the loose keyword arguments, when given, override its fields (the
    backward-compatible form ``rtol=..., atol=..., max_steps=...``)."""
    base = SolverSettings() if default is None else default
    if isinstance(solver, SolverSettings):
        base = solver
    elif solver is not None:
        if not isinstance(solver, str):
            raise ValueError(f"solver = {solver!r} must be a SolverSettings or a solver name ({', '.join(SOLVERS)})")
        base = base.replace(method=solver)
    return base.replace(rtol=rtol, atol=atol, max_steps=max_steps)


class RattlejaxSolverWarning(UserWarning):
    """Some members of a solve failed (step limit, non-finite values); the others are valid."""


class SolverError(RuntimeError):
    """Raised by :func:`solve` with ``on_failure="raise"`` when any member failed."""


def padded_size(n: int) -> int:
    """``n`` rounded up to a power of two (``n <= 0`` kept): the size a solve gives its breakpoint cycles and its
    save times, so that spans and save counts of other lengths share one compiled program (a solve of 20 and one of
    30 mesh cycles both carry the breakpoints of 32; those past the span steer no step)."""
    return int(n) if n <= 0 else 1 << (int(n) - 1).bit_length()


@dataclasses.dataclass(frozen=True)
class SolveConfig:
    """The static part of a solve (changing it recompiles). ``n_cycles`` is rounded up by :func:`padded_size`."""

    solver: str = DEFAULT_SOLVER
    n_cycles: int = 1
    save_final: bool = True
    max_steps: int = 1_000_000
    fixed_grid: bool = False
    #: "recursive" (reverse mode, diffrax's RecursiveCheckpointAdjoint) or "forward" (jvp/jacfwd, ForwardMode)
    adjoint: str = "recursive"

    def __post_init__(self):
        object.__setattr__(self, "n_cycles", padded_size(self.n_cycles))


def _make_solver(name: str, rtol, atol):
    if name in EXPLICIT_SOLVERS:
        return EXPLICIT_SOLVERS[name]()
    # implicit stages: Newton (chord) tolerances tied to the step tolerances, explicitly, so that the
    # fixed-step path (no adaptive controller to read them from) works too
    return IMPLICIT_SOLVERS[name](root_finder=diffrax.VeryChord(rtol=rtol, atol=atol))


def end_of_span(model: AbstractRattleModel, t1):
    """Where the integration actually stops for a span ending at ``t1``.

    The transmission error is right-continuous at mesh-cycle starts. A step that ends exactly on one
    evaluates its last (``c = 1``) stage in the next cycle, an O(h) error; diffrax also stretches any step
    ending within ~100 ulp of ``t1`` to ``t1``. So when ``t1`` is a cycle start of a model with jumps, the
    integration stops ``1e-13 |t1|`` earlier (about 450 ulp) and the state is carried to ``t1`` by one
    first-order Taylor step with the left-limit vector field (error ~ 1e-26 |t1|^2 |y''|).
    """
    if not model.has_jumps:
        return t1
    period = model.mesh_period
    n = jnp.round(t1 / period)
    on_boundary = jnp.abs(t1 - n * period) <= 8.0 * jnp.finfo(jnp.result_type(t1)).eps * jnp.maximum(jnp.abs(t1), 1.0)
    return jnp.where(on_boundary, t1 - 1e-13 * jnp.maximum(jnp.abs(t1), 1.0), t1)


def step_size_controller(model: AbstractRattleModel | None, t0: ScalarLike, rtol: ScalarLike, atol: ScalarLike,
                         n_cycles: int, grid: Float[Array, " n_grid"] | None = None, norm=None):
    """The one step-size controller of every diffrax solve in rattlejax (traced arguments but ``n_cycles``).

    ``grid`` given: fixed steps on it (``diffrax.StepTo``). Otherwise a PID controller with ``rtol``/``atol``,
    clipped (``diffrax.ClipStepSizeController``) to the stiffness kinks of ``n_cycles`` mesh cycles from the cycle
    of ``t0`` (``step_ts``) and, for a model with pitch-deviation jumps, to the cycle starts (``jump_ts``);
    ``model = None`` (a plain vector field) gets the PID controller alone. ``norm``: the PID controller's norm of
    the scaled error (default diffrax's RMS over the whole state).
    """
    if grid is not None:
        return diffrax.StepTo(ts=grid)
    controller = (diffrax.PIDController(rtol=rtol, atol=atol) if norm is None else
                  diffrax.PIDController(rtol=rtol, atol=atol, norm=norm))
    if model is None:
        return controller
    first = jnp.floor(t0 / model.mesh_period)
    # the breakpoints only steer the step sizes: with their gradient the controller's error ratio (~0 on
    # the short steps that land on them) is differentiated, which blows the gradient up (1e26 for nu)
    kinks, jumps = jax.lax.stop_gradient(model.breakpoint_times(first, n_cycles))
    step_ts = kinks if kinks.shape[0] > 0 else None
    jump_ts = jumps if model.has_jumps else None
    if step_ts is not None or jump_ts is not None:
        controller = diffrax.ClipStepSizeController(controller, step_ts=step_ts, jump_ts=jump_ts)
    return controller


def _controller(model: AbstractRattleModel, t0, rtol, atol, grid, config: SolveConfig):
    """:func:`step_size_controller` for a :class:`SolveConfig` (fixed grid or adaptive)."""
    return step_size_controller(model, t0, rtol, atol, config.n_cycles, grid if config.fixed_grid else None)


def integrate_field(field, y0, t0: ScalarLike, t1: ScalarLike, rtol: ScalarLike, atol: ScalarLike, config: SolveConfig,
                    *, model: AbstractRattleModel | None = None, args=None, controller_t0: ScalarLike | None = None):
    """Traced: the state at ``t1`` of ``dy/dt = field(t, y, args)`` from ``y0`` at ``t0`` (any pytree state) and
    the diffrax result code (0 = success; failures are returned, not raised). Steps from
    :func:`step_size_controller` with ``model``'s breakpoints (``model = None``: PID alone); method and step
    limit from ``config``; the breakpoints start at the cycle of ``controller_t0`` (default ``t0``), so the pieces of
    a longer run share one controller. For augmented systems (state with tangents) that :func:`solve_traced`
    does not cover."""
    first = t0 if controller_t0 is None else controller_t0
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field), _make_solver(config.solver, rtol, atol), t0, t1, None, y0, args=args,
        saveat=diffrax.SaveAt(t1=True), stepsize_controller=step_size_controller(model, first, rtol, atol, config.n_cycles),
        max_steps=config.max_steps, adjoint=_adjoint(config), throw=False,
    )
    return jax.tree_util.tree_map(lambda a: a[-1], sol.ys), sol.result._value


def _adjoint(config: SolveConfig):
    return diffrax.ForwardMode() if config.adjoint == "forward" else diffrax.RecursiveCheckpointAdjoint()


def _solve_with_quadrature(model, y0, q0, t0, t_stop, rtol, atol, integrand, config: SolveConfig, saveat, norm=None):
    """The diffrax solve of the state ``y0`` with the quadrature ``q' = integrand(t, y)`` from ``q0`` (a tuple state)
    over ``[t0, t_stop]``; ``norm``: the controller's norm of the scaled error (default over both, so the step
    control covers the quadrature; ``err[0]`` alone leaves it out)."""
    terms = diffrax.ODETerm(lambda t, y, args: (model.vector_field(t, y[0]), integrand(t, y[0])))
    controller = step_size_controller(model, t0, rtol, atol, config.n_cycles, norm=norm)
    return diffrax.diffeqsolve(terms, _make_solver(config.solver, rtol, atol), t0, t_stop, None, (y0, q0),
                               saveat=saveat, stepsize_controller=controller, max_steps=config.max_steps,
                               adjoint=_adjoint(config), throw=False)


def integrate_quadrature(model: AbstractRattleModel, y0: Float[Array, " n_state"], t0: ScalarLike, t1: ScalarLike,
                         rtol: ScalarLike, atol: ScalarLike, integrand, config: SolveConfig):
    """Traced: ``(y(t1), Q)`` with ``Q = int_t0^t1 integrand(t, y(t)) dt`` integrated with the state (so the
    step-size control covers it; no sampling). ``integrand`` returns an array of shape ``(n_q,)``. The span's
    ends may carry gradients (restored as ``y' dt`` and ``integrand dt``, as in :func:`solve_traced`)."""
    t0_in, t1_in = t0, t1
    t0, t1 = jax.lax.stop_gradient(t0), jax.lax.stop_gradient(t1)
    t_stop = end_of_span(model, t1)
    q0 = integrand(t0, y0)
    # starting later at the same state is starting at the same time from the state moved back along the flow
    y0 = y0 - (t0_in - t0) * model.vector_field(t0, y0)
    sol = _solve_with_quadrature(model, y0, jnp.zeros_like(q0), t0, t_stop, rtol, atol, integrand, config,
                                 diffrax.SaveAt(t1=True))
    y1, q = sol.ys[0][-1], sol.ys[1][-1]
    dy, dq = model.vector_field(t_stop, y1), integrand(t_stop, y1)
    y1 = y1 + (t1_in - t_stop) * dy
    q = q + (t1_in - t_stop) * dq - (t0_in - t0) * q0
    return y1, q, sol.result._value


def sample_with_integrals(model: AbstractRattleModel, y0: Float[Array, " n_state"], t0: ScalarLike,
                          save_ts: Float[Array, " n_save"], rtol: ScalarLike, atol: ScalarLike, integrand,
                          config: SolveConfig):
    """Traced: the states at ``save_ts`` (increasing, the last the span's end) from ``y0`` at ``t0`` and
    ``Q = int_t0^save_ts[-1] integrand(t, y(t)) dt`` (shape ``(n_q,)``), integrated by the same steps as the state but
    outside its error test, so that the steps and states are those of :func:`solve_traced`'s. Returns
    ``(ys, Q, result)``. For time averages of quantities that change faster than the samples (impact pulses)."""
    t_stop = end_of_span(model, save_ts[-1])
    sol = _solve_with_quadrature(model, y0, jnp.zeros_like(integrand(t0, y0)), t0, t_stop, rtol, atol, integrand,
                                 config, diffrax.SaveAt(ts=jnp.minimum(save_ts, t_stop)),
                                 norm=lambda err: jnp.sqrt(jnp.mean(jnp.square(err[0]))))
    ys, q = sol.ys[0], sol.ys[1][-1]
    # > 0 only for save times beyond t_stop (end_of_span): a first-order Taylor step
    gap = save_ts - sol.ts
    ys = ys + gap[:, None] * jax.vmap(model.vector_field)(sol.ts, ys)
    q = q + gap[-1] * integrand(sol.ts[-1], sol.ys[0][-1])
    return ys, q, sol.result._value


def solve_traced(
    model: AbstractRattleModel,
    y0: Float[Array, " n_state"],
    t0: ScalarLike,
    t1: ScalarLike,
    rtol: ScalarLike,
    atol: ScalarLike,
    save_ts: Float[Array, " n_save"] | None,
    grid: Float[Array, " n_grid"] | None,
    config: SolveConfig,
) -> Solution:
    """Solve one model; every argument but ``config`` may be traced. Returns a :class:`Solution`.

    Args:
        model: the model (array leaves may be tracers).
        y0: initial state, shape ``(n_state,)``.
        t0, t1: span in the model's time unit.
        rtol, atol: tolerances of the adaptive controller (ignored on a fixed grid, except by implicit
            solvers' Newton iterations).
        save_ts: save times (shape ``(n_save,)``) or ``None`` when ``config.save_final``.
        grid: the fixed step grid (strictly increasing, from ``t0`` to ``t1``) or ``None`` for adaptive steps.
        config: :class:`SolveConfig`.
    """
    solver = _make_solver(config.solver, rtol, atol)
    terms = diffrax.ODETerm(model.vector_field)
    # The span and save times enter diffrax without their gradient (differentiating diffeqsolve in t1 gave
    # NaN with breakpoints near the end); their derivative is restored below, exactly, as y'(t) dt.
    ts_nominal = jnp.reshape(t1, (1,)) if save_ts is None else save_ts
    t1 = jax.lax.stop_gradient(t1)
    t_stop = end_of_span(model, t1)
    if save_ts is not None:
        save_ts = jnp.minimum(jax.lax.stop_gradient(save_ts), t_stop)
    controller = _controller(model, t0, rtol, atol, grid, config)
    saveat = diffrax.SaveAt(t1=True) if config.save_final else diffrax.SaveAt(ts=save_ts)
    sol = diffrax.diffeqsolve(
        terms,
        solver,
        t0,
        t_stop,
        None,
        y0,
        saveat=saveat,
        stepsize_controller=controller,
        max_steps=config.max_steps,
        adjoint=_adjoint(config),
        throw=False,
    )
    stats = sol.stats
    # > 0 only for save times beyond t_stop (a first-order Taylor step, see end_of_span); its derivative is
    # the save times' derivative
    gap = ts_nominal - sol.ts
    slopes = jax.vmap(model.vector_field, in_axes=(0, 0))(sol.ts, sol.ys)
    ys = sol.ys + gap[:, None] * slopes
    return Solution(
        ts=ts_nominal,
        ys=ys,
        model=model,
        result=sol.result._value,
        num_steps=stats["num_steps"],
        num_accepted_steps=stats["num_accepted_steps"],
        num_rejected_steps=stats["num_rejected_steps"],
        solver=config.solver,
    )


@eqx.filter_jit
def _solve_jit(model, y0, t0, t1, rtol, atol, save_ts, grid, config):
    return solve_traced(model, y0, t0, t1, rtol, atol, save_ts, grid, config)


def poincare_times(model: AbstractRattleModel, t_start: float, t_end: float) -> np.ndarray:
    """Mesh-cycle starts ``n T_z`` in ``[t_start, t_end]``, computed exactly as the solver's jump times."""
    period = float(model.mesh_period)
    n0 = math.ceil(t_start / period - 1e-12)
    n1 = math.floor(t_end / period + 1e-12)
    n = np.arange(n0, n1 + 1, dtype=np.float64)
    ts = n * np.float64(period)
    return ts[(ts >= t_start - 1e-12 * period) & (ts <= t_end)]


def fixed_grid(model: AbstractRattleModel, t0: float, t1: float, dt: float) -> np.ndarray:
    """A strictly increasing step grid from ``t0`` to ``t1`` with steps at most ``dt``, landing on every
    stiffness breakpoint and mesh-cycle boundary (just before and at each jump, so no stage of a step reads
    the next cycle's transmission error)."""
    period = float(model.mesh_period)
    n0 = math.floor(t0 / period)
    n1 = math.ceil(t1 / period) + 1
    n = np.arange(n0, n1, dtype=np.float64)
    starts = n * np.float64(period)
    phases = np.asarray(model.stiffness.kink_phases(), dtype=np.float64)
    kinks = (starts[:, None] + phases[None, :] * period).reshape(-1)
    points = np.concatenate([[t0, t1], kinks])
    if model.has_jumps:
        inside = starts[(starts > t0) & (starts < t1)]
        points = np.concatenate([points, inside, np.nextafter(inside, -np.inf)])
    points = np.unique(points[(points >= t0) & (points <= t1)])
    pieces = []
    for a, b in zip(points[:-1], points[1:]):
        m = max(1, math.ceil((b - a) / dt - 1e-9))
        pieces.append(a + (b - a) * np.arange(m) / m)
    pieces.append([t1])
    grid = np.concatenate(pieces)
    return grid


def solve(
    model: AbstractRattleModel,
    t1: float,
    *,
    t0: float = 0.0,
    unit: str = "time",
    y0=None,
    solver: "str | SolverSettings" = DEFAULT_SOLVER,
    rtol: float | None = None,
    atol: float | None = None,
    dt: float | None = None,
    save="final",
    save_from: float | None = None,
    max_steps: int | None = None,
    on_failure: str = "warn",
) -> Solution:
    """Integrate ``model`` from ``t0`` to ``t1``.

    Method: diffrax Runge-Kutta solvers. With ``dt=None`` (default) steps are adaptive (PID controller with
    ``rtol``/``atol``); the stiffness breakpoints of Eq. 8 are passed as ``step_ts`` and, when the model has
    pitch deviations, the mesh-cycle boundaries (where the transmission error jumps) as ``jump_ts``, so no step
    straddles a known time discontinuity. Backlash contact changes depend on the state and are handled by
    error control (the mesh function is continuous, so the solution stays C2 and the adaptive step resolves
    them). With ``dt`` given, a fixed grid with steps ``<= dt`` that lands on every breakpoint is used.

    Args:
        model: a model, e.g. :class:`rattlejax.GearRattle1DOF`.
        t1: end of the span, in ``unit``.
        t0: start of the span, in ``unit`` (default 0).
        unit: ``"time"`` (the model's time unit: ``t*`` for Eq. 7, seconds for Eq. 6), ``"mesh"`` (mesh periods)
            or ``"excitation"`` (periods of the first excitation harmonic).
        y0: initial state, default :meth:`rest_state` (rest, in contact position).
        solver: a :class:`SolverSettings` (method, tolerances, step limit in one value) or one of ``rattlejax.SOLVERS``: explicit ``tsit5`` (default), ``dopri5``, ``dopri8``, ``bosh3``,
            ``heun``, ``ralston``, ``midpoint``, ``euler``; implicit ``kvaerno3/4/5``. See the docs page "Choosing an engine and a solver" for
            the measurement behind the default (and why KenCarp is not offered).
        rtol, atol: tolerances of the adaptive controller (default 1e-8; given, they override ``solver``'s).
        dt: fixed step (in the model's time unit) for the fixed-step path; ``None`` for adaptive steps.
        save: ``"final"`` (only ``t1``), ``"poincare"`` (once per mesh period, at cycle starts ``n T_z``),
            an int ``n`` (``n`` equally spaced times), or an array of times in ``unit``.
        save_from: first save time in ``unit`` for ``"poincare"`` and int ``save`` (skip a transient);
            default ``t0``.
        max_steps: step limit per member (a member that reaches it is reported, not raised).
        on_failure: ``"warn"`` (default: a :class:`RattlejaxSolverWarning` names the failed members),
            ``"raise"`` (:class:`SolverError`) or ``"ignore"`` (inspect ``Solution.success``).

    Returns:
        :class:`rattlejax.Solution` with ``ts`` of shape ``(n_save,)`` and ``ys`` of shape ``(n_save, n_state)``.

    Raises:
        ValueError: for invalid arguments, before anything is compiled.
    """
    check_model(model, "solve")
    settings = solver_settings(solver, rtol=rtol, atol=atol, max_steps=max_steps)
    check_choice("on_failure", on_failure, ("warn", "raise", "ignore"))
    t0_, t1_, start, scale = _span(model, t0, t1, unit, save_from)
    y0 = initial_state(model, y0)
    save_final, save_ts = _save_times(model, save, t0_, t1_, start, scale, (t0, t1, unit))
    grid = None
    if dt is not None:
        check_positive("dt", dt)
        grid = jnp.asarray(fixed_grid(model, t0_, float(end_of_span(model, t1_)), float(dt)))
        if grid.shape[0] - 1 > settings.max_steps:
            raise ValueError(f"dt = {dt!r} needs {grid.shape[0] - 1} steps, more than max_steps = {settings.max_steps}")
    config = SolveConfig(solver=settings.method, n_cycles=model.cycles_spanned(t0_, t1_), save_final=save_final,
                         max_steps=settings.max_steps, fixed_grid=grid is not None)
    f = lambda v: jnp.asarray(v, dtype=float)
    n_save = None if save_ts is None else save_ts.shape[0]
    if save_ts is not None:
        # padded to a power of two by copies of the last time (diffrax saves repeated times), so that other
        # save counts share one compiled program; the copies are cut off below
        save_ts = np.concatenate([save_ts, np.full(padded_size(n_save) - n_save, save_ts[-1])])
    sol = _solve_jit(model, y0, f(t0_), f(t1_), f(settings.rtol), f(settings.atol),
                     None if save_ts is None else f(save_ts), grid, config)
    if n_save is not None and sol.ts.shape[0] != n_save:
        sol = eqx.tree_at(lambda s: (s.ts, s.ys), sol, (sol.ts[:n_save], sol.ys[:n_save]))
    _report(sol, on_failure)
    return sol


def check_model(model, caller: str) -> None:
    """The model checks of every host entry point: a rattlejax model with concrete parameters."""
    if not isinstance(model, AbstractRattleModel):
        raise ValueError(f"model = {type(model).__name__} must be a rattlejax model (e.g. GearRattle1DOF)")
    if not is_concrete(model):
        raise ValueError(f"{caller} needs concrete model parameters; under jit/vmap/grad use rattlejax.solve_traced")


def initial_state(model: AbstractRattleModel, y0=None):
    """``y0`` as a float array of the model's state shape (default: the rest state), checked finite."""
    n_state = len(model.state_names)
    y0 = model.rest_state() if y0 is None else jnp.asarray(y0, dtype=float)
    if y0.shape != (n_state,):
        raise ValueError(f"y0 has shape {y0.shape}; expected ({n_state},) for states {model.state_names}")
    if not bool(jnp.all(jnp.isfinite(y0))):
        raise ValueError(f"y0 = {np.asarray(y0)} must be finite")
    return y0


def _span(model, t0, t1, unit, save_from):
    """``(t0, t1, first save time, scale)`` in the model's time unit, from arguments in ``unit``."""
    check_choice("unit", unit, UNITS)
    scale = model.time_scale(unit)
    t0_ = finite_float("t0", t0) * scale
    t1_ = finite_float("t1", t1) * scale
    if not t1_ > t0_:
        raise ValueError(f"t1 = {t1!r} is out of range: allowed t1 > t0 = {t0!r} ({unit})")
    start = t0_ if save_from is None else finite_float("save_from", save_from) * scale
    if not (t0_ <= start <= t1_):
        raise ValueError(f"save_from = {save_from!r} is out of range: allowed t0 <= save_from <= t1 ({unit})")
    return t0_, t1_, start, scale


def _save_times(model, save, t0_, t1_, start, scale, given):
    """``(save_final, save_ts)`` of the ``save`` argument of :func:`solve` (times in the model's unit)."""
    t0, t1, unit = given
    if isinstance(save, str):
        check_choice("save", save, ("final", "poincare"))
        if save == "final":
            return True, None
        save_ts = poincare_times(model, start, t1_)
        if save_ts.size == 0:
            raise ValueError("save = 'poincare' found no mesh-cycle start in [save_from, t1]: lengthen the span")
        return False, save_ts
    if isinstance(save, (int, np.integer)) and not isinstance(save, bool):
        n = check_int("save", save, lower=1)
        return False, (np.linspace(start, t1_, n) if n > 1 else np.array([t1_]))
    arr = np.asarray(save, dtype=float).reshape(-1) * scale
    if arr.size == 0 or not np.all(np.isfinite(arr)):
        raise ValueError("save times must be a non-empty array of finite numbers")
    if np.any(np.diff(arr) <= 0) or arr[0] < t0_ or arr[-1] > t1_:
        raise ValueError(f"save times must increase strictly and lie within [t0, t1] = [{t0}, {t1}] ({unit}; the ends "
                         f"included)")
    return False, arr


def _report(sol: Solution, on_failure: str) -> None:
    if on_failure == "ignore":
        return
    messages = sol.messages()
    if not messages:
        return
    text = f"{len(messages)} member(s) failed: " + "; ".join(messages[:10]) + (" ..." if len(messages) > 10 else "")
    if on_failure == "raise":
        raise SolverError(text)
    warnings.warn(text, RattlejaxSolverWarning, stacklevel=3)
