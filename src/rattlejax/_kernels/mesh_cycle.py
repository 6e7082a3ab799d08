"""Mesh-cycle bookkeeping shared by the stiffness, the pitch deviations and the solver's jump times.

Mesh cycle ``n`` covers ``[n T_z, (n+1) T_z)``. The boundaries handed to the solver as ``jump_ts`` are
computed as ``n * T_z`` in floating point; :func:`cycle_index` compares against exactly those numbers, so the
vector field evaluated just after a boundary (diffrax steps to ``nextafter`` of a jump) always sees the new
cycle and just before it the old one. A plain ``floor(t / T_z)`` can be off by one there from rounding, which
would give a Runge-Kutta step a wrong first stage.
"""

from __future__ import annotations

import jax.numpy as jnp

from .._typing import Array, ArrayLike, Float


def cycle_index(t: Float[ArrayLike, "..."], period: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
    """Index ``n`` (as a float) of the mesh cycle containing ``t``: ``n T_z <= t < (n+1) T_z``."""
    t = jnp.asarray(t)
    n = jnp.floor(t / period)
    n = jnp.where(t < n * period, n - 1.0, n)
    n = jnp.where(t >= (n + 1.0) * period, n + 1.0, n)
    return n


def cycle_time(t: Float[ArrayLike, "..."], period: Float[ArrayLike, "..."]):
    """Return ``(n, tau)`` with ``tau = t - n T_z`` in ``[0, T_z)`` (cyclic time of Eq. 8)."""
    n = cycle_index(t, period)
    return n, jnp.asarray(t) - n * period


def cycle_boundaries(t0: float, t1: float, period: float) -> tuple[int, int]:
    """First and one-past-last cycle indices whose start lies strictly inside ``(t0, t1)`` (host side)."""
    import math

    first = math.floor(t0 / period) + 1
    last = math.ceil(t1 / period)
    return first, max(first, last)
