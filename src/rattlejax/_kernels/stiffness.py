"""Time-varying mesh stiffness: Sato-type trapezoid (Eq. 8) and a constant option.

Stiffness values are dimensionless, referred to the single-pair stiffness ``k_gl`` (1 = one pair in mesh).
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp

from .mesh_cycle import cycle_time
from .smoothing import smooth_ramp
from .._typing import Array, ArrayLike, Float, float_leaf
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

    value: Float[Array, ""] = eqx.field(converter=float_leaf, default=1.0)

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

    eps_alpha: Float[Array, ""] = eqx.field(converter=float_leaf)
    width: Float[Array, ""] = eqx.field(converter=float_leaf, default=0.0)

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

    def pair_split(self, t: Float[ArrayLike, ""], period: Float[ArrayLike, ""]):
        r"""The two tooth pairs' shares of :meth:`__call__` at time ``t``: ``(n_in, k_out, k_in)``.

        Cycle ``n`` starts when tooth pair ``n`` enters mesh; during the double-contact zone ``0 <= tau < d``
        (``d = (eps_alpha - 1) T_z``) pair ``n`` (incoming, ``k_in``) and pair ``n - 1`` (outgoing, ``k_out``)
        are both in contact, afterwards pair ``n`` alone. Past the middle of the single-contact zone the cycle is
        centred on the next one exactly as in :meth:`__call__`, so ``n_in`` is the index (a float) of the pair
        whose entry is nearest: there ``k_in = 0`` and the pair carrying the load is ``n_in - 1``.

        The paper (Eq. 8) gives only the sum ``k = k_out + k_in``. Its split is fixed here by four choices the
        paper does not make:

        1. each pair's stiffness is continuous along its path of contact: ``k_in`` starts at 0 when the pair
           enters and reaches the single-pair value 1 where single contact begins (``tau = d``); ``k_out``
           falls from 1 to 0 over the same zone;
        2. the path of contact is symmetric: ``k_out(tau) = k_in(d - tau)``;
        3. the shares are piecewise linear with Eq. 8's own breakpoints ``0, 0.1 d, 0.9 d, d`` (no new kinks,
           so the solver's ``step_ts`` stay the same);
        4. the rise of Eq. 8 (``0 <= tau < 0.1 d``) is the incoming pair's engagement alone and its fall
           (``0.9 d <= tau < d``) the outgoing pair's release alone.

        (1)-(3) leave one number free, the incoming share ``a`` at ``tau = 0.1 d`` (``0 <= a <= 5/3``, the
        outgoing share there is ``5/3 - a``); (4) sets ``a = 2/3``. The incoming pair then carries

        - ``0 <= tau < 0.1 d``: ``k_in = (20/3) tau / d`` (0 to 2/3), ``k_out = 1``,
        - ``0.1 d <= tau < 0.9 d``: ``k_in = 2/3 + (5/12)(tau - 0.1 d) / d`` (2/3 to 1), ``k_out = 5/3 - k_in``,
        - ``0.9 d <= tau < d``: ``k_in = 1``, ``k_out = (20/3)(d - tau) / d`` (2/3 to 0),
        - ``d <= tau < T_z``: ``k_in = 1``, ``k_out = 0``,

        so a pair's stiffness along its path rises 0 -> 2/3 -> 1, stays 1 in single contact and falls
        1 -> 2/3 -> 0: low at tip contact, highest in the middle, as the per-pair stiffness of ISO 6336-1 and
        Sato et al. are shaped. ``k_in`` is written with the same ramps as :meth:`__call__`
        (``k_in = s_r r(p) + (s_m - s_r) r(p - 0.1 d) - s_m r(p - 0.9 d)``, ``s_r = 20 / (3 d)``,
        ``s_m = 5 / (12 d)``) and ``k_out = k - k_in``, so the shares sum to :meth:`__call__` in the exact
        (``width = 0``) and the smoothed form alike (up to one rounding).

        Args:
            t: time, scalar (same unit as ``period``); period: mesh period ``T_z``.

        Returns:
            ``(n_in, k_out, k_in)``: scalars; stiffnesses relative to the single-pair stiffness.
        """
        n, tau = cycle_time(t, period)
        phase = tau / period
        d = self.eps_alpha - 1.0
        late = phase >= 0.5 * (1.0 + d)
        phase = jnp.where(late, phase - 1.0, phase)
        n_in = jnp.where(late, n + 1.0, n)
        w = self.width
        r = lambda x: smooth_ramp(x, w)
        rise, mid = (20.0 / 3.0) / d, (5.0 / 12.0) / d
        k = 1.0 + rise * (r(phase) - r(phase - 0.1 * d) - r(phase - 0.9 * d) + r(phase - d))
        k_in = rise * r(phase) + (mid - rise) * r(phase - 0.1 * d) - mid * r(phase - 0.9 * d)
        return n_in, k - k_in, k_in
