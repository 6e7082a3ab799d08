"""Location of the smooth-piece boundaries of Eq. 3 inside one Runge-Kutta step, for the driveline engine's
adaptive redo.

Eq. 3's right-hand side is smooth inside each piece of :func:`rattlejax._solver.driveline_members.zone`
(backlash flank, band or gap; clutch stage or its band; friction sign or its band) and only continuous (the
smoothed kernels: its derivative jumps) or discontinuous (the exact ones) across a piece boundary. A step that
straddles a boundary loses the pair's order and its error estimate: an error controller alone then shrinks the
step around every boundary by trial and error (issue 16: 44 % of the redo's sub-steps were rejected). Here the
boundary is *located* instead: the three scalars the pieces depend on, the backlash coordinate
``d = r3 psi3 + e``, the clutch angle ``psi1`` and its rate ``psi1'``, are interpolated over the step by cubic
Hermite polynomials from the step's end values and derivatives (``d' = r3 psi3'``, ``psi1'`` and the field's
``psi1''``: the first and last stage of an FSAL pair, no extra evaluation). Where a scalar's piece differs
between the step's ends, the boundary next to the start's piece in the direction of motion is found on its cubic
by Newton's method from the secant; the earliest of the three is the step's crossing. The redo then steps to it.
A retry that lands short of the boundary (its interpolant came from the step that straddled it) is continued
by :func:`next_crossing`, the retry's own interpolant extended past its end, which after any sub-step in one piece
also predicts where the next one meets a boundary (Hairer, Norsett and Wanner, Solving ODEs I, II.6, dense output
and event location; Shampine and Thompson, "Event location for ordinary differential equations", Comput. Math.
Appl. 39 (2000) 43-54).
"""

from __future__ import annotations

import jax.numpy as jnp

#: Newton iterations on the cubic from the secant (clipped to the step). A search for the first piece change on
#: 8 samples per step (which would also find a boundary entered and left inside the step) gave the same
#: sub-steps and errors to 0.2 % and cost more (2026-12-25)
NEWTON = 4


def _hermite(x0, v0, x1, v1, h, th):
    """The cubic Hermite interpolant of ``x`` over a step of size ``h`` at the fractions ``th`` and its derivative
    with respect to ``th``."""
    th2 = th * th
    th3 = th2 * th
    p = (2 * th3 - 3 * th2 + 1) * x0 + (th3 - 2 * th2 + th) * h * v0 + (3 * th2 - 2 * th3) * x1 + (th3 - th2) * h * v1
    dp = (6 * th2 - 6 * th) * (x0 - x1) + (3 * th2 - 4 * th + 1) * h * v0 + (3 * th2 - 2 * th) * h * v1
    return p, dp


def _scalars(y, f, e, m):
    """``(value, rate, bounds)`` of the three scalars the pieces depend on (bounds: a tuple of ``(cap,)`` arrays,
    ascending; the pieces of :func:`rattlejax._solver.driveline_members.zone`)."""
    c = m.clutch
    hw, aw, rw = 0.5 * m.width, 0.5 * c.angle_width, 0.5 * c.rate_width
    return (
        (m.r3 * y[2] + e, m.r3 * y[5], (-m.eta - hw, -m.eta + hw, -hw, hw)),
        (y[0], y[3], (-c.psi_lim - aw, -c.psi_lim + aw, c.psi_lim - aw, c.psi_lim + aw)),
        (y[3], f[3], (-rw, rw)),
    )


def _piece(x, bounds):
    """The piece of ``x`` between the ascending ``bounds``: how many of them it is above."""
    return sum((x > b).astype(jnp.int32) for b in bounds)


def _newton(x0, v0, x1, v1, h, b, r, lo, hi, newton):
    """Newton's method on the cubic Hermite interpolant for the fraction where it equals ``b``, from ``r``, each
    iterate clipped to ``[lo, hi]`` (no step where the cubic is flat)."""
    for _ in range(newton):
        q, dq = _hermite(x0, v0, x1, v1, h, r)
        r = jnp.clip(jnp.where(dq != 0, r - (q - b) / jnp.where(dq != 0, dq, 1.0), r), lo, hi)
    return r


def _first_root(x0, v0, x1, v1, bounds, h, newton):
    """The fraction ``(cap,)`` of the step where the interpolant of one scalar reaches the first boundary between
    the pieces of its ends, ``inf`` where both ends are in one piece."""
    pa, pb = _piece(x0, bounds), _piece(x1, bounds)
    # the boundary crossed first: the one above the start's piece when moving up, the one below when moving down
    k = jnp.where(pb > pa, pa, pa - 1)
    b = sum(jnp.where(k == i, bi, 0.0) for i, bi in enumerate(bounds))
    den = x1 - x0
    r = jnp.clip((b - x0) / jnp.where(den != 0, den, 1.0), 0.0, 1.0)
    r = _newton(x0, v0, x1, v1, h, b, r, 0.0, 1.0, newton)
    return jnp.where(pa != pb, r, jnp.inf)


def _next_root(x0, v0, x1, v1, bounds, h, newton, reach):
    """The fraction in ``(1, 1 + reach]`` where the interpolant of one scalar, continued past the step's end,
    reaches the boundary next to the end's piece in the direction of its rate, ``inf`` where it does not."""
    k = jnp.where(v1 > 0, _piece(x1, bounds), _piece(x1, bounds) - 1)
    b = sum(jnp.where(k == i, bi, 0.0) for i, bi in enumerate(bounds))
    has = (k >= 0) & (k < len(bounds)) & (v1 != 0)
    r = 1.0 + (b - x1) / jnp.where(v1 != 0, v1 * h, 1.0)  # the end's tangent line
    r = _newton(x0, v0, x1, v1, h, b, jnp.clip(r, 1.0, 1.0 + reach), 1.0, 1.0 + reach, newton)
    q, _ = _hermite(x0, v0, x1, v1, h, r)
    # converged onto the boundary (to rounding of the boundary's size), not stopped at the clip
    hit = has & (r > 1.0) & (r < 1.0 + reach) & (jnp.abs(q - b) <= 1e-9 * (jnp.abs(b) + jnp.abs(x1 - x0)))
    return jnp.where(hit, r, jnp.inf)


def _earliest(root, y0, f0, y1, f1, h, e, m):
    """The smallest of ``root(x0, v0, x1, v1, bounds)`` over the three scalars ``(cap,)``."""
    theta = jnp.full(h.shape, jnp.inf, h.dtype)
    for (x0, v0, bounds), (x1, v1, _) in zip(_scalars(y0, f0, e, m), _scalars(y1, f1, e, m)):
        theta = jnp.minimum(theta, root(x0, v0, x1, v1, bounds))
    return theta


def next_crossing(y0, f0, y1, f1, h, e, m, *, newton: int = NEWTON, reach: float = 0.5):
    """Where a step in one piece, continued, would reach the next piece boundary: the fraction ``theta`` in
    ``(1, 1 + reach]`` ``(cap,)`` of the step ``h`` at which the step's cubic Hermite interpolants, continued past
    its end, first meet the boundary next to the end's pieces (in the direction each scalar moves), ``inf`` where
    none is met within ``reach``. Arguments as :func:`first_crossing`.

    This is an extrapolation, good over a short gap. A located retry lands on its boundary to 1e-4 to 1e-2 of its size
    (its interpolant comes from the step that straddled the boundary); the retry's own interpolant comes from a step
    in one piece, and its continuation over the remaining gap lands much closer. The redo uses it after every
    sub-step in one piece, as a prediction of where the next one must stop."""
    return _earliest(lambda x0, v0, x1, v1, b: _next_root(x0, v0, x1, v1, b, h, newton, reach), y0, f0, y1, f1, h,
                     e, m)


def first_crossing(y0, f0, y1, f1, h, e, m, *, newton: int = NEWTON):
    """The fraction ``theta`` ``(cap,)`` of a step of size ``h`` ``(cap,)`` from ``y0`` to ``y1`` (states, tuples or
    arrays of six ``(cap,)`` rows) where the state first reaches a boundary of its start's smooth piece of Eq. 3
    (on the cubic Hermite interpolants of the backlash coordinate, the clutch angle and the clutch rate; ``f0``,
    ``f1`` the field at the ends), ``inf`` where both ends lie in the same pieces (a boundary entered and left
    inside the step is not seen here). ``e``, ``m``: the lanes' transmission errors and coefficients
    (:class:`rattlejax._solver.driveline_members.Members`)."""
    return _earliest(lambda x0, v0, x1, v1, b: _first_root(x0, v0, x1, v1, b, h, newton), y0, f0, y1, f1, h, e, m)


__all__ = ["first_crossing", "next_crossing"]
