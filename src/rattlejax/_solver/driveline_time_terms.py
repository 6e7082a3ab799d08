"""The driveline engine's time-only terms over one grid step as polynomials shared by the redo buffer.

Why: the adaptive redo of :mod:`rattlejax._solver.driveline_engine` evaluates ``k(t)`` (Eq. 8) and the engine
harmonics ``T_e(t) - T_e0`` (Eq. 4) at every stage of every sub-step, at each lane's own time. Evaluated per lane
(a floor, a division and four ramps for ``k``, a ``sin`` per harmonic) they took more than half of the redo's time
(issue 16, ``benchmarks/README.md``). Inside one grid step both are polynomials in time, or as close to one as
float64 can tell:

- ``k(t)`` of a :class:`rattlejax.SatoStiffness` is piecewise linear between its kinks (``width = 0``) and
  piecewise quartic inside each rounding band (``width > 0``, :func:`rattlejax.smooth_ramp` is ``w s^3 (1 - s / 2)``
  in a coordinate linear in ``t``). The grid lands on every kink and band edge (:func:`piece_phases`), so on a
  grid step ``k`` *is* one polynomial of degree 1 or 4 (0 for a :class:`rattlejax.ConstantStiffness`); it is
  recovered exactly (to rounding) by interpolation at Chebyshev nodes inside the step.
- ``T_e(t_m + tau) = sum_l A_l sin(theta_l + l w tau)`` has the Taylor coefficients
  ``sum_l A_l (l w)^n / n! sin(theta_l + n pi / 2)``; the degree is the smallest whose remainder bound
  ``sum_l |A_l| (l w h / 2)^(D+1) / (D+1)!`` is below ``1e-17 sum_l |A_l|`` (:func:`polynomial_degrees`).

The coefficients are computed once per grid step (scalars, shared by all lanes) in the coordinate
``u = (t - t_m) / (h / 2)`` on ``[-1, 1]``; a lane then pays one Horner evaluation per term.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from .._kernels.stiffness import ConstantStiffness, SatoStiffness

#: the remainder bound of the harmonics' Taylor polynomial, relative to the sum of the amplitudes
TAYLOR_TOLERANCE = 1e-17
#: above this degree the harmonics are evaluated per lane, as before (a grid step many periods of a harmonic long)
MAX_DEGREE = 24


def piece_phases(stiffness) -> np.ndarray:
    """Host side: the phases (fractions of the mesh period) where ``k(t)`` changes polynomial piece: the kinks of
    Eq. 8 and, for a rounded :class:`rattlejax.SatoStiffness` (``width > 0``), the two edges of each rounding band.
    The driveline engine's grid lands on every one."""
    kinks = np.asarray(stiffness.kink_phases(), dtype=float).reshape(-1)
    if isinstance(stiffness, SatoStiffness):
        w = float(np.asarray(stiffness.width))
        if w > 0:
            kinks = np.concatenate([kinks, kinks - 0.5 * w, kinks + 0.5 * w])
    return kinks


def polynomial_degrees(stiffness, engine, h_max: float) -> tuple[int, int] | None:
    """Host side: ``(degree of k, degree of the harmonics)`` on grid steps at most ``h_max`` [s] long, or None when
    a polynomial would need more than ``MAX_DEGREE`` terms (then the redo evaluates both per lane) or the stiffness
    is neither Sato nor constant."""
    if isinstance(stiffness, ConstantStiffness):
        deg_k = 0
    elif isinstance(stiffness, SatoStiffness):
        deg_k = 4 if float(np.asarray(stiffness.width)) > 0 else 1
    else:
        return None
    amps = np.abs(np.asarray(engine.amplitudes, dtype=float)).reshape(-1)
    if amps.size == 0 or amps.sum() == 0:
        return deg_k, 0
    x = np.arange(1, amps.size + 1) * float(engine.fundamental) * 0.5 * float(h_max)
    for d in range(MAX_DEGREE + 1):
        if np.sum(amps * x ** (d + 1)) / math.factorial(d + 1) <= TAYLOR_TOLERANCE * amps.sum():
            return deg_k, d
    return None


def step_polynomials(t0, h, stiffness, engine, period, degrees: tuple[int, int]):
    """The coefficients (in ``u = (t - t_m) / (h / 2)``, lowest first) of ``k`` and of ``T_e - T_e0`` on the grid
    step ``[t0, t0 + h]``, ``t_m = t0 + h / 2``: ``(t_m, h / 2, c_k (deg_k + 1,), c_te (deg_te + 1,))``. Scalars in,
    scalars out: once per grid step, shared by every lane of the redo buffer."""
    deg_k, deg_te = degrees
    half = 0.5 * h
    tm = t0 + half
    # k: interpolation at Chebyshev nodes inside the step (never on its ends, where a kink may sit)
    j = np.arange(deg_k + 1)
    nodes = np.cos(np.pi * (j + 0.5) / (deg_k + 1))
    vander = np.vander(nodes, deg_k + 1, increasing=True)
    c_k = jnp.asarray(np.linalg.inv(vander)) @ stiffness(tm + half * jnp.asarray(nodes), period)
    # the harmonics: exact Taylor coefficients at t_m, scaled to u
    amps, phases = jnp.asarray(engine.amplitudes), jnp.asarray(engine.phases)
    w = jnp.arange(1, amps.shape[-1] + 1, dtype=amps.dtype) * engine.fundamental
    theta = w * tm + phases
    n = np.arange(deg_te + 1)
    inv_fact = jnp.asarray([1.0 / math.factorial(int(i)) for i in n])
    s, c = jnp.sin(theta), jnp.cos(theta)
    rot = jnp.stack([s, c, -s, -c])[n % 4]  # sin(theta + n pi / 2), the n-th derivative's phase, exactly
    c_te = jnp.sum(amps[None, :] * (w * half)[None, :] ** jnp.asarray(n, dtype=amps.dtype)[:, None] * rot, axis=-1)
    return tm, half, c_k, c_te * inv_fact


def horner(c, u):
    """``sum_n c[n] u^n`` for a short static coefficient vector ``c`` and any ``u``."""
    out = jnp.zeros_like(u) + c[-1]
    for i in range(c.shape[0] - 2, -1, -1):
        out = out * u + c[i]
    return out


__all__ = ["horner", "piece_phases", "polynomial_degrees", "step_polynomials"]
