"""Largest Lyapunov exponent per attractor, with its spread over initial conditions and over tolerances.

Method: for every attractor of a :class:`rattlejax.BasinMap`, up to ``members`` grid members on it (evenly
spread over its members) are continued from their end states with the tangent method
(:func:`rattlejax.lyapunov_traced`: jvp tangent, QR once per mesh period; Benettin et al. 1980) at each of the
tolerances ``rtols``; all members and tolerances run in one vmapped call. The result keeps every exponent, so
the uncertainty of an attractor's exponent can be read as what it is: the spread over initial conditions on
the same attractor, the change with the tolerance, and the block standard error along one trajectory
(the only measure a single run gives, which does not see which attractor the run landed on).

Engines. For an Eq. 7 model in the affine engine's scope (``engine = "auto"``, the default) the runs go through
the exact affine engine instead (:func:`rattlejax.lyapunov_affine`, started at the map's end time, a mesh-cycle
start). It has no tolerance: each member runs from its end state and from that state shifted by
``perturbation`` (relative, per component), and the spread between the two runs stands where the spread over
tolerances stands on diffrax. On a chaotic attractor both measure the same thing, the finite-time spread of
trajectories that part at the 1e-9 level (which a tolerance's error also does); on a periodic orbit the affine
runs agree to rounding, where diffrax's differ by the integration error.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .basins import BasinMap
from .lyapunov import _check_smooth_clutch, lyapunov_traced
from .lyapunov_affine import lyapunov_affine
from .._ensembles.ensemble import stack_models
from .._validation import check_choice, check_int, check_positive, finite_float


@dataclasses.dataclass(frozen=True)
class AttractorLyapunov:
    """Largest exponents per attractor (per unit model time).

    Attributes:
        names: the attractors' names (:attr:`rattlejax.Attractor.name`), shape ``(n_attractors,)``.
        members: grid indices ``(ix, iy)`` (``(iphase, ix, iy)`` for a several-phase map) of the members used,
            shape ``(n_attractors, n_members, 2 or 3)`` (``-1`` where an attractor has fewer members).
        rtols: the tolerances (``atol = rtol``), shape ``(n_tol,)``; on the affine engine NaN per run (it has none).
        exponents: ``(n_attractors, n_members, n_tol)``, NaN where no member or the solve failed; the last axis
            holds the runs named in ``runs``.
        block_stderr: the block standard error of each run, same shape.
        mean: mean over members and tolerances, shape ``(n_attractors,)``.
        spread_members: standard deviation over members at the tightest tolerance, shape ``(n_attractors,)``.
        spread_tolerance: largest change of a member's exponent between its runs (tolerances; on the affine
            engine the start and the shifted start: module docstring), shape ``(n_attractors,)``.
        duration: averaging time per run (model time).
        engine: ``"diffrax"`` or ``"affine"`` (module docstring).
        runs: what each run along the last axis of ``exponents`` is (``"rtol 1e-08"``, ``"start"``,
            ``"start shifted 1e-09"``).
        perturbation: the affine engine's start shift (None on diffrax).
    """

    names: tuple[str, ...]
    members: np.ndarray
    rtols: np.ndarray
    exponents: np.ndarray
    block_stderr: np.ndarray
    mean: np.ndarray
    spread_members: np.ndarray
    spread_tolerance: np.ndarray
    duration: float
    engine: str = "diffrax"
    runs: tuple[str, ...] = ()
    perturbation: float | None = None

    def summary(self) -> str:
        """One line per attractor. A spread needs two runs to compare: with one member (or one tolerance) it reads
        ``n/a``, not 0; an exponent within two block standard errors of zero is marked as not resolved."""
        lines = []
        n_tol = len(self.rtols)
        unstable = self.unstable_periodic()
        for a, name in enumerate(self.names):
            n_mem = int(np.sum(np.isfinite(self.exponents[a, :, -1])))
            members = f"{self.spread_members[a]:.2g}" if n_mem > 1 else f"n/a ({n_mem} member)"
            tolerance = f"{self.spread_tolerance[a]:.2g}" if n_tol > 1 else "n/a (1 tolerance)"
            over = ("over tolerance" if self.perturbation is None else
                    f"over a {self.perturbation:.0e} start shift")
            err = float(np.nanmean(self.block_stderr[a]))
            unresolved = "; within 2 block stderr of 0: sign not resolved" if abs(self.mean[a]) <= 2 * err else ""
            if a in unstable:
                unresolved += ("; positive for a periodic group: its members shadowed an unstable orbit over the "
                               "basin window, they are not on an attractor (a longer window finds them aperiodic)")
            lines.append(f"{name}: lambda_1 = {self.mean[a]:.5g} (spread over members {members}, {over} "
                         f"{tolerance}, block stderr {err:.2g}{unresolved})")
        return "\n".join(lines)

    def unstable_periodic(self) -> list[int]:
        """The attractors named periodic (``"period p ..."``) whose largest exponent is positive beyond two block
        standard errors: a periodic orbit that attracts has ``lambda_1 <= 0`` (its Floquet exponents), so their
        members only shadowed an unstable orbit over the basin map's window (e.g. a member of the zeta = 1e-2 basins
        that repeated after 24 mesh periods to 1e-4 over the window and has the chaotic transient's +0.006)."""
        out = []
        for a, name in enumerate(self.names):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                err = float(np.nanmean(self.block_stderr[a]))
            if name.startswith("period") and self.mean[a] > 2 * err:
                out.append(a)
        return out


@eqx.filter_jit
def _run(model, y0s, rtols, t0, interval, n_intervals: int, n_cycles: int, n_blocks: int, max_steps: int):
    def one(y, rtol):
        return lyapunov_traced(model, y, t0, interval, n_intervals, 1, rtol, rtol, n_cycles=n_cycles,
                               max_steps=max_steps, n_blocks=n_blocks)

    return jax.vmap(one)(y0s, rtols)


def attractor_lyapunov(
    model,
    basin: BasinMap,
    *,
    members: int = 4,
    duration: float = 20.0,
    rtols=(1e-8, 1e-10),
    n_blocks: int = 10,
    max_steps_per_interval: int = 100_000,
    engine: str = "auto",
    perturbation: float = 1e-9,
) -> AttractorLyapunov:
    """Largest Lyapunov exponent of each attractor of ``basin`` (method: module docstring).

    Args:
        model: the model ``basin`` was computed for.
        basin: :func:`rattlejax.basins` result; its members' end states at ``basin.t_end`` are the starts.
        members: members per attractor (default 4), evenly spread over the attractor's members in grid order.
        duration: averaging time in excitation periods (default 20), re-orthonormalised once per mesh period.
        rtols: tolerances (``atol = rtol``) each member is run at (default ``(1e-8, 1e-10)``).
        n_blocks: blocks of the block standard error.
        max_steps_per_interval: step limit per mesh period (diffrax).
        engine: ``"auto"`` (default: the affine engine for an Eq. 7 model in its scope, else diffrax),
            ``"affine"`` (insists: ``ValueError`` naming why it cannot) or ``"diffrax"``; ``rtols`` and
            ``max_steps_per_interval`` apply to diffrax only.
        perturbation: the relative shift of the second affine run's start (default 1e-9; module docstring).

    Returns:
        :class:`AttractorLyapunov`.
    """
    if not isinstance(basin, BasinMap):
        raise ValueError("basin must be a rattlejax.BasinMap (from rattlejax.basins)")
    _check_smooth_clutch(model)
    members = check_int("members", members, lower=1)
    duration = finite_float("duration", duration)
    check_positive("duration", duration)
    tols = np.atleast_1d(np.asarray(rtols, dtype=float))
    check_positive("rtols", tols)
    n_blocks = check_int("n_blocks", n_blocks, lower=2)
    check_choice("engine", engine, ("auto", "affine", "diffrax"))
    perturbation = finite_float("perturbation", perturbation)
    check_positive("perturbation", perturbation)
    interval = float(model.mesh_period)
    n_intervals = int(math.ceil(duration * float(model.excitation_period) / interval - 1e-9))
    if n_intervals < n_blocks:
        raise ValueError(f"duration covers {n_intervals} mesh periods, fewer than n_blocks = {n_blocks}")
    n_att = len(basin.attractors)
    picked = np.full((n_att, members, basin.label.ndim), -1, dtype=int)
    for a in range(n_att):
        idx = np.argwhere(basin.label == a)
        take = idx[np.unique(np.linspace(0, len(idx) - 1, min(members, len(idx))).round().astype(int))]
        picked[a, : len(take)] = take
    valid = picked[..., 0] >= 0
    flat = picked[valid]
    starts = basin.final[tuple(flat.T)]
    used, first_cycle = _engine(model, engine, basin.t_end, interval)
    if used == "affine":
        runs = ("start", f"start shifted {perturbation:.0e}")
        tols = np.full(2, np.nan)
        y0s = np.stack([starts, starts + perturbation * (1.0 + np.abs(starts))], axis=1).reshape(-1, 2)
        res = lyapunov_affine(stack_models([model] * len(y0s)), duration=n_intervals, unit="mesh", y0=y0s,
                              first_cycle=first_cycle, n_blocks=n_blocks)
    else:
        runs = tuple(f"rtol {r:.0e}" for r in tols)
        y0s = np.repeat(starts, tols.size, axis=0)
        rt = np.tile(tols, len(starts))
        n_cycles = n_intervals + 3
        res = _run(model, jnp.asarray(y0s), jnp.asarray(rt), jnp.asarray(basin.t_end), jnp.asarray(interval),
                   n_intervals, n_cycles, n_blocks, max_steps_per_interval)
    lam = np.where(np.asarray(res.success), np.asarray(res.exponents)[:, 0], np.nan).reshape(len(starts), tols.size)
    err = np.asarray(res.stderr)[:, 0].reshape(len(starts), tols.size)
    exps = np.full((n_att, members, tols.size), np.nan)
    errs = np.full_like(exps, np.nan)
    exps[valid], errs[valid] = lam, err
    with warnings.catch_warnings():  # all-NaN rows (every run of an attractor failed) stay NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(exps, axis=(1, 2))
        tight = exps[..., 0 if used == "affine" else np.argmin(tols)]
        spread_m = np.where(np.sum(np.isfinite(tight), axis=1) > 1, np.nanstd(tight, axis=1, ddof=1), 0.0)
        spread_t = np.nanmax(np.nanmax(exps, axis=2) - np.nanmin(exps, axis=2), axis=1)
    out = AttractorLyapunov(tuple(a.name for a in basin.attractors), picked, tols, exps, errs, mean, spread_m,
                            spread_t, n_intervals * interval, used, runs,
                            perturbation if used == "affine" else None)
    for a in out.unstable_periodic():
        warnings.warn(f"attractor {out.names[a]!r} has lambda_1 = {out.mean[a]:.3g} > 0: a periodic orbit that "
                      "attracts has lambda_1 <= 0, so its members shadowed an unstable orbit over the basin window "
                      "(a longer basins window finds them aperiodic)", stacklevel=2)
    return out


def _engine(model, engine: str, t_end: float, interval: float) -> tuple[str, int]:
    """``(engine, start cycle)``: the affine engine starts at a mesh-cycle start, which a basin map's end time is
    (its transient and window are whole mesh periods)."""
    from .._solver.affine_engine import resolve_engine
    from .._solver.solve import SolverSettings

    used, _ = resolve_engine(SolverSettings(engine=engine), [model], engines=("affine",))
    cycle = t_end / interval
    if used == "affine" and abs(cycle - round(cycle)) > 1e-9 * max(1.0, cycle):
        if engine == "affine":
            raise ValueError(f"engine = 'affine' does not apply: the map's end time {t_end!r} is not a mesh-cycle "
                             f"start; use engine = 'auto' or 'diffrax'")
        used = "diffrax"
    return used, int(round(cycle)) if used == "affine" else 0


__all__ = ["AttractorLyapunov", "attractor_lyapunov"]
