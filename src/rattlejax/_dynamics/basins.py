"""Coexisting attractors and their basins over a grid of initial conditions, for one parameter point.

Method (brute force, as ChaosTools.jl's ``basins_of_attraction`` with a fixed transient; Nusse and Yorke,
*Dynamics: Numerical Explorations*, 1998): every initial state of a grid in two state components (the other
components from the rest state), optionally at several initial phases of the forcing (start times ``t0 = phase
T_e``), is integrated to the common section time ``transient`` excitation periods and then sampled
``samples_per_cycle`` times per mesh period over a window, all members in one vmapped solve per chunk (for Eq. 7
by default on the exact affine engine, :mod:`rattlejax._dynamics.basins_affine`, 67x faster than the diffrax path
on 128 members of the zeta = 1e-2 study at phase 0 with its compilation: 4.7 s against 316 s,
``benchmarks/basins_engines.py``). The system is non-autonomous: the same initial state at another phase of the excitation is another initial
condition, so a basin in the state plane depends on the phase. Because all members are sampled at the same times
whatever their start, their Poincare samples lie on one section and are compared directly. Each member's end
state is classified by

- its period, from the Poincare samples once per mesh period (:func:`rattlejax.detect_period`; 0 = none found:
  quasi-periodic, chaotic or not yet settled), reduced to the smallest divisor that repeats to the grouping
  tolerance (:func:`reduce_periods`: a member still approaching a period-12 orbit along a negative multiplier
  can first pass the detection at 24),
- its impact class over the window (none / single-sided / double-sided, :func:`rattlejax.impact_statistics`),

and members with the same period whose Poincare cycles coincide (to ``period_rtol`` of the state scale, allowing
a cyclic shift by whole forcing periods, so that the phases of one subharmonic count as one attractor) are one
attractor. Members without a period are grouped by impact class ("aperiodic"); distinguishing coexisting chaotic
attractors needs more than the samples (e.g. their Lyapunov exponents), and a member still in a long chaotic
transient lands here too: lengthen ``transient`` to tell them apart. The basin fraction of an attractor is its
share of the grid.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._analysis.bifurcation import detect_period
from .._analysis.impacts import IMPACT_CLASSES, impact_statistics
from .._models.model_base import AbstractRattleModel
from .._solver.batching import pad_rows, padded_size
from .._solver.solve import DEFAULT_SOLVER, SolveConfig, check_model, solve_traced
from .._validation import check_choice, check_int, check_positive, finite_float
from .basins_affine import affine_basin_members, phase_cycles


@dataclasses.dataclass(frozen=True)
class Attractor:
    """One attractor found on the grid.

    Attributes:
        label: its index in :attr:`BasinMap.attractors` (the value in :attr:`BasinMap.label`).
        period: period in mesh periods (0: aperiodic group).
        impact_class: 0 none, 1 single-sided, 2 double-sided.
        state: a representative member's state at the end time :attr:`BasinMap.t_end`, shape ``(n_state,)``.
        cycle: that member's last ``max(period, 1)`` Poincare samples, shape ``(max(period, 1), n_state)``.
        count: grid members on it; fraction: ``count`` over all grid members.
    """

    label: int
    period: int
    impact_class: int
    state: np.ndarray
    cycle: np.ndarray
    count: int
    fraction: float

    @property
    def name(self) -> str:
        kind = f"period {self.period}" if self.period > 0 else "aperiodic"
        return f"{kind}, {IMPACT_CLASSES[self.impact_class]}"


@dataclasses.dataclass(frozen=True)
class BasinMap:
    """Basins of attraction over a grid of initial states (arrays of shape ``(len(x_values), len(y_values))``).

    With several initial phases (``basins(..., phases=[...])``) every per-member array has a leading phase axis:
    shape ``(n_phases, nx, ny)``.

    Attributes:
        x_values, y_values: the initial values of state components ``components[0]`` and ``components[1]``.
        components: the two state components varied (names in ``state_names``).
        state_names: the model's state names.
        label: attractor index of each member (``-1``: the solve failed).
        period: detected period in mesh periods (0: none).
        impact_class: impact class over the sampling window.
        final: each member's state at ``t_end``, shape ``(..., nx, ny, n_state)``.
        success: solver success per member.
        attractors: the :class:`Attractor` list, by decreasing basin fraction (over all phases).
        t_end: model time of ``final`` (``transient`` plus ``window``, in whole mesh periods).
        phases: the initial phases in excitation periods (start times ``phase * T_e``), shape ``(n_phases,)``;
            ``None`` for a single phase-0 grid (arrays without the phase axis).
        engine: the engine that sampled the members (``"affine"`` or ``"diffrax"``; :func:`basins`' ``engine``).
    """

    x_values: np.ndarray
    y_values: np.ndarray
    components: tuple[int, int]
    state_names: tuple[str, ...]
    label: np.ndarray
    period: np.ndarray
    impact_class: np.ndarray
    final: np.ndarray
    success: np.ndarray
    attractors: tuple[Attractor, ...]
    t_end: float
    phases: np.ndarray | None = None
    engine: str = "diffrax"

    @property
    def fractions(self) -> np.ndarray:
        """Basin fraction of each attractor, shape ``(n_attractors,)``."""
        return np.array([a.fraction for a in self.attractors])

    @property
    def multistable(self) -> bool:
        """More than one attractor (an aperiodic group counts as one) was found on the grid."""
        return len(self.attractors) > 1

    def lyapunov(self, model, **kwargs):
        """The largest Lyapunov exponent of each attractor with its spread over members and tolerances:
        :func:`rattlejax._dynamics.attractor_lyapunov.attractor_lyapunov` (``members``, ``duration``, ``rtols``, ...)."""
        from .attractor_lyapunov import attractor_lyapunov

        return attractor_lyapunov(model, self, **kwargs)

    def summary(self) -> str:
        grid = " x ".join(str(n) for n in self.label.shape[-2:])
        at = "" if self.phases is None else f" at {len(self.phases)} initial phases"
        lines = [f"{len(self.attractors)} attractor(s) on a {grid} grid{at}"]
        for a in self.attractors:
            lines.append(f"  [{a.label}] {a.name}: fraction {a.fraction:.3f} ({a.count} members)")
        failed = int((self.label < 0).sum())
        if failed:
            lines.append(f"  failed solves: {failed}")
        return "\n".join(lines)

    def phase_fractions(self) -> np.ndarray:
        """Basin fraction of each attractor per initial phase, shape ``(n_phases, n_attractors)`` (one row for a
        single-phase map)."""
        lab = self.label.reshape((-1,) + self.label.shape[-2:])
        n = len(self.attractors)
        return np.stack([np.bincount(l[l >= 0].ravel(), minlength=n)[:n] / l.size for l in lab])

    def plot(self, path=None, ax=None, phase: int = 0):
        """The basin picture: each initial state coloured by its attractor (at initial phase index ``phase``
        for a several-phase map). Returns the axes."""
        from .._analysis.plots import plot_basin_map

        i, j = self.components
        title = "Basins of attraction" if self.phases is None else \
            f"Basins of attraction, initial phase {self.phases[phase]:.3g} T_e"
        return plot_basin_map(self.x_values, self.y_values, self.label if self.phases is None else self.label[phase],
                              [a.name for a in self.attractors], self.fractions, f"initial {self.state_names[i]}",
                              f"initial {self.state_names[j]}", title, path=path, ax=ax)


def _same_cycle(a, b, shift: int, tol: float) -> bool:
    """Whether Poincare cycles ``a`` and ``b`` (shape ``(p, n)``) coincide up to a cyclic shift by multiples of
    ``shift`` samples."""
    p = a.shape[0]
    for s in range(0, p, max(shift, 1)):
        if np.max(np.abs(np.roll(b, s, axis=0) - a)) <= tol:
            return True
    return False


def reduce_periods(cycles, period, tol: float):
    """The smallest divisor ``d`` of each detected period ``p`` whose last ``p`` samples repeat with period ``d``
    to ``tol`` (the grouping tolerance, looser than the detection's). A member still converging to a period-``d``
    orbit with a negative multiplier can pass the detection at ``2 d`` before it passes at ``d``; this names
    it by the orbit it converges to. Shapes: ``cycles (n_members, n, n_state)``, ``period (n_members,)``."""
    out = np.array(period, dtype=int, copy=True)
    for m in np.nonzero(out > 1)[0]:
        p = int(out[m])
        c = cycles[m, -p:]
        for d in range(1, p):
            if p % d == 0 and np.max(np.abs(c[d:] - c[:-d])) <= tol:
                out[m] = d
                break
    return out


def group_attractors(cycles, period, impact_class, ok, *, shift: int = 1, tol: float):
    """Group members into attractors (host side).

    Args:
        cycles: each member's last Poincare samples, shape ``(n_members, n_last, n_state)`` with ``n_last``
            at least the largest period.
        period: detected periods (0 = none), shape ``(n_members,)``.
        impact_class: shape ``(n_members,)``.
        ok: solver success, shape ``(n_members,)``.
        shift: cyclic shifts allowed, in samples (the forcing period in mesh periods: the phases of one
            subharmonic are one attractor).
        tol: largest difference (state units) between two members' cycles on the same attractor.

    Returns:
        ``(labels, representatives)``: labels of shape ``(n_members,)`` (``-1`` for failed members) and, per
        label, the index of its first member.
    """
    labels = np.full(period.shape, -1, dtype=int)
    reps: list[int] = []
    for m in range(period.size):
        if not ok[m]:
            continue
        p = int(period[m])
        for lab, r in enumerate(reps):
            if int(period[r]) != p:
                continue
            if p == 0:
                if impact_class[r] == impact_class[m]:
                    labels[m] = lab
                    break
                continue
            if impact_class[r] == impact_class[m] and _same_cycle(cycles[r, -p:], cycles[m, -p:], shift, tol):
                labels[m] = lab
                break
        if labels[m] < 0:
            labels[m] = len(reps)
            reps.append(m)
    return labels, reps


def sample_from(model, y, t0, transient_cycles: int, n_cycles: int, rtol, atol, spc: int, max_steps: int):
    """Traced: start at time ``t0`` (traced, before the section), integrate to the section time
    ``transient_cycles`` mesh periods, then save ``spc`` states per mesh period over ``n_cycles`` periods and
    the end state (as :func:`rattlejax._analysis.bifurcation.sample_cycles`, from any start time)."""
    period = model.mesh_period
    j = jnp.arange(n_cycles * spc + 1, dtype=jnp.result_type(period))
    ts = (transient_cycles + j / spc) * period
    cfg = SolveConfig(solver=DEFAULT_SOLVER, n_cycles=transient_cycles + n_cycles + 2, save_final=False,
                      max_steps=max_steps)
    sol = solve_traced(model, y, t0, ts[-1], rtol, atol, ts, None, cfg)
    return sol.ts, sol.ys, sol.result


@eqx.filter_jit
def _run_chunk(model, y0s, t0s, rtol, atol, transient_cycles: int, n_cycles: int, spc: int, max_steps: int):
    """One vmapped chunk of members (module level, so repeated calls reuse the compilation)."""

    def member(y, t0):
        ts, ys_, res = sample_from(model, y, t0, transient_cycles, n_cycles, rtol, atol, spc, max_steps)
        defl = jax.vmap(model.mesh_deflection)(ts, ys_)
        rate = jax.vmap(lambda t, q: jax.jvp(lambda s: model.mesh_deflection(t, s), (q,),
                                             (model.vector_field(t, q),))[1])(ts, ys_)
        return ts, ys_[::spc], defl, rate, res

    return jax.vmap(member)(y0s, t0s)


def state_index(model, name: str, c) -> int:
    """A state component given by index or by name (``model.state_names``, as the study files take it)."""
    if isinstance(c, str):
        if c not in model.state_names:
            raise ValueError(f"{name} = {c!r} is not a state of this model ({type(model).__name__}): allowed "
                             f"{', '.join(model.state_names)} or an index 0-{len(model.state_names) - 1}")
        return model.state_names.index(c)
    return check_int(name, c, lower=0, upper=len(model.state_names) - 1)


def classify_members(ts, poincare, defl, rate, res, gap, *, max_period: int, period_rtol: float, shift: int):
    """Classify and group sampled members into attractors (host side; the method of the module docstring).

    Args:
        ts: sample times, shape ``(n_members, n_samples)``.
        poincare: Poincare samples once per mesh period and the end state, shape ``(n_members, n_cycles + 1,
            n_state)``.
        defl, rate: mesh deflection and its rate at ``ts``.
        res: solver result codes (0 = success), shape ``(n_members,)``.
        gap: the backlash (scalar).
        max_period, period_rtol, shift: as in :func:`basins` (``shift``: the forcing period in mesh periods).

    Returns:
        ``(labels, period, impact_class, ok, final, attractors)``: per member (``labels`` ``-1`` for failed
        members; attractors by decreasing count), ``final`` the end states.
    """
    n_members = poincare.shape[0]
    ok = (res == 0) & np.all(np.isfinite(poincare), axis=(-2, -1))
    samples = poincare[:, :-1]  # the Poincare samples at the cycle starts; the last row is the end state
    period = np.where(ok, detect_period(samples, max_period=max_period, rtol=period_rtol), 0)
    stats = impact_statistics(ts, defl, rate, gap)
    impact = np.where(ok, stats.impact_class, 0)
    scale = float(np.nanmax(np.abs(samples[ok]))) if ok.any() else 1.0
    tol = 10 * period_rtol * (1.0 + scale)
    period = reduce_periods(samples, period, tol)
    labels, reps = group_attractors(samples, period, impact, ok, shift=shift, tol=tol)

    counts = np.bincount(labels[labels >= 0], minlength=len(reps))
    order = np.argsort(-counts, kind="stable")
    relabel = np.full(len(reps) + 1, -1)
    relabel[order] = np.arange(len(reps))
    labels = np.where(labels >= 0, relabel[labels], -1)
    final = poincare[:, -1]
    attractors = []
    for new, old in enumerate(order):
        r = reps[old]
        p = int(period[r])
        attractors.append(Attractor(new, p, int(impact[r]), final[r], samples[r, -max(p, 1):], int(counts[old]),
                                    float(counts[old]) / n_members))
    return labels, period, impact, ok, final, tuple(attractors)


def basins(
    model: AbstractRattleModel,
    x_values,
    y_values,
    *,
    components: tuple[int, int] = (0, 1),
    base_state=None,
    phases=None,
    transient: float = 100.0,
    window: float = 6.0,
    max_period: int | None = None,
    rtol: float = 1e-8,
    atol: float = 1e-8,
    period_rtol: float = 1e-4,
    chunk: int = 256,
    samples_per_cycle: int = 32,
    max_steps: int = 50_000_000,
    engine: str = "auto",
) -> BasinMap:
    """Attractors and basins of ``model`` over a grid of initial states (method: module docstring).

    Args:
        model: a rattlejax model at one parameter point (e.g. ``GearRattle1DOF.paper_fig4(zeta=1e-2,
            pitch_errors=False)``).
        x_values, y_values: initial values of the state components ``components`` (indices or names of
            ``model.state_names``; default ``(0, 1)``: ``z`` and ``z'``, ``("z", "dz")``, for Eq. 7), shapes ``(nx,)``
            and ``(ny,)``.
        base_state: the other components (default: the rest state).
        phases: initial phases of the forcing, in excitation periods, each in ``[0, 1)``: the members start at
            ``t0 = phase * T_e`` (``None``, default: one grid at ``t0 = 0``, arrays of shape ``(nx, ny)``; a
            sequence adds a leading phase axis, ``(n_phases, nx, ny)``). All members are sampled at the same
            times, so a later phase has a transient shorter by its start time.
        transient: excitation periods from ``t = 0`` to the first sample (default 100), rounded up to whole mesh
            periods; with ``phases`` at least one excitation period.
        window: excitation periods sampled after the transient (default 6), ``samples_per_cycle`` per mesh
            period; the period is detected over its second half.
        max_period: longest period looked for, in mesh periods (default: half the window less one, 35 for
            the paper's case: up to period-2 subharmonics of the forcing, 24 mesh periods).
        rtol, atol: solver tolerances (default 1e-8).
        period_rtol: tolerance of the period detection and of the attractor grouping, relative to the state
            scale (default 1e-4).
        chunk: members per vmapped solve (one compilation for all chunks; the last is padded).
        samples_per_cycle: samples per mesh period for the impact classification (default 32).
        max_steps: step limit of each member's solve (diffrax).
        engine: ``"auto"`` (default): the exact affine engine for an Eq. 7 model in its scope whose phases all
            start on a mesh cycle (:mod:`rattlejax._dynamics.basins_affine`; ``rtol``, ``atol`` and ``max_steps``
            then do not apply), else diffrax; ``"affine"`` insists (``ValueError`` naming why it cannot),
            ``"diffrax"`` the vmapped diffrax solves. The map's ``engine`` names the one used.

    Returns:
        :class:`BasinMap`.
    """
    check_model(model, "basins")
    xs = np.atleast_1d(np.asarray(x_values, dtype=float))
    ys = np.atleast_1d(np.asarray(y_values, dtype=float))
    if xs.ndim != 1 or ys.ndim != 1 or xs.size == 0 or ys.size == 0 or not (np.all(np.isfinite(xs))
                                                                             and np.all(np.isfinite(ys))):
        raise ValueError("x_values and y_values must be non-empty 1-d sequences of finite numbers")
    n_state = len(model.state_names)
    if len(components) != 2:
        raise ValueError(f"components = {components!r} must be two state components (indices or names of "
                         f"{model.state_names})")
    i, j = (state_index(model, f"components[{n}]", c) for n, c in enumerate(components))
    if i == j:
        raise ValueError(f"components = {components} must name two different state components")
    base = model.rest_state() if base_state is None else jnp.asarray(base_state, dtype=float)
    if base.shape != (n_state,):
        raise ValueError(f"base_state has shape {base.shape}; expected ({n_state},)")
    transient = finite_float("transient", transient)
    window = finite_float("window", window)
    check_positive("transient", transient)
    check_positive("window", window)
    check_positive("rtol", rtol)
    check_positive("atol", atol)
    check_positive("period_rtol", period_rtol)
    chunk = check_int("chunk", chunk, lower=1)
    if phases is None:
        phase_list = np.zeros(1)
    else:
        phase_list = np.atleast_1d(np.asarray(phases, dtype=float))
        if phase_list.ndim != 1 or phase_list.size == 0 or not np.all((phase_list >= 0) & (phase_list < 1)):
            raise ValueError(f"phases = {phases!r} is out of range: allowed a non-empty 1-d sequence with "
                             "0 <= phase < 1 (excitation periods)")
        if transient < 1.0:
            raise ValueError(f"transient = {transient!r} is out of range: allowed transient >= 1 excitation period "
                             "with phases (every start must come before the first sample)")
    cycles_per_exc = float(model.excitation_period) / float(model.mesh_period)
    transient_cycles = int(math.ceil(transient * cycles_per_exc - 1e-9))
    n_cycles = max(4, int(math.ceil(window * cycles_per_exc - 1e-9)))
    # detect_period looks for p over the window's second half, so p <= n_cycles / 2 - 1
    max_period = n_cycles // 2 - 1 if max_period is None else check_int("max_period", max_period, lower=1)
    if 2 * (max_period + 1) > n_cycles:
        raise ValueError(f"max_period = {max_period} needs a window of at least {2 * (max_period + 1)} mesh periods "
                         f"(window = {window} excitation periods = {n_cycles} mesh periods)")
    spc = check_int("samples_per_cycle", samples_per_cycle, lower=2)
    # the forcing period in mesh periods, when it is a whole number: the phases of one subharmonic differ by it
    shift = int(round(cycles_per_exc)) if abs(cycles_per_exc - round(cycles_per_exc)) < 1e-9 else 1
    if max_period < cycles_per_exc:
        warnings.warn(f"basins: max_period = {max_period} mesh periods is below the forcing period "
                      f"({cycles_per_exc:g} mesh periods), so no orbit locked to the forcing can be found and such "
                      f"members read aperiodic: a window of at least {2 * (math.ceil(cycles_per_exc) + 1)} mesh "
                      f"periods ({(2 * (math.ceil(cycles_per_exc) + 1)) / cycles_per_exc:.3g} excitation periods) "
                      f"sees them (window = {window})", stacklevel=2)

    gp, gx, gy = np.meshgrid(phase_list, xs, ys, indexing="ij")
    n_members = gx.size
    y0 = np.tile(np.asarray(base), (n_members, 1))
    y0[:, i] = gx.ravel()
    y0[:, j] = gy.ravel()
    used, starts = basins_engine([model], engine, phase_list, cycles_per_exc)
    if used == "affine":
        ts, poincare, defl, rate, res = affine_basin_members(model, y0, starts[np.repeat(np.arange(phase_list.size),
                                                                                         xs.size * ys.size)],
                                                             transient_cycles, n_cycles, spc, chunk)
    else:
        t0 = gp.ravel() * float(model.excitation_period)
        size = min(chunk, n_members)
        total = padded_size(n_members, size)  # the last chunk padded with copies of the last member
        y0, t0 = pad_rows(y0, total), pad_rows(t0, total)

        f = lambda v: jnp.asarray(v, dtype=float)
        outs = []
        for s in range(0, y0.shape[0], size):
            out = _run_chunk(model, jnp.asarray(y0[s : s + size]), jnp.asarray(t0[s : s + size]), f(rtol), f(atol),
                             transient_cycles, n_cycles, spc, max_steps)
            outs.append([np.asarray(a) for a in out])
        ts, poincare, defl, rate, res = (np.concatenate([o[k] for o in outs])[:n_members] for k in range(5))
    labels, period, impact, ok, final, attractors = classify_members(
        ts, poincare, defl, rate, res, np.asarray(model.backlash_gap), max_period=max_period,
        period_rtol=period_rtol, shift=shift)
    shape = (xs.size, ys.size) if phases is None else (phase_list.size, xs.size, ys.size)
    return BasinMap(xs, ys, (i, j), tuple(model.state_names), labels.reshape(shape), period.reshape(shape),
                    impact.reshape(shape), final.reshape(shape + (n_state,)), ok.reshape(shape), attractors,
                    float(ts[0, -1]), None if phases is None else phase_list, used)


def basins_engine(models, engine: str, phases, cycles_per_exc: float) -> tuple[str, np.ndarray | None]:
    """``(engine, start cycle per phase)`` for :func:`basins` and :func:`rattlejax.multistability` (see
    :func:`basins`' ``engine``), decided on the host for every model in ``models`` (one per parameter value)."""
    from .._solver.affine_engine import resolve_engine
    from .._solver.solve import SolverSettings

    check_choice("engine", engine, ("auto", "affine", "diffrax"))
    used, _ = resolve_engine(SolverSettings(engine=engine), list(models), engines=("affine",))
    if used != "affine":
        return used, None
    starts, why = phase_cycles(phases, cycles_per_exc)
    if starts is None:
        if engine == "affine":
            raise ValueError(f"engine = 'affine' does not apply: {why}; use engine = 'auto' or 'diffrax'")
        return "diffrax", None
    return "affine", starts


__all__ = ["Attractor", "BasinMap", "basins", "basins_engine", "classify_members", "group_attractors", "reduce_periods", "sample_from"]
