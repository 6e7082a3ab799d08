"""The result of every Lyapunov-exponent path (diffrax tangent flow or the affine tangent engine) and its block
estimates from the per-interval ``log|R_ii|`` of the QR re-orthonormalisations (Benettin et al. 1980)."""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp

from .._typing import Array, Bool, Float, ScalarLike


class LyapunovResult(eqx.Module):
    """Exponents and their convergence diagnostics (leading batch axes when vmapped).

    Attributes:
        exponents: the first ``k`` exponents, descending, per time unit of the model, shape ``(k,)``.
        stderr: standard error of each exponent from ``n_blocks`` block averages, shape ``(k,)``.
        running: running estimate after each re-orthonormalisation, shape ``(n_intervals, k)``.
        times: elapsed time (after the transient) at each running estimate, shape ``(n_intervals,)``.
        block_exponents: the exponents of each block, shape ``(n_blocks, k)``.
        success: every interval's solve succeeded and every value is finite.
        engine: which engine propagated the tangents: ``"diffrax"`` (tangent ODE, adaptive steps) or
            ``"affine"`` (the exact affine engine of Eq. 7, :func:`rattlejax.lyapunov_affine`).
        engine_reason: why :func:`rattlejax.lyapunov_map` with ``engine = "auto"`` used diffrax (None otherwise).
        time_unit: the model's time unit the exponents are per (``"t*"`` or ``"s"``), set by
            :func:`rattlejax.lyapunov_map` (None elsewhere: the model says it, ``model.time_unit``).
    """

    exponents: Float[Array, "*batch k"]
    stderr: Float[Array, "*batch k"]
    running: Float[Array, "*batch n_intervals k"]
    times: Float[Array, "*batch n_intervals"]
    block_exponents: Float[Array, "*batch n_blocks k"]
    success: Bool[Array, "*batch"]
    engine: str = eqx.field(static=True, default="diffrax")
    engine_reason: str | None = eqx.field(static=True, default=None)
    time_unit: str | None = eqx.field(static=True, default=None)


def estimates(logs: Float[Array, "n_intervals k"], interval: ScalarLike, n_blocks: int, ok: Bool[Array, ""]
              ) -> LyapunovResult:
    """Running, final and block exponents from the per-interval ``log|R_ii|`` (shape ``(n_intervals, k)``)."""
    n_intervals, k = logs.shape
    times = (jnp.arange(n_intervals, dtype=logs.dtype) + 1.0) * interval
    running = jnp.cumsum(logs, axis=0) / times[:, None]
    per_block = n_intervals // n_blocks
    blocks = logs[: per_block * n_blocks].reshape(n_blocks, per_block, k).sum(axis=1) / (per_block * interval)
    stderr = jnp.std(blocks, axis=0, ddof=1) / math.sqrt(n_blocks)
    return LyapunovResult(running[-1], stderr, running, times, blocks, ok)


__all__ = ["LyapunovResult", "estimates"]
