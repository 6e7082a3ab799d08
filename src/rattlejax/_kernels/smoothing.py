"""Exact and smoothed forms of the three non-smooth primitives every kernel is built from.

All three take a width ``w >= 0``; ``w = 0`` is the exact (non-smooth) form, ``w > 0`` replaces the
breakpoint by a polynomial blend on the band ``|x| < w/2`` and leaves the function *exactly* unchanged
outside it (compact support, so the smoothed model differs from the exact one only near breakpoints).

With ``s = clip((x + w/2) / w, 0, 1)``:

- ``smooth_step(x, w)  = 3 s^2 - 2 s^3``          (C1 "smoothstep"; exact: Heaviside, 1/2 at 0)
- ``smooth_ramp(x, w)  = w (s^3 - s^4 / 2)``       (C2; its derivative is ``smooth_step``; exact: max(x, 0))
- ``smooth_sign(x, w)  = 2 smooth_step(x, w) - 1`` (C1; exact: sign(x))

The largest deviation from the exact form is ``3 w / 32`` for the ramp (at ``x = 0``) and ``1/2`` for the
step (at ``x = 0``, inside the band), so results converge as ``O(w)`` in the worst case.

Gradients: both branches of every ``jnp.where`` are finite for every input (the width in the smooth
branch is replaced by 1 where ``w == 0``: the "double where" of jax-md), so no NaN leaks into
gradients through the unused branch. The exact sign has zero derivative (as ``jax.lax.sign``):
use ``w > 0`` where derivatives through a jump are needed.
"""

from __future__ import annotations

import jax.numpy as jnp

from .._typing import ArrayLike, Float, Array


def _unit_coordinate(x, w):
    w_safe = jnp.where(w > 0, w, 1.0)
    s = jnp.clip((x + 0.5 * w_safe) / w_safe, 0.0, 1.0)
    return s, w_safe


def smooth_step(x: Float[ArrayLike, "..."], width: Float[ArrayLike, "..."] = 0.0) -> Float[Array, "..."]:
    """Heaviside step, exact at ``width = 0`` (value 1/2 at 0), else the C1 cubic smoothstep."""
    x = jnp.asarray(x)
    w = jnp.asarray(width, dtype=x.dtype)
    s, _ = _unit_coordinate(x, w)
    smooth = s * s * (3.0 - 2.0 * s)
    exact = jnp.where(x > 0, 1.0, jnp.where(x < 0, 0.0, 0.5))
    return jnp.where(w > 0, smooth, exact)


def smooth_ramp(x: Float[ArrayLike, "..."], width: Float[ArrayLike, "..."] = 0.0) -> Float[Array, "..."]:
    """``max(x, 0)``, exact at ``width = 0``, else C2 with ``d/dx = smooth_step(x, width)``."""
    x = jnp.asarray(x)
    w = jnp.asarray(width, dtype=x.dtype)
    s, w_safe = _unit_coordinate(x, w)
    blend = w_safe * s**3 * (1.0 - 0.5 * s)
    smooth = jnp.where(x >= 0.5 * w_safe, x, jnp.where(x <= -0.5 * w_safe, 0.0, blend))
    exact = jnp.maximum(x, 0.0)
    return jnp.where(w > 0, smooth, exact)


def smooth_sign(x: Float[ArrayLike, "..."], width: Float[ArrayLike, "..."] = 0.0) -> Float[Array, "..."]:
    """``sign(x)``, exact at ``width = 0``, else ``2 smooth_step(x, width) - 1``."""
    return 2.0 * smooth_step(x, width) - 1.0
