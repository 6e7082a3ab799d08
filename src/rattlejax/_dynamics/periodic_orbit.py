"""Periodic orbits by shooting and their Floquet multipliers.

Method (single shooting; Seydel, *Practical Bifurcation and Stability Analysis*, 3rd ed. 2010, ch. 7;
Nayfeh and Balachandran, *Applied Nonlinear Dynamics*, 1995, sec. 3.2 and 5.5): a ``T``-periodic
non-autonomous system ``y' = f(t, y)`` has the stroboscopic map ``P(y) = phi(t0 + T; t0, y)``; a periodic orbit
of period ``T`` is a fixed point ``y* = P(y*)``. Newton's method solves ``P(y) - y = 0``:

    (M(y) - I) dy = -(P(y) - y),    y <- y + dy,

with the monodromy matrix ``M = dP/dy`` from JAX derivatives of the vector field (no finite differences, no
hand-written Jacobian), in one of two ways:

- ``monodromy="variational"`` (default): the variational equation ``Phi' = J(t, y) Phi``, ``Phi(t0) = I``, is
  integrated with the state in one diffrax solve (``J Phi`` by ``jax.linearize`` of the vector field, as in
  :func:`rattlejax.lyapunov_spectrum`), so the step-size control covers the tangent too (differentiate, then
  discretise);
- ``monodromy="jacfwd"``: ``jax.jacfwd`` through :func:`rattlejax.solve_traced` (forward-mode derivative of the
  numerical flow; discretise, then differentiate).

Measured on the paper's case at zeta = 0.02 (a double-sided rattle orbit of one excitation period with ~28
contact changes), against a central difference of a dopri8 1e-13 flow: the variational monodromy agrees to
2.8e-6 (relative, max norm) from rtol 1e-10 on (tsit5 or dopri8: the difference's own accuracy), the jacfwd one to
2e-2 (tsit5 1e-10), 3e-3 (1e-12), 1e-4 (1e-13): through an exact backlash kink the derivative of a Runge-Kutta step
that straddles the kink is not controlled by the state's error estimate. Both satisfy Liouville's identity
below to ~1e-8. The Floquet multipliers are the eigenvalues of ``M`` at the converged ``y*``; the orbit is
asymptotically stable when every ``|mu| < 1``. A multiplier leaving the unit circle through +1 is a fold (or
symmetry breaking), through -1 a period doubling, as a complex pair a Neimark-Sacker bifurcation.

Impacts: the backlash function (Eq. 5) is continuous and piecewise linear in the state, so the flow is
continuous and piecewise smooth and its derivative along an orbit that crosses a contact surface transversally
is the product of the smooth pieces' derivatives: no saltation matrix is needed (that would be needed for a
jump in the vector field on a state surface, e.g. the exact clutch friction sign of Eq. 2; a driveline with
``rate_width = 0`` is refused here as in :func:`rattlejax.lyapunov_spectrum`). The pitch-deviation jumps happen
at fixed times, where the tangent map is the identity. A grazing orbit (touching a flank with zero relative
speed) is where this piecewise-smooth derivative is not defined; Newton still runs, but the multipliers are
then one-sided. For Eq. 7 with the paper's damping (``damping_mode="always"``) the trace of the Jacobian is
``-2 zeta`` everywhere, so Liouville's formula gives ``det M = prod mu = exp(-2 zeta T)`` exactly: a check on
every orbit (``liouville``); with contact-only damping the trace is ``-2 zeta`` only while in contact.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._models.model_base import AbstractRattleModel
from .._paths import check_points, setter as _setter
from .._solver.solve import SolveConfig, SolverSettings, check_model, solve_traced, solver_settings
from .._validation import check_choice, check_int, check_positive, finite_float

#: The solver settings of the shooting entry points (:func:`periodic_orbit`, :func:`rattlejax.continue_orbit`)
#: when the call gives none: tighter than ``SolverSettings()`` (1e-8) because the Newton residual and the
#: monodromy cannot be more accurate than the integration (tsit5, rtol = atol = 1e-10, 10^6 steps per solve).
ORBIT_SOLVER = SolverSettings(rtol=1e-10, atol=1e-10)


def orbit_settings(solver=None, *, rtol=None, atol=None, max_steps=None) -> SolverSettings:
    """The :class:`rattlejax.SolverSettings` of a shooting call: :func:`rattlejax.solver_settings` with
    :data:`ORBIT_SOLVER` as the default (a method name alone keeps the 1e-10 tolerances; a
    :class:`rattlejax.SolverSettings` is taken as it is; the loose keywords, given, override its fields)."""
    return solver_settings(solver, rtol=rtol, atol=atol, max_steps=max_steps, default=ORBIT_SOLVER)


class PeriodicOrbit(eqx.Module):
    """A periodic orbit found by shooting (numpy arrays; leading batch axis ``(n_values,)`` when vmapped).

    Attributes:
        y0: the state on the orbit at the section time ``t0``, shape ``(..., n_state)``.
        t0: section time (model time unit), shape ``(...)``.
        period: the orbit's period ``T`` in model time, shape ``(...)``.
        monodromy: ``M = d phi(t0 + T; t0, y) / dy`` at ``y0``, shape ``(..., n_state, n_state)``.
        multipliers: Floquet multipliers (eigenvalues of ``M``, complex), by decreasing modulus,
            shape ``(..., n_state)``.
        residual: ``max |phi(t0 + T; t0, y0) - y0|`` at the returned ``y0``, shape ``(...)``.
        converged: ``residual <= tol (1 + max |y0|)`` and every solve succeeded, shape ``(...)``.
        iterations: Newton updates taken, shape ``(...)``.
        success: every solve of the member succeeded, shape ``(...)``.
        values: the parameter values of a vmapped call (``None`` for a single orbit), shape ``(n_values,)``.
        param: the parameter's name (``None`` for a single orbit).
    """

    y0: np.ndarray
    t0: np.ndarray
    period: np.ndarray
    monodromy: np.ndarray
    multipliers: np.ndarray
    residual: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray
    success: np.ndarray
    values: np.ndarray | None = None
    param: str | None = eqx.field(static=True, default=None)

    @property
    def spectral_radius(self) -> np.ndarray:
        """``max |mu|``, shape ``(...)``."""
        return np.abs(self.multipliers).max(axis=-1)

    @property
    def stable(self) -> np.ndarray:
        """Converged and asymptotically stable (every ``|mu| < 1``), shape ``(...)``."""
        return np.asarray(self.converged) & (self.spectral_radius < 1.0)

    @property
    def floquet_exponents(self) -> np.ndarray:
        """``log(mu) / T`` (complex; the real parts are the orbit's Lyapunov exponents), shape ``(..., n_state)``."""
        return np.log(self.multipliers.astype(complex)) / np.asarray(self.period)[..., None]

    @property
    def liouville(self) -> np.ndarray:
        """``log |det M| / T = sum log |mu| / T``; for Eq. 7 (damping acting always) it equals ``-2 zeta``
        (Liouville), shape ``(...)``.
        (Over very long periods, e.g. a hunting period of pitch deviations, ``exp(-2 zeta T)`` underflows and
        the smallest multipliers with it; this check then fails for want of float range, not of accuracy.)"""
        with np.errstate(divide="ignore"):
            return np.sum(np.log(np.abs(self.multipliers)), axis=-1) / np.asarray(self.period)

    def member(self, i: int) -> "PeriodicOrbit":
        """The ``i``-th member of a vmapped result, as a single orbit."""
        if self.values is None:
            raise ValueError("member() needs a vmapped result (periodic_orbit with param and values)")
        pick = lambda a: np.asarray(a)[i]
        return PeriodicOrbit(pick(self.y0), pick(self.t0), pick(self.period), pick(self.monodromy),
                             pick(self.multipliers), pick(self.residual), pick(self.converged),
                             pick(self.iterations), pick(self.success), None, None)


def _unit_period(model, unit: str):
    """Traced counterpart of :meth:`AbstractRattleModel.time_scale` (which returns a host float): the shooting
    steps take vmapped models, whose periods are tracers."""
    if unit == "time":
        return jnp.asarray(1.0)
    return model.mesh_period if unit == "mesh" else model.excitation_period


def variational_flow(model, y, t0, t1, rtol, atol, config: SolveConfig):
    """Traced: ``(phi, M, ok)``, the state ``phi(t1; t0, y)`` and the monodromy ``M = d phi / dy`` from the
    variational equation integrated with the state (one diffrax solve, error control on both; the model's
    stiffness breakpoints and mesh-cycle jumps as ``step_ts``/``jump_ts``, the end handled as in
    :func:`rattlejax.solve_traced`)."""
    from .lyapunov import _tangent_field
    from .._solver.solve import end_of_span, integrate_field

    rhs = _tangent_field(model.vector_field)
    t_stop = end_of_span(model, t1)
    eye = jnp.eye(y.shape[0], dtype=y.dtype)
    (y1, m1), code = integrate_field(rhs, (y, eye), t0, t_stop, rtol, atol, config, model=model)
    dy, dm = rhs(t_stop, (y1, m1), None)  # first-order step over the ~1e-13 left before a cycle start
    return y1 + (t1 - t_stop) * dy, m1 + (t1 - t_stop) * dm, code == 0


def shooting_traced(model, y_guess, t0, period, rtol, atol, tol, max_step, *, max_iter: int, config: SolveConfig,
                    monodromy: str = "variational"):
    """Traced core of :func:`periodic_orbit` for one model: Newton on ``P(y) - y`` from ``y_guess``.

    ``config`` must have ``save_final=True``, and ``adjoint="forward"`` for ``monodromy="jacfwd"``.
    Returns ``(y, monodromy, residual, converged, iterations, success)``; every argument but ``max_iter``,
    ``config`` and ``monodromy`` may be traced, so the function can be vmapped over models and initial guesses.
    """
    n = y_guess.shape[0]
    eye = jnp.eye(n, dtype=y_guess.dtype)

    if monodromy == "jacfwd":
        def flow(y):
            sol = solve_traced(model, y, t0, t0 + period, rtol, atol, None, None, config)
            phi = sol.ys[-1]
            return phi, (phi, sol.result == 0)

        jac = jax.jacfwd(flow, has_aux=True)
    else:
        def jac(y):
            phi, m, ok = variational_flow(model, y, t0, t0 + period, rtol, atol, config)
            return m, (phi, ok)

    def size(r, y):
        return jnp.max(jnp.abs(r)) / (1.0 + jnp.max(jnp.abs(y)))

    def cond(c):
        y, dy, k, r, m, ok = c
        err = size(r, y)
        going = (err > tol) & (k <= max_iter) & ok & jnp.all(jnp.isfinite(r))
        return (k == 0) | going

    def body(c):
        y, dy, k, _, _, ok = c
        y = y + dy
        m, (phi, solved) = jac(y)
        r = phi - y
        step = jnp.linalg.solve(m - eye, -r)
        norm = jnp.max(jnp.abs(step))
        step = step * jnp.minimum(1.0, max_step / jnp.maximum(norm, 1e-300))
        return y, step, k + 1, r, m, ok & solved

    init = (y_guess, jnp.zeros_like(y_guess), jnp.asarray(0), jnp.full_like(y_guess, jnp.inf), eye, jnp.asarray(True))
    y, _, k, r, m, ok = jax.lax.while_loop(cond, body, init)
    ok = ok & jnp.all(jnp.isfinite(m)) & jnp.all(jnp.isfinite(r))
    residual = jnp.max(jnp.abs(r))
    converged = ok & (size(r, y) <= tol)
    return y, m, residual, converged, k - 1, ok


@eqx.filter_jit
def _orbit_jit(model, y0, t0, count, rtol, atol, tol, max_step, transient, *, unit, max_iter, config, guess_config,
               batched, monodromy):
    def one(m, y):
        period = count * _unit_period(m, unit)
        ok0 = jnp.asarray(True)
        if guess_config is not None:  # no guess given: the state after `transient` periods from y (rest)
            sol = solve_traced(m, y, t0, t0 + transient * period, rtol, atol, None, None, guess_config)
            y, ok0 = sol.ys[-1], sol.result == 0
        y, mono, res, conv, it, ok = shooting_traced(m, y, t0, period, rtol, atol, tol, max_step, max_iter=max_iter,
                                                     config=config, monodromy=monodromy)
        return y, mono, res, conv & ok0, it, ok & ok0, period

    if batched:
        return eqx.filter_vmap(one)(model, y0)
    return one(model, y0)


def _check_periodic(model, period: float, unit_name: str, count) -> None:
    """The stroboscopic map is a map only when the vector field is ``T``-periodic: test ``f(t + T, y) = f(t, y)``
    at a few pseudo-random points (host side, before compiling)."""
    rng = np.random.default_rng(12345)
    n = len(model.state_names)
    scale = float(np.max(np.asarray(model.backlash_gap)))
    for _ in range(4):
        t = float(rng.uniform(0.0, period))
        y = jnp.asarray(rng.normal(0.0, scale, n))
        a = np.asarray(model.vector_field(t, y))
        b = np.asarray(model.vector_field(t + period, y))
        if not np.allclose(a, b, rtol=1e-6, atol=1e-9 * (1.0 + np.abs(a).max())):
            raise ValueError(
                f"period = {count!r} {unit_name} is not a period of the model's vector field (f(t + T, y) != f(t, y)); "
                f"choose a common multiple of the excitation period ({float(model.excitation_period):.6g}), the mesh "
                f"period ({float(model.mesh_period):.6g}, when the stiffness varies) and the hunting period of the "
                "pitch deviations (lcm(z1, z2) mesh periods)"
            )


def periodic_orbit(
    model: AbstractRattleModel,
    period: float = 1.0,
    y0=None,
    *,
    unit: str = "excitation",
    t0: float = 0.0,
    param=None,
    values=None,
    transient: float = 20.0,
    solver: SolverSettings | str | None = None,
    rtol: float | None = None,
    atol: float | None = None,
    tol: float = 1e-8,
    max_iter: int = 20,
    max_step: float | None = None,
    max_steps: int | None = None,
    monodromy: str = "variational",
) -> PeriodicOrbit:
    """Find a periodic orbit of ``model`` by shooting and compute its Floquet multipliers.

    Method: Newton's method on the stroboscopic map, the monodromy from the variational equation or by
    ``jax.jacfwd`` through the diffrax solve (module docstring; Seydel 2010, Nayfeh and Balachandran 1995).
    With ``param`` and ``values`` the members are vmapped: one batched, compiled call for all parameter values.

    Args:
        model: any rattlejax model (e.g. :class:`rattlejax.GearRattle1DOF`); its vector field must be periodic
            with the orbit's period (checked: for the paper's Eq. 7 without pitch deviations, one excitation
            period = ``z1 / (N_e / 2)`` = 12 mesh periods is the shortest; with pitch deviations the hunting
            period ``lcm(z1, z2)`` mesh periods enters too).
        period: the orbit's period ``P`` in ``unit`` (default 1: one excitation period). A period-``k``
            subharmonic is ``period = k``.
        y0: the initial guess, the state at the section time ``t0``: shape ``(n_state,)``, or
            ``(n_values, n_state)`` for one guess per value. A Poincare sample of a run serves (e.g.
            ``sol = rj.solve(m, 40, unit="excitation", save="poincare")``, ``y0 = sol.ys[-1]`` with
            ``t0 = sol.ts[-1]``, in model time). ``None`` (default): the state after ``transient`` periods of
            the orbit from the model's rest state at ``t0``.
        unit: unit of ``period``: ``"excitation"`` (default), ``"mesh"`` or ``"time"`` (model time).
        t0: section time in model time units (``t*`` for Eq. 7, seconds for the drivelines), default 0; the
            orbit's state is returned at ``t0``.
        param, values: a parameter path (``"eta"``, ``"zeta"``, ``"clutch.k1"``) or a callable
            ``(model, value) -> model``, and its values, shape ``(n_values,)``: vmapped over the values.
        transient: periods of the orbit integrated from rest when ``y0`` is ``None`` (default 20).
        solver: :class:`rattlejax.SolverSettings` (or a method name) of every solve: method, tolerances and
            ``max_steps`` (the step limit of each solve). ``None`` (default): tsit5 at rtol = atol = 1e-10
            (``ORBIT_SOLVER``, tighter than ``SolverSettings()``'s 1e-8: the residual cannot go below the
            integration error); a method name alone keeps those tolerances. Its ``engine`` is not read: the
            shooting integrates the variational equation with diffrax.
        rtol, atol, max_steps: given, they override the settings' fields (the older loose form).
        tol: Newton stops when ``max |P(y) - y| <= tol (1 + max |y|)`` (default 1e-8).
        max_iter: most Newton updates (default 20).
        max_step: largest Newton update (max norm, state units); ``None`` (default) leaves the updates alone.
        monodromy: ``"variational"`` (default: the variational equation integrated with the state, error
            controlled) or ``"jacfwd"`` (``jax.jacfwd`` through :func:`rattlejax.solve_traced`); see the module
            docstring for the measured accuracy of each through impacts.

    Returns:
        :class:`PeriodicOrbit` (leading axis ``(n_values,)`` when vmapped). ``converged`` is ``False`` for a
        member whose Newton iteration did not reach ``tol`` (no periodic orbit near the guess, or a
        singular ``M - I`` at a fold); its fields then describe the last iterate.

    Raises:
        ValueError: for invalid arguments, a period that is not a period of the vector field, or a driveline
            with the exact clutch friction sign (its saltation term would be dropped).
    """
    check_model(model, "periodic_orbit")
    check_choice("unit", unit, ("time", "mesh", "excitation"))
    settings = orbit_settings(solver, rtol=rtol, atol=atol, max_steps=max_steps)
    check_choice("monodromy", monodromy, ("variational", "jacfwd"))
    check_positive("period", period)
    check_positive("tol", tol)
    check_positive("transient", transient)
    max_iter = check_int("max_iter", max_iter, lower=1)
    count = finite_float("period", period)
    t0 = finite_float("t0", t0)
    step_limit = math.inf
    if max_step is not None:
        step_limit = finite_float("max_step", max_step)
        check_positive("max_step", step_limit)
    from .lyapunov import _check_smooth_clutch

    _check_smooth_clutch(model)

    batched = param is not None or values is not None
    if batched:
        if param is None or values is None:
            raise ValueError("param and values go together: give both to vmap over parameter values, or neither")
        vals = np.atleast_1d(np.asarray(values, dtype=float))
        if vals.ndim != 1 or vals.size == 0:
            raise ValueError("values must be a non-empty 1-d sequence of parameter values")
        setter = _setter(param)
        check_points(model, [setter], vals[:, None])  # every value on the host, before compiling
        members = [setter(model, v) for v in vals]
        models = eqx.filter_vmap(lambda v: setter(model, v))(jnp.asarray(vals))
    else:
        vals = None
        members = [model]
        models = model

    n_state = len(model.state_names)
    periods = [count * m.time_scale(unit) for m in members]
    for m, p in zip((members[0], members[-1]), (periods[0], periods[-1])):
        _check_periodic(m, p, unit, period)
    mesh = min(float(m.mesh_period) for m in members)
    n_cycles = int(math.ceil(max(periods) / mesh)) + 3
    config = SolveConfig(solver=settings.method, n_cycles=n_cycles, save_final=True, max_steps=settings.max_steps,
                         adjoint="forward" if monodromy == "jacfwd" else "recursive")
    guess_config = None
    if y0 is None:
        y_start = model.rest_state()
        guess_config = SolveConfig(solver=settings.method,
                                   n_cycles=int(math.ceil(transient * max(periods) / mesh)) + 3,
                                   save_final=True, max_steps=settings.max_steps)
    else:
        y_start = jnp.asarray(y0, dtype=float)
    if batched and y_start.shape == (n_state,):
        y_start = jnp.broadcast_to(y_start, (vals.size, n_state))
    expected = (vals.size, n_state) if batched else (n_state,)
    if y_start.shape != expected:
        raise ValueError(f"y0 has shape {y_start.shape}; expected {(n_state,)} or {expected} for states "
                         f"{model.state_names}")
    if not bool(jnp.all(jnp.isfinite(y_start))):
        raise ValueError("y0 must be finite")

    f = lambda v: jnp.asarray(v, dtype=float)
    y, mono, res, conv, it, ok, per = _orbit_jit(
        models, y_start, f(t0), f(count), f(settings.rtol), f(settings.atol), f(tol), f(step_limit), f(transient),
        unit=unit, max_iter=max_iter, config=config, guess_config=guess_config, batched=batched, monodromy=monodromy,
    )
    mono = np.asarray(mono)
    mu = np.linalg.eigvals(np.where(np.isfinite(mono), mono, 0.0)).astype(complex)  # complex, as documented
    order = np.argsort(-np.abs(mu), axis=-1, kind="stable")
    mu = np.take_along_axis(mu, order, axis=-1)
    mu = np.where(np.all(np.isfinite(mono), axis=(-2, -1))[..., None], mu, np.nan)
    t0_out = np.full(np.shape(res), t0)
    return PeriodicOrbit(np.asarray(y), t0_out, np.asarray(per), mono, mu, np.asarray(res), np.asarray(conv),
                         np.asarray(it), np.asarray(ok), vals, None if not batched else
                         (param if isinstance(param, str) else getattr(param, "__name__", "param")))


__all__ = ["ORBIT_SOLVER", "PeriodicOrbit", "orbit_settings", "periodic_orbit", "shooting_traced", "variational_flow"]
