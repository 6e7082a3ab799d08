"""Amplitude spectra with window correction, peak finding and labelling of the lines a gearbox produces."""

from __future__ import annotations

import dataclasses

import numpy as np

from .._models.model_base import AbstractRattleModel

WINDOWS = ("hann", "flattop", "rect")


def _window(name: str, n: int) -> np.ndarray:
    if name == "rect":
        return np.ones(n)
    # periodic ("DFT-even") windows, so that a line on a bin frequency reads its amplitude exactly
    k = np.arange(n) * 2 * np.pi / n
    if name == "hann":
        return 0.5 - 0.5 * np.cos(k)
    # flat-top (SRS coefficients, as in scipy.signal.windows.flattop): amplitude error < 0.02 % off-bin
    a = [0.21557895, 0.41663158, 0.277263158, 0.083578947, 0.006947368]
    return a[0] - a[1] * np.cos(k) + a[2] * np.cos(2 * k) - a[3] * np.cos(3 * k) + a[4] * np.cos(4 * k)


def amplitude_spectrum(signal, dt: float, *, window: str = "hann", detrend: bool = True):
    """One-sided amplitude spectrum of a uniformly sampled signal.

    The window's coherent gain is divided out, so a sinusoid ``A sin(2 pi f t)`` at a bin frequency shows amplitude
    ``A`` exactly (``hann``, ``rect``); between bins the Hann window under-reads by up to 15 %, the flat-top
    window by < 0.1 % (use ``window="flattop"`` to read amplitudes, ``"hann"`` to separate close lines).

    Args:
        signal: samples, shape ``(..., n)`` (batch axes leading).
        dt: sample spacing (model time unit: ``t*`` for Eq. 7 gives ``f*``; seconds give Hz).
        window: ``"hann"`` (default), ``"flattop"`` or ``"rect"``.
        detrend: subtract the mean first (default True).

    Returns:
        ``(f, amplitude)``: frequencies, shape ``(n // 2 + 1,)``, and amplitudes, shape ``(..., n // 2 + 1)``.
    """
    if window not in WINDOWS:
        raise ValueError(f"window = {window!r} is not allowed: choose one of {WINDOWS}")
    x = np.asarray(signal, dtype=float)
    if x.shape[-1] < 4:
        raise ValueError(f"signal has {x.shape[-1]} samples; a spectrum needs at least 4")
    if not dt > 0:
        raise ValueError(f"dt = {dt!r} is out of range: allowed dt > 0")
    if detrend:
        x = x - x.mean(axis=-1, keepdims=True)
    w = _window(window, x.shape[-1])
    amp = 2.0 * np.abs(np.fft.rfft(x * w, axis=-1)) / np.sum(w)
    amp[..., 0] *= 0.5
    return np.fft.rfftfreq(x.shape[-1], dt), amp


@dataclasses.dataclass(frozen=True)
class Peak:
    """A spectral peak: ``frequency`` refined between bins (:func:`find_peaks`), ``amplitude`` at its largest bin,
    ``label`` the reference line it is (``""``: none within the tolerance)."""

    frequency: float
    amplitude: float
    label: str


def reference_lines(model: AbstractRattleModel, n_orders: int = 6) -> dict[str, float]:
    """The frequencies a spectrum of ``model`` is read against, in cycles per model time unit (``f*`` for Eq. 7,
    Hz for Eq. 1/3/6): engine orders ``E1..En`` (multiples of the firing frequency), the rotational frequency
    ``rot`` and its harmonics ``rot*k`` (the pinion speed, firing / (N_e/2)), the mesh frequency ``mesh`` and its
    second harmonic, and the natural frequency (``f_n`` for the single-DOF models; ``mode1..`` for drivelines,
    linearised, clutch stage 1)."""
    f_exc = 1.0 / float(model.excitation_period)
    f_mesh = 1.0 / float(model.mesh_period)
    f_rot = f_mesh / model.tooth_counts[0]  # the pinion turns once per z1 mesh cycles
    lines = {f"E{l}": l * f_exc for l in range(1, n_orders + 1)}
    for k in range(1, 2 * n_orders + 1):
        # a rotational harmonic that is an engine order is that order (rot*2 = E1 for four cylinders; computed
        # by two routes they differ in the last bit, and the nearest-line match then picked rot*2)
        if not any(abs(k * f_rot - v) <= 1e-9 * v for v in lines.values()):
            lines[f"rot*{k}"] = k * f_rot
    lines["mesh"] = f_mesh
    lines["mesh*2"] = 2 * f_mesh
    lines.update(model.natural_frequencies())
    return lines


def find_peaks(f, amplitude, *, lines: dict[str, float] | None = None, n: int = 10, rel_height: float = 1e-3,
               tolerance: float | None = None) -> list[Peak]:
    """The ``n`` largest local maxima of a 1-d spectrum above ``rel_height`` times the largest, labelled with the
    nearest reference line within ``tolerance``, else ``""``.

    Each peak's frequency is refined between bins by the parabola through the log amplitudes of its bin and the two
    beside it (exact for a Gaussian line; on a pure sinusoid within 0.02 bin with the Hann window, 0.17 bin with
    ``flattop`` or ``rect``). The default ``tolerance`` is half a bin about that frequency: a line further off is
    another line (labelling from the bin centre with 1.5 bins named a line 14 Hz away on a short record), and two
    reference lines closer than a bin cannot be told apart by such a spectrum (the nearer one is named).

    Args:
        f: frequencies, shape ``(n_f,)``, uniformly spaced (from :func:`amplitude_spectrum`).
        amplitude: amplitudes, shape ``(n_f,)``.
        lines: reference lines ``{name: frequency}`` in the units of ``f`` (:func:`reference_lines`).
        n: peaks kept, largest first.
        rel_height: smallest peak kept, relative to the largest amplitude above the first bin.
        tolerance: largest distance of a named line from the refined peak frequency (default half a bin).

    Returns:
        :class:`Peak` list, largest first.
    """
    f = np.asarray(f)
    a = np.asarray(amplitude)
    if a.ndim != 1:
        raise ValueError("find_peaks takes one spectrum (1-d amplitude)")
    df = f[1] - f[0]
    tol = 0.5 * df if tolerance is None else tolerance
    inner = (a[1:-1] > a[:-2]) & (a[1:-1] >= a[2:])
    idx = np.flatnonzero(inner) + 1
    idx = idx[a[idx] >= rel_height * a[1:].max()]
    idx = idx[np.argsort(a[idx])[::-1][:n]]
    peaks = []
    for i in idx:
        fi = float(f[i])
        if np.all(a[i - 1 : i + 2] > 0):
            lo, mid, hi = np.log(a[i - 1 : i + 2])
            curv = lo - 2.0 * mid + hi
            if curv < 0:
                fi += float(np.clip(0.5 * (lo - hi) / curv, -0.5, 0.5)) * df
        label = ""
        if lines:
            best = min(lines.items(), key=lambda kv: abs(kv[1] - fi))
            if abs(best[1] - fi) <= tol:
                label = best[0]
        peaks.append(Peak(fi, float(a[i]), label))
    return peaks
