"""Lyapunov exponents of Eq. 3 driveline ensembles by tangent propagation through the driveline engine.

Method (issue 16; Benettin et al. 1980 for the QR scheme): every member integrates ``transient`` (state only) from
its initial state, then ``duration`` with ``k`` tangent vectors that take the engine's own Runge-Kutta steps (the
variational equation, state and tangents under one error control in the fixed-grid step and in its adaptive redo:
:mod:`rattlejax._solver.driveline_tangents`), re-orthonormalised by a QR decomposition at every mesh-cycle start
(interval = one mesh period ``T_z``); the exponents are the accumulated ``log R_ii`` over the elapsed time, in
1/s. The transient and the averaging window are whole mesh cycles (rounded; the averaging starts at a cycle
start).

Accuracy: the tangents are integrated by the same Runge-Kutta steps as the state, so they carry the state's
tolerance (``rtol``, the redo at ``rtol / 100``); ``tests/test_lyapunov_driveline.py`` checks Liouville's formula
(the sum of the six exponents against an independent diffrax integral of the Jacobian's trace) and the exponents
against the diffrax tangent flow of :func:`rattlejax.lyapunov_spectrum` on the same window.

Scope: the driveline engine's (:func:`rattlejax._solver.driveline_engine.driveline_unsupported`), and a smoothed
friction sign (``clutch.rate_width > 0``: the exact sign has zero derivative, so a tangent would silently drop
the friction jump).
"""

from __future__ import annotations

import dataclasses
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._ensembles.ensemble import stack_models
from .._models.driveline import Driveline3DOF
from .._solver.driveline_engine import driveline_unsupported
from .._solver.driveline_stream import stream_driveline
from .._solver.driveline_tangents import stream_driveline_tangents
from .._validation import check_choice, check_int, check_positive, finite_float
from .lyapunov_result import LyapunovResult, estimates


class _StateOnly(eqx.Module):
    """The streamed engine's observer for a transient: it keeps nothing."""

    def member_axes(self, acc):
        return self, acc

    def __call__(self, acc, y, e, k, index, is_sample):
        return acc


def _stacked(model):
    if jnp.ndim(model.params.inertia1) == 0:
        return stack_models([model]), False
    return model, True


def lyapunov_driveline(
    models: Driveline3DOF,
    *,
    duration: float,
    transient: float = 0.0,
    unit: str = "excitation",
    k: int = 1,
    y0=None,
    n_blocks: int = 10,
    rtol: float = 1e-8,
    steps_per_mesh: int = 32,
    devices: int | None = None,
) -> LyapunovResult:
    """The first ``k`` Lyapunov exponents of each member of an Eq. 3 driveline ensemble, on the driveline engine
    (module docstring: method, accuracy, scope).

    Args:
        models: one :class:`rattlejax.Driveline3DOF` or ``B`` of them stacked (:func:`rattlejax.stack_models`);
            stiffness, engine speed and harmonics shared by all members.
        duration: averaging window after the transient, in ``unit`` (rounded to whole mesh cycles; at least
            ``n_blocks`` of them).
        transient: state-only time before it, in ``unit`` (rounded to whole mesh cycles; default 0).
        unit: ``"excitation"`` (engine firing periods; default), ``"mesh"`` or ``"time"`` [s].
        k: exponents per member (1 to 6; 6 is the full spectrum).
        y0: initial states ``(B, 6)`` or ``(6,)`` at ``t = 0`` (default rest).
        n_blocks: blocks for the standard error (default 10).
        rtol: the engine's relative tolerance (its redo runs at ``rtol / 100``; absolute tolerances scale with each
            member's state, :func:`rattlejax.solve_driveline_ensemble`).
        steps_per_mesh: the engine's grid steps per mesh period (speed only).
        devices: local devices the members are split across (default all, at least 64 members each).

    Returns:
        :class:`rattlejax.LyapunovResult` with a leading member axis ``(B, ...)`` (none for one unstacked model), in
        1/s; ``engine = "driveline"``; ``success`` per member (transient and window without an engine flag, every
        value finite).

    Raises:
        ValueError: invalid arguments, a model out of the engine's scope (naming why), or an exact friction sign,
            before anything is compiled.
    """
    if not isinstance(models, Driveline3DOF):
        raise ValueError(f"models = {type(models).__name__} is not supported: allowed a Driveline3DOF (or stacked)")
    stacked, was_stacked = _stacked(models)
    why = driveline_unsupported([stacked])
    if why is not None:
        raise ValueError(f"the driveline engine cannot run these members: {why}")
    rate_width = np.asarray(stacked.params.clutch.rate_width, dtype=float)
    if np.any(rate_width <= 0):
        raise ValueError(f"clutch.rate_width = {float(np.min(rate_width))!r} is out of range: allowed > 0 (the exact "
                         "friction sign has zero derivative, so the tangents would drop the friction jump)")
    check_choice("unit", unit, ("time", "mesh", "excitation"))
    k = check_int("k", k, lower=1, upper=6)
    n_blocks = check_int("n_blocks", n_blocks, lower=2)
    check_positive("rtol", rtol)
    # the members share the time-only terms (checked above): member 0's periods are everyone's
    period = float(np.ravel(stacked.mesh_period)[0])
    scale = {"time": 1.0, "mesh": period, "excitation": float(np.ravel(stacked.excitation_period)[0])}[unit]
    duration = finite_float("duration", duration) * scale
    transient = finite_float("transient", transient) * scale
    check_positive("duration", duration)
    if transient < 0:
        raise ValueError(f"transient = {transient!r} is out of range: allowed transient >= 0")
    n_cycles, n_transient = int(round(duration / period)), int(round(transient / period))
    if n_cycles < n_blocks:
        raise ValueError(f"duration covers {n_cycles} mesh periods, fewer than n_blocks = {n_blocks}")
    b = int(stacked.params.inertia1.shape[0])
    y = jnp.zeros((b, 6)) if y0 is None else jnp.broadcast_to(jnp.asarray(y0, dtype=float), (b, 6))
    engine = dict(steps_per_mesh=steps_per_mesh, rtol=rtol, devices=devices)
    ok = jnp.ones((b,), bool)
    if n_transient > 0:
        y, code, *_ = stream_driveline(stacked, y, n_transient, _StateOnly(), (), samples_per_cycle=1, **engine)
        ok = code == 0
    _, code, *_, logs = stream_driveline_tangents(stacked, y, k, n_cycles, first_cycle=n_transient, **engine)
    ok = ok & (code == 0) & jnp.all(jnp.isfinite(logs), axis=(0, 2))
    member = functools.partial(estimates, interval=period, n_blocks=n_blocks)
    res = jax.vmap(lambda lg, o: member(lg, ok=o), in_axes=(1, 0))(logs, ok)
    res = dataclasses.replace(jax.tree_util.tree_map(np.asarray, res), engine="driveline")
    return res if was_stacked else jax.tree_util.tree_map(lambda a: a[0], res)


__all__ = ["lyapunov_driveline"]
