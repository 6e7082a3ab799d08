"""Per-tooth single pitch deviations and the transmission error they produce.

Sign convention: a positive deviation advances the tooth flank towards contact (material excess). In mesh
cycle ``n`` the pinion tooth ``i = n mod z1`` meshes with the wheel tooth ``j = n mod z2`` and the
transmission error is ``e_n = x_p[i] - x_w[j]`` (the paper's "difference of single pitch deviations of
pinion and wheel"). It enters the mesh as an extra compression: the backlash function is evaluated at
``x + e_n``. The sequence repeats after the hunting period ``lcm(z1, z2)`` mesh cycles.

Double-contact zone: as in the paper, the two pairs in contact are lumped into the one global stiffness of
Eq. 8, and the whole cycle ``n`` (which starts when pair ``n`` enters mesh) carries the error of pair ``n``, the
pair that alone carries the load in the single-contact part of the cycle. The error therefore jumps at cycle
boundaries; the solver is told these times as ``jump_ts``. A smoothed form (``width > 0``, fraction of
``T_z``) blends from ``e_{n-1}`` to ``e_n`` with :func:`rattlejax.smooth_step` centred on the boundary.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp

from .mesh_cycle import cycle_time
from .smoothing import smooth_step
from .._typing import Array, ArrayLike, Float, float_leaf, PinionTeeth, WheelTeeth
from .._validation import check_finite, check_int, check_nonnegative, check_range


class PitchDeviations(eqx.Module):
    """Single pitch deviations of every pinion and wheel tooth, in the model's length unit.

    For Eq. 7 the unit is the static deflection ``x_st``; for Eq. 6 metres. Tooth counts ``z1``, ``z2`` are
    the (static) array lengths.

    Attributes:
        pinion: ``x_p``, shape ``(z1,)``.
        wheel: ``x_w``, shape ``(z2,)``.
        width: smoothing width of the jump at cycle boundaries, fraction of the mesh period (0 = exact).
    """

    pinion: PinionTeeth = eqx.field(converter=float_leaf)
    wheel: WheelTeeth = eqx.field(converter=float_leaf)
    width: Float[Array, ""] = eqx.field(converter=float_leaf, default=0.0)

    def __check_init__(self):
        check_finite("pinion pitch deviations", self.pinion)
        check_finite("wheel pitch deviations", self.wheel)
        check_range("pitch width", self.width, lower=0.0, upper=0.5)
        if jnp.ndim(self.pinion) < 1 or jnp.ndim(self.wheel) < 1:
            raise ValueError("pitch deviations need one value per tooth: pinion shape (z1,), wheel shape (z2,)")

    @property
    def z1(self) -> int:
        return int(self.pinion.shape[-1])

    @property
    def z2(self) -> int:
        return int(self.wheel.shape[-1])

    @property
    def hunting_period(self) -> int:
        """Mesh cycles after which the tooth-pair sequence repeats: ``lcm(z1, z2)``."""
        return math.lcm(self.z1, self.z2)

    def pair_error(self, n: Float[ArrayLike, "..."]) -> Float[Array, "..."]:
        """Transmission error ``e_n = x_p[n mod z1] - x_w[n mod z2]`` of mesh cycle ``n``."""
        n = jnp.asarray(n).astype(jnp.int64 if jax.config.jax_enable_x64 else jnp.int32)
        return self.pinion[jnp.mod(n, self.z1)] - self.wheel[jnp.mod(n, self.z2)]

    def __call__(self, t: Float[ArrayLike, ""], period: Float[ArrayLike, ""]) -> Float[Array, ""]:
        """Transmission error at time ``t`` for mesh period ``period``."""
        n, tau = cycle_time(t, period)
        e_now = self.pair_error(n)
        phase = tau / period
        w = self.width
        late = phase >= 0.5
        # nearest boundary: the start of this cycle (early half) or of the next one (late half)
        e_other = self.pair_error(jnp.where(late, n + 1.0, n - 1.0))
        x = jnp.where(late, phase - 1.0, phase)
        blend_up = smooth_step(x, w)  # weight of the later cycle's error
        smooth = jnp.where(late, e_now + (e_other - e_now) * blend_up, e_other + (e_now - e_other) * blend_up)
        return jnp.where(w > 0, smooth, e_now)

    # ---- constructors -------------------------------------------------------------------------------------
    @classmethod
    def zeros(cls, z1: int, z2: int) -> "PitchDeviations":
        """Error-free gears."""
        z1 = check_int("z1", z1, lower=1)
        z2 = check_int("z2", z2, lower=1)
        return cls(jnp.zeros((z1,)), jnp.zeros((z2,)))

    @classmethod
    def uniform(cls, key, z1: int, z2: int, pinion_bound: float, wheel_bound: float) -> "PitchDeviations":
        """Independent uniform deviations, ``|x_p| < pinion_bound``, ``|x_w| < wheel_bound`` (paper, Fig. 4)."""
        z1 = check_int("z1", z1, lower=1)
        z2 = check_int("z2", z2, lower=1)
        check_nonnegative("pinion_bound", pinion_bound)
        check_nonnegative("wheel_bound", wheel_bound)
        kp, kw = jax.random.split(key)
        return cls(
            jax.random.uniform(kp, (z1,), minval=-pinion_bound, maxval=pinion_bound),
            jax.random.uniform(kw, (z2,), minval=-wheel_bound, maxval=wheel_bound),
        )

    @classmethod
    def gaussian(
        cls, key, z1: int, z2: int, pinion_std: float, wheel_std: float, *, remove_mean: bool = False
    ) -> "PitchDeviations":
        """Independent zero-mean Gaussian deviations with the given standard deviations.

        ``remove_mean=True`` subtracts each gear's sample mean (the cumulative pitch deviation closes over one
        revolution), which lowers the per-tooth variance by the factor ``(z - 1) / z``.
        """
        z1 = check_int("z1", z1, lower=1)
        z2 = check_int("z2", z2, lower=1)
        check_nonnegative("pinion_std", pinion_std)
        check_nonnegative("wheel_std", wheel_std)
        kp, kw = jax.random.split(key)
        xp = pinion_std * jax.random.normal(kp, (z1,))
        xw = wheel_std * jax.random.normal(kw, (z2,))
        if remove_mean:
            xp = xp - jnp.mean(xp)
            xw = xw - jnp.mean(xw)
        return cls(xp, xw)
