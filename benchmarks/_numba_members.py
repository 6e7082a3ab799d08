"""The numba peer for members with their own coefficients: ``_numba_peer``'s adaptive Dormand-Prince 5(4) segment
kernel (read-only, unchanged), driven with per-member ``zeta``, mesh period, forcing amplitudes and excitation
frequency, ``prange`` over members; each member restarts at its own Eq. 8 kinks and mesh-cycle starts.
Benchmark-only code."""

from __future__ import annotations

import math

import numba
import numpy as np

from _numba_peer import _segment


@numba.njit(parallel=True, cache=True)
def solve_members_own(breaks, zeta, eta, pinion, wheel, eps, period, amps, w1, rtol, atol):
    """Final states ``(B, 2)`` and step counts; ``breaks`` ``(B, n)`` each member's segment grid, ``period``,
    ``w1``, ``zeta``, ``eta`` ``(B,)``, ``amps`` ``(B, L)``."""
    b = zeta.shape[0]
    out = np.zeros((b, 2))
    steps = np.zeros(b, dtype=np.int64)
    z1, z2 = pinion.shape[1], wheel.shape[1]
    for i in numba.prange(b):
        z, v, h, n = 0.0, 0.0, 1e-3, 0
        for s in range(breaks.shape[1] - 1):
            t0, t1 = breaks[i, s], breaks[i, s + 1]
            c = int(math.floor(0.5 * (t0 + t1) / period[i]))
            e = pinion[i, c % z1] - wheel[i, c % z2]
            z, v, h, k = _segment(t0, t1, z, v, zeta[i], eta[i], e, eps, period[i], amps[i], w1[i], rtol, atol, h)
            n += k
        out[i, 0], out[i, 1], steps[i] = z, v, n
    return out, steps


def member_breakpoints(periods, eps: float, cycles: float) -> np.ndarray:
    """Every Eq. 8 kink and mesh-cycle start in ``[0, cycles T_i]`` of each member: ``(B, n)`` (the same fractions
    of each member's own period)."""
    d = eps - 1.0
    n = int(math.ceil(cycles)) + 1
    frac = (np.arange(n)[:, None] + np.array([0.0, 0.1 * d, 0.9 * d, d])[None, :]).reshape(-1)
    frac = np.unique(np.concatenate([frac[(frac > 0) & (frac < cycles)], [0.0, cycles]]))
    return np.asarray(periods)[:, None] * frac[None, :]
