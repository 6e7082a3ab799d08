"""The rattle-intensity objective: one number per model, differentiable in every physical parameter."""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp

from .._solver.solve import SolveConfig, SolverSettings, integrate_quadrature, solve_traced, solver_settings
from .._validation import check_choice, check_nonnegative, check_positive


#: What :class:`RattleObjective` takes the RMS of.
QUANTITIES = ("mesh_force", "elastic_force")
#: The objective's solver defaults: the library's (:class:`rattlejax.SolverSettings`) with tolerances 1e-9, so
#: that central differences at the default relative step 1e-4 resolve the gradient (error ~ tol / h).
OBJECTIVE_SETTINGS = SolverSettings(rtol=1e-9, atol=1e-9)


@dataclasses.dataclass(frozen=True)
class RattleObjective:
    """Rattle intensity: the RMS of the alternating mesh force over a window, as a time integral,

    ``R = sqrt( (1/T) int F^2 dt - ((1/T) int F dt)^2 )``

    (the continuous form of :func:`rattlejax.rattle_intensity`; Eq. 7: units of the nominal load; drivelines:
    N). The model starts at rest (:meth:`rest_state`), is integrated over ``transient`` excitation periods,
    and the two integrals are then integrated with the state over ``duration`` periods, under the same error
    control: no sampling, so no aliasing of the short impact pulses (a sampled RMS at 8 samples per mesh
    period changed the sign of the gradient with respect to ``nu``) and memory independent of the window.

    What it measures: ``quantity = "mesh_force"`` (default) is the whole mesh force, elastic (tooth contact) plus
    damping. With damping that acts in the gap (the paper's model) a run without impacts still has ``R > 0``:
    the damper's drag on the loose wheel. ``quantity = "elastic_force"`` takes the elastic tooth force alone,
    which is zero while the teeth are apart, so it is an impact measure (smooth wherever the backlash kinks are
    smoothed, ``backlash_width > 0``). Check that a configuration rattles (:func:`rattlejax.solution_metrics`)
    before reading either as rattle.

    Gradients agree with central differences only in periodic regimes (measured on the periodic impacting
    driveline of ``tests/test_sensitivity.py``); in chaotic ones single-trajectory gradients of time averages
    grow like ``exp(lambda T)``: use the ensemble estimator of :func:`rattlejax.sensitivity`.

    Attributes:
        transient, duration: excitation periods (floats >= 0 and > 0).
        settings: :class:`rattlejax.SolverSettings` (method, tolerances, step limit; a member that reaches the
            step limit reports ``ok = False``), as every entry point takes it; default
            ``SolverSettings(rtol=1e-9, atol=1e-9)`` (``OBJECTIVE_SETTINGS``).
        rtol, atol, solver, max_steps: the older loose form; given, they override ``settings``' fields. After
            construction they hold the values in use (the fields of ``settings``).
        quantity: ``"mesh_force"`` or ``"elastic_force"`` (see above).
    """

    transient: float = 20.0
    duration: float = 10.0
    rtol: float | None = None
    atol: float | None = None
    solver: str | None = None
    max_steps: int | None = None
    quantity: str = "mesh_force"
    settings: SolverSettings | None = None

    def __post_init__(self):
        check_nonnegative("transient", self.transient)
        check_positive("duration", self.duration)
        check_choice("quantity", self.quantity, QUANTITIES)
        if self.settings is not None and not isinstance(self.settings, SolverSettings):
            raise ValueError(f"settings = {self.settings!r} must be a rattlejax.SolverSettings")
        settings = solver_settings(self.settings if self.settings is not None else self.solver, rtol=self.rtol,
                                   atol=self.atol, max_steps=self.max_steps, default=OBJECTIVE_SETTINGS)
        if self.settings is not None and self.solver is not None:
            settings = settings.replace(method=self.solver)
        for name, value in (("settings", settings), ("rtol", settings.rtol), ("atol", settings.atol),
                            ("solver", settings.method), ("max_steps", settings.max_steps)):
            object.__setattr__(self, name, value)

    def with_settings(self, settings: SolverSettings | None) -> "RattleObjective":
        """The same objective with the solver ``settings`` (``None``: unchanged)."""
        if settings is None:
            return self
        return RattleObjective(transient=self.transient, duration=self.duration, quantity=self.quantity,
                               settings=settings)

    def static(self, model, adjoint: str = "recursive") -> "_StaticObjective":
        """The structural part for ``model`` (hashable; changing it recompiles)."""
        per = float(model.excitation_period) / float(model.mesh_period)
        # 25 % spare breakpoint cycles: swept parameters may shorten the mesh period a little
        n_cycles = int(math.ceil(1.25 * (self.transient + self.duration) * per)) + 2
        return _StaticObjective(SolveConfig(solver=self.solver, n_cycles=n_cycles, save_final=True,
                                            max_steps=self.max_steps, adjoint=adjoint), self.quantity)

    def numbers(self):
        """The traced part: ``(transient, duration, rtol, atol)`` as float arrays."""
        f = lambda v: jnp.asarray(v, dtype=float)
        return f(self.transient), f(self.duration), f(self.rtol), f(self.atol)


@dataclasses.dataclass(frozen=True)
class _StaticObjective:
    config: SolveConfig
    quantity: str = "mesh_force"


def objective_traced(model, static: _StaticObjective, numbers):
    """Traced: ``(rattle intensity, ok)`` of one model; ``ok`` is False when the solver failed."""
    transient, duration, rtol, atol = numbers
    period = model.excitation_period
    t_a = transient * period
    t_b = t_a + duration * period
    head = solve_traced(model, model.rest_state(), 0.0, t_a, rtol, atol, None, None, static.config)
    force_of = model.elastic_force if static.quantity == "elastic_force" else model.mesh_force

    def integrand(t, y):
        force = force_of(t, y)
        return jnp.stack([force, force * force])

    _, q, result = integrate_quadrature(model, head.ys[-1], t_a, t_b, rtol, atol, integrand, static.config)
    span = t_b - t_a
    mean, mean_sq = q[0] / span, q[1] / span
    # the double where keeps the gradient finite for a force without alternating part
    var = mean_sq - mean**2
    safe = jnp.where(var > 0, var, 1.0)
    value = jnp.where(var > 0, jnp.sqrt(safe), 0.0)
    ok = (head.result == 0) & (result == 0) & jnp.isfinite(value)
    return value, ok
