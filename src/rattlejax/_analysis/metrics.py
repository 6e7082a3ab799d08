"""Rattle metrics. Each states its formula; ``rattle_intensity`` is the smooth one designated for gradients."""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np

from .impacts import impact_statistics
from .._solver.solution import Solution


class NoRattleWarning(UserWarning):
    """A run whose steady window shows no impact: its "rattle" numbers measure something else (damper drag)."""


NO_RATTLE_MESSAGE = (
    "this configuration does not rattle: no impact in the steady window (the teeth stay in contact or the wheel "
    "floats in the gap); force metrics measure the damper, not impacts"
)


def rms_dynamic_force(force) -> np.ndarray:
    """``sqrt(mean((F - mean F)^2))`` over the samples (last axis): the RMS of the alternating mesh force, the
    quantity behind gear-noise levels (e.g. Kahraman and Singh, J. Sound Vib. 146 (1991))."""
    f = np.asarray(force)
    return np.sqrt(np.mean((f - f.mean(-1, keepdims=True)) ** 2, axis=-1))


def dynamic_load_factor(force, nominal: float = 1.0) -> np.ndarray:
    """``max |F| / F_nominal`` (ISO 6336's dynamic factor idea; ``nominal = 1`` for Eq. 7, whose forces are in
    units of the nominal load ``P_N``)."""
    return np.max(np.abs(np.asarray(force)), axis=-1) / nominal


def rattle_intensity(model, ts, ys):
    """Smooth rattle intensity, designated for gradients:

    ``R = sqrt( mean_t ( F(t) - mean_t F )^2 )`` with ``F`` the dynamic mesh force of the model at the saved
    times (an RMS of the alternating mesh force: elastic tooth force plus mesh damping force). It measures
    rattle only where the teeth hit: check :func:`solution_metrics` (``rattles``, ``elastic_share``) first; with
    damping acting in the gap and no impacts, ``R`` is all damper drag. Written in JAX, so it differentiates
    through the solution; it is smooth in the parameters wherever the trajectory is, i.e. with smoothed kernels
    (``backlash_width > 0``, a smoothed clutch) and in periodic regimes. In chaotic regimes, gradients of
    long-time averages are ill-conditioned: average over an ensemble.

    Args:
        model: the model that produced ``ys``.
        ts: save times, shape ``(n,)``; ys: states, shape ``(n, n_state)``.
    """
    force = jax.vmap(model.mesh_force)(ts, ys)
    return jnp.sqrt(jnp.mean((force - jnp.mean(force)) ** 2))


def solution_metrics(sol: Solution, steady_from: float | None = None, *, warn: bool = True) -> dict[str, np.ndarray]:
    """Rattle metrics of a solution with dense save times, over its steady window.

    The window is the saved samples with ``t >= steady_from`` (model time; default: all saved samples, so pass
    ``save_from=`` to :func:`rattlejax.solve` to leave the transient out). Returns impact class and rates (see
    :class:`rattlejax.ImpactStatistics`; crossings from the samples, speeds from the model's ``mesh_rate``),
    ``fraction_contact``, ``rattles`` (at least one impact), RMS of the alternating mesh force
    (``rms_dynamic_force``) and of its two parts (``rms_elastic_force``: the tooth/impact force;
    ``rms_damping_force``: the mesh damper), ``elastic_share = e^2 / (e^2 + d^2)`` of those two RMS values, and the
    dynamic load factor ``max |F|`` (a factor for Eq. 7 only, whose forces are in units of the nominal load; in N
    for Eq. 6 and the drivelines, which have no nominal load to divide by: there it is the peak mesh force). Members or samples that failed (non-finite) give NaN metrics, never
    numbers computed over NaN samples.

    Warns (:class:`NoRattleWarning`) when a successful member has no impact in the window, unless ``warn=False``.
    """
    ts = np.asarray(sol.ts)
    keep = np.ones(ts.shape[-1], bool) if steady_from is None else ts[(0,) * (ts.ndim - 1)] >= steady_from
    if keep.sum() < 2:
        raise ValueError(f"steady_from = {steady_from!r} leaves fewer than 2 samples (saved t in [{ts.min()}, {ts.max()}])")
    pick = lambda a: np.asarray(a)[..., keep]  # noqa: E731
    d, rate, ts = pick(sol.mesh_deflection()), pick(sol.mesh_rate()), ts[..., keep]
    elastic, damping = pick(sol.elastic_force()), pick(sol.damping_force())
    force = elastic + damping  # the mesh force of every model is this sum (no third evaluation)
    stats = impact_statistics(ts, d, rate, np.asarray(sol.model.backlash_gap))
    e_rms, d_rms = rms_dynamic_force(elastic), rms_dynamic_force(damping)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(e_rms**2 + d_rms**2 > 0, e_rms**2 / (e_rms**2 + d_rms**2), 0.0)
    out = {
        "impact_class": stats.impact_class,
        "rattles": stats.rattles,
        "impact_rate": stats.impact_rate,
        "back_impact_rate": stats.back_impact_rate,
        "impact_energy_rate": stats.impact_energy_rate,
        "fraction_contact": stats.fraction_contact,
        "fraction_gap": stats.fraction_gap,
        "fraction_back": stats.fraction_back,
        "rms_dynamic_force": rms_dynamic_force(force),
        "rms_elastic_force": e_rms,
        "rms_damping_force": d_rms,
        "elastic_share": share,
        "dynamic_load_factor": dynamic_load_factor(force),
    }
    ok = np.asarray(np.all(np.isfinite(d), -1) & np.all(np.isfinite(force), -1) & np.asarray(sol.success))
    if not np.all(ok):
        out = {k: np.where(ok, v.astype(float), np.nan) for k, v in out.items()}
    if warn and np.any(ok & ~np.asarray(stats.rattles)):
        warnings.warn(NO_RATTLE_MESSAGE, NoRattleWarning, stacklevel=2)
    return out
