"""The hand-written CPU peer for the Eq. 3 driveline: adaptive Dormand-Prince 5(4) in numba, ``prange`` over
members.

What a careful user would write (the Eq. 7 version is ``_numba_peer.py``, with the same error control): the
integration restarts at every Eq. 8 stiffness kink and mesh-cycle start (so no step straddles a known time
discontinuity), standard error control (Hairer-Norsett-Wanner, Solving ODEs I, II.4: RMS norm of
``err_i / (atol_i + rtol max(|y_i|, |y_i'|))``, safety 0.9, factor limits 0.2-10, 5th-order solution kept), a
per-component absolute tolerance (the state components differ by 1e5 in scale). Backlash contact, clutch stage
and friction reversals are left to the error control, as rattlejax's adaptive path does. The right-hand side is
Eq. 3 as :meth:`rattlejax.Driveline3DOF.vector_field` writes it, with the smoothing kernels of
:mod:`rattlejax._kernels.smoothing` (checked against it in ``driveline_peers.py``). Benchmark-only code.

Per-member parameters, one row each (``PARAMS`` names the columns).
"""

from __future__ import annotations

import math

import numba
import numpy as np

A21 = 1 / 5
A31, A32 = 3 / 40, 9 / 40
A41, A42, A43 = 44 / 45, -56 / 15, 32 / 9
A51, A52, A53, A54 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
A61, A62, A63, A64, A65 = 9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656
B1, B3, B4, B5, B6 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84
E1, E3, E4, E5, E6, E7 = 71 / 57600, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40

PARAMS = ("c_te1", "c_cl1", "c_s1", "c_s2", "c_cl2", "c_rp2", "c_s3", "c_rp3", "drag3", "ks", "cs", "kgl", "cg",
          "eta", "width", "r3", "te0", "k1", "k2", "psi_lim", "hysteresis", "c1", "c2", "angle_width", "rate_width")


@numba.njit(inline="always")
def _step(x, w):
    if w > 0.0:
        s = min(max((x + 0.5 * w) / w, 0.0), 1.0)
        return s * s * (3.0 - 2.0 * s)
    return 1.0 if x > 0.0 else (0.0 if x < 0.0 else 0.5)


@numba.njit(inline="always")
def _ramp(x, w):
    if w > 0.0:
        if x >= 0.5 * w:
            return x
        if x <= -0.5 * w:
            return 0.0
        s = (x + 0.5 * w) / w
        return w * s * s * s * (1.0 - 0.5 * s)
    return x if x > 0.0 else 0.0


@numba.njit(inline="always")
def _stiffness(t, period, eps):
    d = eps - 1.0
    n = math.floor(t / period)
    phase = (t - n * period) / period
    if phase >= 0.5 * (1.0 + d):
        phase -= 1.0
    a = 20.0 / (3.0 * d)
    r = lambda x: x if x > 0.0 else 0.0  # noqa: E731
    return 1.0 + a * (r(phase) - r(phase - 0.1 * d) - r(phase - 0.9 * d) + r(phase - d))


@numba.njit(inline="always")
def _field(t, y, dy, p, e, period, eps, amps, phases, wf, contact):
    psi1, psi2, psi3, w1, w2, w3 = y[0], y[1], y[2], y[3], y[4], y[5]
    k1, k2, lim, hc, c1, c2, aw, rw = p[17], p[18], p[19], p[20], p[21], p[22], p[23], p[24]
    chi = _step(psi1 + lim, aw) - _step(psi1 - lim, aw)
    t_cl = (k1 * psi1 + (k2 - k1) * (_ramp(psi1 - lim, aw) - _ramp(-psi1 - lim, aw))
            + 0.5 * hc * (2.0 * _step(w1, rw) - 1.0) * chi + (c2 + (c1 - c2) * chi) * w1)
    s = p[10] * w2 + p[9] * psi2
    eta, bw, r3 = p[13], p[14], p[15]
    d = r3 * psi3 + e
    k = _stiffness(t, period, eps)
    elastic = p[11] * k * (_ramp(d, bw) - _ramp(-d - eta, bw))
    damp = p[12] * r3 * w3
    if contact:
        damp *= _step(d, bw) + _step(-d - eta, bw)
    rp = r3 * (elastic + damp)
    te = p[16]
    for l in range(amps.shape[0]):
        te += amps[l] * math.sin((l + 1) * wf * t + phases[l])
    dy[0], dy[1], dy[2] = w1, w2, w3
    dy[3] = p[0] * te - p[1] * t_cl + p[2] * s
    dy[4] = -p[3] * s + p[4] * t_cl + p[5] * rp
    dy[5] = p[6] * s - p[7] * rp + p[8]


@numba.njit
def field_at(t, y, p, e, period, eps, amps, phases, wf, contact):
    """Eq. 3 right-hand side at one state (for the check against rattlejax)."""
    dy = np.empty(6)
    _field(t, y, dy, p, e, period, eps, amps, phases, wf, contact)
    return dy


@numba.njit
def _segment(t0, t1, y, p, e, period, eps, amps, phases, wf, contact, rtol, atol, h):
    ks = np.empty((7, 6))
    k1, k2, k3, k4, k5, k6, k7 = ks[0], ks[1], ks[2], ks[3], ks[4], ks[5], ks[6]
    yt, yn = np.empty(6), np.empty(6)
    t = t0
    steps = 0
    _field(t, y, k1, p, e, period, eps, amps, phases, wf, contact)
    while t < t1:
        if t + h >= t1:
            h = t1 - t
        for i in range(6):
            yt[i] = y[i] + h * A21 * k1[i]
        _field(t + h / 5, yt, k2, p, e, period, eps, amps, phases, wf, contact)
        for i in range(6):
            yt[i] = y[i] + h * (A31 * k1[i] + A32 * k2[i])
        _field(t + 3 * h / 10, yt, k3, p, e, period, eps, amps, phases, wf, contact)
        for i in range(6):
            yt[i] = y[i] + h * (A41 * k1[i] + A42 * k2[i] + A43 * k3[i])
        _field(t + 4 * h / 5, yt, k4, p, e, period, eps, amps, phases, wf, contact)
        for i in range(6):
            yt[i] = y[i] + h * (A51 * k1[i] + A52 * k2[i] + A53 * k3[i] + A54 * k4[i])
        _field(t + 8 * h / 9, yt, k5, p, e, period, eps, amps, phases, wf, contact)
        for i in range(6):
            yt[i] = y[i] + h * (A61 * k1[i] + A62 * k2[i] + A63 * k3[i] + A64 * k4[i] + A65 * k5[i])
        _field(t + h, yt, k6, p, e, period, eps, amps, phases, wf, contact)
        for i in range(6):
            yn[i] = y[i] + h * (B1 * k1[i] + B3 * k3[i] + B4 * k4[i] + B5 * k5[i] + B6 * k6[i])
        _field(t + h, yn, k7, p, e, period, eps, amps, phases, wf, contact)
        err = 0.0
        for i in range(6):
            ei = h * (E1 * k1[i] + E3 * k3[i] + E4 * k4[i] + E5 * k5[i] + E6 * k6[i] + E7 * k7[i])
            sc = atol[i] + rtol * max(abs(y[i]), abs(yn[i]))
            err += (ei / sc) ** 2
        err = math.sqrt(err / 6.0)
        steps += 1
        if err <= 1.0:
            t = t1 if t + h >= t1 else t + h
            for i in range(6):
                y[i] = yn[i]
                k1[i] = k7[i]  # FSAL
        fac = 10.0 if err == 0.0 else min(10.0, max(0.2, 0.9 * err ** (-0.2)))
        h = h * fac
    return h, steps


@numba.njit(parallel=True, cache=True)
def solve_members(breaks, y0, params, atol, pinion, wheel, period, eps, amps, phases, wf, contact, rtol):
    """Final states ``(B, 6)`` and step counts of ``B`` members over the segment grid ``breaks`` (every stiffness
    kink and mesh-cycle start); ``params`` ``(B, len(PARAMS))``, ``atol`` ``(B, 6)``, ``pinion`` ``(B, z1)``,
    ``wheel`` ``(B, z2)`` [m] (zeros without pitch deviations)."""
    b = params.shape[0]
    out = np.zeros((b, 6))
    steps = np.zeros(b, dtype=np.int64)
    z1, z2 = pinion.shape[1], wheel.shape[1]
    for i in numba.prange(b):
        y = y0[i].copy()
        h, n = 1e-6, 0
        for s in range(breaks.shape[0] - 1):
            t0, t1 = breaks[s], breaks[s + 1]
            c = int(math.floor(0.5 * (t0 + t1) / period))
            e = pinion[i, c % z1] - wheel[i, c % z2]
            h, k = _segment(t0, t1, y, params[i], e, period, eps, amps, phases, wf, contact, rtol, atol[i], h)
            n += k
        out[i], steps[i] = y, n
    return out, steps


def breakpoints(period: float, eps: float, t0: float, t_end: float) -> np.ndarray:
    """Every Eq. 8 kink and mesh-cycle start in ``[t0, t_end]``."""
    d = eps - 1.0
    n0, n1 = int(math.floor(t0 / period)), int(math.ceil(t_end / period)) + 1
    starts = np.arange(n0, n1) * period
    pts = (starts[:, None] + np.array([0.0, 0.1 * d, 0.9 * d, d])[None, :] * period).reshape(-1)
    return np.unique(np.concatenate([pts[(pts > t0) & (pts < t_end)], [t0, t_end]]))
