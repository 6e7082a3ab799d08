"""Time-varying mesh stiffness: Sato-type trapezoid (Eq. 8) and a constant option.

Stiffness values are dimensionless, referred to the single-pair stiffness ``k_gl`` (1 = one pair in mesh).
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp

from .mesh_cycle import cycle_time
from .smoothing import smooth_ramp
from .._typing import Array, ArrayLike, Float
from .._validation import check_nonnegative, check_positive, check_range, is_concrete


class AbstractMeshStiffness(eqx.Module):
    """Mesh stiffness ``k(t)`` over mesh cycles of period ``T_z``, relative to the single-pair stiffness."""

    @abc.abstractmethod
    def __call__(self, t: Float[ArrayLike, ""], period: Float[ArrayLike, ""]) -> Float[Array, ""]:
        """Stiffness at time ``t`` (same time unit as ``period``)."""

    @abc.abstractmethod
    def kink_phases(self) -> Float[Array, " n_kinks"]:
        """Phases ``tau / T_z`` in ``[0, 1)`` where ``k`` has a kink (empty for a constant stiffness)."""

    @abc.abstractmethod
    def mean(self) -> Float[Array, ""]:
        """Cycle-averaged stiffness."""


class ConstantStiffness(AbstractMeshStiffness):
    """``k(t) = value`` (default 1, one tooth pair): for closed-form checks and comparisons."""

    value: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=1.0)

    def __check_init__(self):
        check_positive("stiffness value", self.value)

    def __call__(self, t, period):
        return jnp.broadcast_to(self.value, jnp.shape(t)).astype(jnp.result_type(t, self.value))

    def kink_phases(self):
        return jnp.zeros((0,))

    def mean(self):
        return self.value


class SatoStiffness(AbstractMeshStiffness):
    r"""Sato-type trapezoidal mesh stiffness, Eq. 8, with the corrected second breakpoint.

    Over one mesh cycle, cyclic time ``tau`` in ``[0, T_z)``, ``d = (eps_alpha - 1) T_z`` the double-contact
    duration, ``tau1 = 0.1 d``, ``tau2 = 0.9 d`` (the paper prints ``0.9 T_z``; only ``0.9 d`` is continuous):

    - ``0 <= tau < tau1``: ``k = (20/3) tau / d + 1`` (rise from 1 to 5/3),
    - ``tau1 <= tau < tau2``: ``k = 5/3`` (two pairs),
    - ``tau2 <= tau < d``: ``k = -(20/3) tau / d + 23/3`` (fall back to 1),
    - ``d <= tau < T_z``: ``k = 1`` (one pair).

    The trapezoid is written as ``1 + a [r(tau) - r(tau - tau1) - r(tau - tau2) + r(tau - d)]`` with
    ``a = 20 / (3 d)`` and ``r`` the ramp of :func:`rattlejax.smooth_ramp`: ``width = 0`` is exact, ``width > 0``
    rounds each kink over ``|tau - tau_i| < width/2`` (``width`` as a fraction of ``T_z``). The cycle is
    centred on the single-contact zone so the kink at ``tau = 0`` is smoothed across the cycle boundary.

    Attributes:
        eps_alpha: transverse contact ratio, ``1 < eps_alpha < 2`` (see :class:`rattlejax.SpurGearPair`).
        width: smoothing width as a fraction of the mesh period, ``0 <= width <= min segment length``.

    Reference: Sato, Yamamoto, Kawakami, Computational Mechanics 7 (1991) 172-182; the paper's Eq. 8.
    """

    eps_alpha: Float[Array, ""] = eqx.field(converter=jnp.asarray)
    width: Float[Array, ""] = eqx.field(converter=jnp.asarray, default=0.0)

    def __check_init__(self):
        check_range(
            "eps_alpha", self.eps_alpha, lower=1.0, upper=2.0, lower_inclusive=False, upper_inclusive=False
        )
        check_nonnegative("stiffness width", self.width)
        if is_concrete(self) and float(jnp.max(self.width)) > 0:
            d = jnp.asarray(self.eps_alpha) - 1.0
            shortest = float(jnp.min(jnp.minimum(jnp.minimum(0.1 * d, 0.8 * d), 1.0 - d)))
            check_range("stiffness width", self.width, upper=shortest)

    def kink_phases(self):
        d = self.eps_alpha - 1.0
        return jnp.stack([jnp.zeros_like(d), 0.1 * d, 0.9 * d, d])

    def mean(self):
        # area of the trapezoid: base d, plateau 0.8 d, height 2/3
        d = self.eps_alpha - 1.0
        return 1.0 + (2.0 / 3.0) * 0.9 * d

    def __call__(self, t, period):
        _, tau = cycle_time(t, period)
        phase = tau / period
        d = self.eps_alpha - 1.0
        # centre the cycle on the single-contact zone: phases beyond its middle belong to the next cycle's rise
        phase = jnp.where(phase >= 0.5 * (1.0 + d), phase - 1.0, phase)
        w = self.width
        r = lambda x: smooth_ramp(x, w)
        a = (20.0 / 3.0) / d
        return 1.0 + a * (r(phase) - r(phase - 0.1 * d) - r(phase - 0.9 * d) + r(phase - d))
