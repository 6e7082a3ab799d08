"""Dual-stage dry-friction clutch with hysteresis in the first stage (Eq. 2 of the paper)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .smoothing import smooth_ramp, smooth_sign, smooth_step
from .._typing import Array, ArrayLike, Float
from .._validation import check_fields


class DualStageClutch(eqx.Module):
    r"""Eq. 2: torque ``T_c + T_cv`` transmitted by a dual-stage clutch as a function of the relative angle
    ``psi = phi1 - phi2`` [rad] and rate ``psi'`` [rad/s].

    - stage 1, ``|psi| <= Psi_lim``: ``T_c = k_c1 psi + (H_c / 2) sgn(psi')``, ``T_cv = c_c1 psi'``;
    - stage 2, ``|psi| > Psi_lim``: ``T_c = k_c2 (psi -+ Psi_lim) +- k_c1 Psi_lim``, ``T_cv = c_c2 psi'``
      (no hysteresis, as the paper states).

    Written as ``k_c1 psi + (k_c2 - k_c1) [r(psi - Psi_lim) - r(-psi - Psi_lim)]`` for the elastic part (``r`` =
    :func:`rattlejax.smooth_ramp`, continuous at ``+-Psi_lim``) and with the stage-1 indicator
    ``chi = s(psi + Psi_lim) - s(psi - Psi_lim)`` (``s`` = :func:`rattlejax.smooth_step`) for the hysteresis and
    the damping. As printed, the total torque jumps by ``H_c / 2`` when ``|psi|`` crosses ``Psi_lim`` while
    moving (the hysteresis switches off); the elastic part is continuous.

    Smoothing: ``angle_width`` [rad] rounds the stage transitions, ``rate_width`` [rad/s] replaces ``sgn(psi')``
    by a C1 ramp over ``|psi'| < rate_width/2`` (a very stiff viscous law near zero rate). ``jax.lax.sign`` (and
    the exact form here, ``rate_width = 0``) has zero derivative, so tangents and gradients through the friction
    jump need ``rate_width > 0``.

    Attributes:
        k1, k2: stage stiffnesses ``k_c1``, ``k_c2`` [N m / rad].
        psi_lim: transition angle ``Psi_lim`` [rad].
        hysteresis: ``H_c`` [N m] (the friction torque is ``H_c / 2``).
        c1, c2: stage viscous coefficients ``c_c1``, ``c_c2`` [N m s / rad].
        angle_width, rate_width: smoothing widths (0 = exact).
    """

    k1: Float[Array, ""]
    k2: Float[Array, ""]
    psi_lim: Float[Array, ""]
    hysteresis: Float[Array, ""]
    c1: Float[Array, ""]
    c2: Float[Array, ""]
    angle_width: Float[Array, ""]
    rate_width: Float[Array, ""]

    def __init__(self, k1, k2, psi_lim, hysteresis, c1=0.0, c2=0.0, angle_width=0.0, rate_width=0.0):
        f = lambda v: jnp.asarray(v, dtype=float)
        self.k1, self.k2, self.psi_lim, self.hysteresis = f(k1), f(k2), f(psi_lim), f(hysteresis)
        self.c1, self.c2, self.angle_width, self.rate_width = f(c1), f(c2), f(angle_width), f(rate_width)

    def __check_init__(self):
        check_fields(self, (("k1", "positive", "N m/rad", "k_c1"), ("k2", "positive", "N m/rad", "k_c2"),
                            ("psi_lim", "nonnegative", "rad"), ("hysteresis", "nonnegative", "N m", "hysteresis (H_c)"),
                            ("c1", "nonnegative", "N m s/rad", "c_c1"), ("c2", "nonnegative", "N m s/rad", "c_c2"),
                            ("angle_width", "nonnegative", "rad"), ("rate_width", "nonnegative", "rad/s")))

    def elastic(self, psi: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
        """Piecewise-linear spring torque (continuous)."""
        w = self.angle_width
        extra = smooth_ramp(psi - self.psi_lim, w) - smooth_ramp(-psi - self.psi_lim, w)
        return self.k1 * psi + (self.k2 - self.k1) * extra

    def stage1(self, psi: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
        """Stage-1 indicator ``chi`` (1 inside ``|psi| < Psi_lim``, 0 outside)."""
        w = self.angle_width
        return smooth_step(psi + self.psi_lim, w) - smooth_step(psi - self.psi_lim, w)

    def friction(self, psi, rate) -> Float[Array, "..."]:
        """Hysteresis torque ``(H_c / 2) sgn(psi') chi``."""
        return 0.5 * self.hysteresis * smooth_sign(rate, self.rate_width) * self.stage1(psi)

    def viscous(self, psi, rate) -> Float[Array, "..."]:
        """``T_cv = (c_c2 + (c_c1 - c_c2) chi) psi'``."""
        chi = self.stage1(psi)
        return (self.c2 + (self.c1 - self.c2) * chi) * rate

    def torque(self, psi, rate) -> Float[Array, "..."]:
        """Total clutch torque ``T_c + T_cv`` [N m]."""
        return self.elastic(psi) + self.friction(psi, rate) + self.viscous(psi, rate)

    def potential(self, psi) -> Float[Array, "..."]:
        """Elastic energy of the spring part [J] (exact form): integral of :meth:`elastic` from 0."""
        a = jnp.abs(psi)
        inner = 0.5 * self.k1 * a**2
        outer = 0.5 * self.k1 * self.psi_lim**2 + self.k1 * self.psi_lim * (a - self.psi_lim) + 0.5 * self.k2 * (a - self.psi_lim) ** 2
        return jnp.where(a <= self.psi_lim, inner, outer)
