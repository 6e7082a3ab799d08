"""Harmonic excitation: engine torque (Eq. 4) and the dimensionless forcing of Eq. 7."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .._typing import Array, ArrayLike, Float
from .._validation import check_finite, check_int, check_positive


def harmonic_sum(
    t: Float[ArrayLike, ""],
    mean: Float[ArrayLike, ""],
    amplitudes: Float[ArrayLike, " n_harmonics"],
    phases: Float[ArrayLike, " n_harmonics"],
    fundamental: Float[ArrayLike, ""],
) -> Float[Array, ""]:
    """``mean + sum_l A_l sin(l * fundamental * t + phase_l)``, ``l = 1..n_harmonics``.

    ``fundamental`` is an angular frequency (rad per time unit of ``t``); phases in rad.
    """
    amplitudes = jnp.asarray(amplitudes)
    orders = jnp.arange(1, amplitudes.shape[-1] + 1, dtype=amplitudes.dtype)
    return mean + jnp.sum(amplitudes * jnp.sin(orders * fundamental * t + jnp.asarray(phases)), axis=-1)


class EngineTorque(eqx.Module):
    r"""Engine torque of Eq. 4: ``T_e(t) = T_e0 + sum_l T_l sin((N_e/2) l Omega_e t + phi_l)``.

    The fundamental is the firing frequency ``(N_e / 2) Omega_e`` of a four-stroke engine with ``N_e`` cylinders.
    Idle run (the paper): two harmonics and ``T_e0 = 0``.

    Attributes:
        speed: engine speed ``Omega_e`` [rad/s], > 0.
        amplitudes: ``T_l`` [N m], shape ``(n_harmonics,)``.
        phases: ``phi_l`` [rad], same shape as ``amplitudes`` (default zeros).
        mean: ``T_e0`` [N m] (default 0).
        cylinders: ``N_e`` (static, default 4).
    """

    speed: Float[Array, ""]
    amplitudes: Float[Array, " n_harmonics"]
    phases: Float[Array, " n_harmonics"]
    mean: Float[Array, ""]
    cylinders: int = eqx.field(static=True)

    def __init__(self, speed, amplitudes, phases=None, mean=0.0, cylinders: int = 4):
        self.speed = jnp.asarray(speed, dtype=float)
        self.amplitudes = jnp.atleast_1d(jnp.asarray(amplitudes, dtype=float))
        self.phases = jnp.zeros_like(self.amplitudes) if phases is None else jnp.asarray(phases, dtype=float)
        self.mean = jnp.asarray(mean, dtype=float)
        self.cylinders = cylinders

    def __check_init__(self):
        check_positive("speed", self.speed, unit="rad/s")
        check_finite("amplitudes", self.amplitudes)
        check_finite("phases", self.phases)
        check_finite("mean", self.mean)
        check_int("cylinders", self.cylinders, lower=1)

    @property
    def fundamental(self) -> Float[Array, ""]:
        """Firing angular frequency ``(N_e/2) Omega_e`` [rad/s]."""
        return 0.5 * self.cylinders * self.speed

    def __call__(self, t: Float[ArrayLike, ""]) -> Float[Array, ""]:
        return harmonic_sum(t, self.mean, self.amplitudes, self.phases, self.fundamental)


