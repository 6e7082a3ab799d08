"""The largest Lyapunov exponent from a sampled scalar time history (delay embedding, nearest-neighbour divergence).

Method (Rosenstein, Collins and De Luca, Physica D 65 (1993) 117-134): embed the samples ``x_n = x(n dt)`` in
``m`` dimensions with delay ``tau`` (Takens), ``Y_j = (x_j, x_{j+tau}, ..., x_{j+(m-1)tau})``; for each reference
point ``Y_j`` find its nearest neighbour ``Y_k`` (Euclidean) among the points more than ``theiler`` samples away
in time (the Theiler window, so that the neighbour is not just the next point of the same stretch of
trajectory); follow both ``i`` steps on, ``d_j(i) = |Y_{j+i} - Y_{k+i}|``, and average the logarithm over the
references, ``S(i) = <ln d_j(i)>_j``. For a chaotic signal ``S`` rises linearly, ``S(i) ~ lambda_1 i dt + c``,
until the separation saturates at the attractor's size; the exponent is the least-squares slope of ``S``
against ``i dt`` over the linear range (the fit range, reported with the result and drawn by
:func:`plot_divergence`). For a periodic or stable signal ``S`` stays flat or falls (slope about 0 or negative).

Kantz's variant (Kantz, Phys. Lett. A 185 (1994) 77-87) averages over all neighbours within a radius
instead of the nearest one (``method="kantz"``, ``radius``); both follow the same divergence curve.

This is a *time-series* estimate, what the paper did ("on the basis of a time history"); it needs no model and
no derivatives, but it depends on the embedding (``dimension``, ``delay``), the sampling, the record length and
the fit range: report them with the number. :func:`rattlejax.lyapunov_spectrum` (tangent dynamics of the model)
is the reference where the model is known. The slope's ``stderr`` is the regression's standard error, not the
uncertainty of the exponent (which the choices above dominate).

Measured (``tests/test_timeseries_lyapunov.py``): Lorenz x(t), 10^4 samples at dt = 0.01, m = 5, delay 10:
0.93-0.99 against 0.906 (+3 % to +10 %); Ueda's forced Duffing oscillator, x alone, 2-4 10^4 samples at 40 per
forcing period: 0.084-0.091 against the tangent method's 0.104 (-13 % to -20 %); periodic and quasi-periodic
signals and a periodic Eq. 7 record: |slope| < 1e-2 of those. On the paper's Eq. 7 case (zeta = 1e-3, no
pitch deviations; z sampled every 2 t* over 400 excitation periods) the scalar estimate moves with the
embedding: m = 4-12 and delays of 5-20 samples give 0.0027-0.022 per unit t* (m = 8, delay 5: 0.0098; the
tangent method gives 0.0098 and the paper 0.0097): the divergence curve has only 2-3 e-folds of range there
and no clean linear part, so the time-series number alone does not pin the exponent down.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._validation import check_choice, check_int, check_positive, finite_float


@dataclasses.dataclass(frozen=True)
class TimeSeriesLyapunov:
    """A time-series estimate of the largest Lyapunov exponent and the divergence curve behind it.

    Attributes:
        exponent: the slope of ``divergence`` over the fit range, per time unit of ``dt``.
        stderr: standard error of that least-squares slope (regression only; see the module docstring).
        intercept: the fitted line's value at ``t = 0``.
        times: ``i dt`` for the divergence steps ``i = 0 .. horizon``, shape ``(horizon + 1,)``.
        divergence: mean log separation ``S(i) = <ln d_j(i)>``, shape ``(horizon + 1,)``.
        n_pairs: reference/neighbour pairs averaged at each step, shape ``(horizon + 1,)``.
        fit_range: ``(t_start, t_end)`` of the fit, in time units of ``dt``.
        dimension, delay, theiler: the embedding dimension, the delay and the Theiler window (in samples).
        dt: the sampling interval.
        method: ``"rosenstein"`` or ``"kantz"``.
    """

    exponent: float
    stderr: float
    intercept: float
    times: np.ndarray
    divergence: np.ndarray
    n_pairs: np.ndarray
    fit_range: tuple[float, float]
    dimension: int
    delay: int
    theiler: int
    dt: float
    method: str

    def fitted_line(self) -> tuple[np.ndarray, np.ndarray]:
        """``(t, intercept + exponent t)`` over the fit range, for drawing."""
        t = np.asarray(self.fit_range, dtype=float)
        return t, self.intercept + self.exponent * t


def delay_embedding(x, dimension: int, delay: int) -> np.ndarray:
    """Delay vectors ``Y_j = (x_j, x_{j+delay}, ..., x_{j+(dimension-1) delay})``.

    Args:
        x: samples, shape ``(n,)``, or ``(n, c)`` for ``c`` channels (each channel is delayed; the
            coordinates are ordered delay-major, ``(x_j[0..c), x_{j+tau}[0..c), ...)``).
        dimension: embedding dimension ``m >= 1`` (delays per channel; 1 uses the samples as they are).
        delay: delay ``tau >= 1`` in samples.

    Returns:
        shape ``(n - (m - 1) tau, m c)`` (``c = 1`` for a scalar signal).
    """
    x = np.asarray(x, dtype=float)
    if x.ndim not in (1, 2):
        raise ValueError(f"x has shape {x.shape}; expected (n,) or (n, channels)")
    x = x.reshape(x.shape[0], -1)
    dimension = check_int("dimension", dimension, lower=1)
    delay = check_int("delay", delay, lower=1)
    n = x.shape[0] - (dimension - 1) * delay
    if n < 1:
        raise ValueError(f"{x.shape[0]} samples are too few to embed in dimension {dimension} with delay {delay}")
    idx = np.arange(n)[:, None] + delay * np.arange(dimension)[None, :]
    return x[idx].reshape(n, -1)


def autocorrelation_delay(x, *, threshold: float = 1.0 / np.e) -> int:
    """The first lag (in samples) where the autocorrelation of ``x`` falls below ``threshold`` (default ``1/e``):
    a common choice of the embedding delay (Rosenstein et al. 1993 used ``1 - 1/e`` of the initial value)."""
    x = np.asarray(x, dtype=float).reshape(-1)
    x = x - x.mean()
    n = x.size
    f = np.fft.rfft(x, 2 * n)
    ac = np.fft.irfft(f * np.conj(f))[:n]
    ac = ac / ac[0]
    below = np.nonzero(ac < threshold)[0]
    return int(below[0]) if below.size else n - 1


def _nearest_neighbours(points, refs, candidates, theiler: int, chunk: int = 256):
    """Index (into ``points``) of the nearest neighbour of each reference among ``candidates``, excluding
    ``|j - k| <= theiler``; ``-1`` where none."""
    cand = points[candidates]
    c2 = np.sum(cand**2, axis=1)
    out = np.empty(refs.size, dtype=np.int64)
    for s in range(0, refs.size, chunk):
        r = refs[s : s + chunk]
        a = points[r]
        d2 = np.sum(a**2, axis=1)[:, None] + c2[None, :] - 2.0 * a @ cand.T
        d2[np.abs(r[:, None] - candidates[None, :]) <= theiler] = np.inf
        best = np.argmin(d2, axis=1)
        ok = np.isfinite(d2[np.arange(r.size), best])
        out[s : s + chunk] = np.where(ok, candidates[best], -1)
    return out


def _kantz_curve(points, refs, candidates, theiler, radius, horizon, chunk: int = 256):
    cand = points[candidates]
    c2 = np.sum(cand**2, axis=1)
    last = points[:, -1]  # the future values whose scalar distances are averaged
    steps = np.arange(horizon + 1)
    sums = np.zeros(horizon + 1)
    counts = np.zeros(horizon + 1, dtype=np.int64)
    for s in range(0, refs.size, chunk):
        r = refs[s : s + chunk]
        a = points[r]
        d2 = np.sum(a**2, axis=1)[:, None] + c2[None, :] - 2.0 * a @ cand.T
        near = (d2 <= radius**2) & (np.abs(r[:, None] - candidates[None, :]) > theiler)
        for row, j in enumerate(r):
            ks = candidates[near[row]]
            if ks.size == 0:
                continue
            # |x_{j+i} - x_{k+i}| of the last coordinate (Kantz 1994 uses the scalar distance of the future
            # value); the mean over the neighbourhood, then its logarithm. (The norm over the whole embedding
            # vector, used here before, read Lorenz's 0.906 as 1.03-1.24 over six records, 0.98-1.12 now.)
            dist = np.abs(last[j + steps][None, :] - last[ks[:, None] + steps[None, :]])
            mean = dist.mean(axis=0)
            good = mean > 0
            sums[good] += np.log(mean[good])
            counts[good] += 1
    return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan), counts


def _auto_fit_range(times, curve, low: float, high: float):
    """The first contiguous stretch where the curve has risen from ``low`` to ``high`` of its total rise
    (start value to the median of the last quarter, the saturation level); the whole curve when it rises by
    less than one e-fold (no exponential divergence: periodic, quasi-periodic or stable signals)."""
    start = curve[0]
    sat = np.median(curve[-max(2, curve.size // 4) :])
    rise = sat - start
    if not np.isfinite(rise) or rise < 1.0:
        return float(times[0]), float(times[-1])
    a = start + low * rise
    b = start + high * rise
    i0 = int(np.argmax(curve >= a))
    after = np.nonzero(curve[i0:] >= b)[0]
    i1 = i0 + int(after[0]) if after.size else curve.size - 1
    if i1 - i0 < 2:
        i1 = min(curve.size - 1, i0 + 2)
    return float(times[i0]), float(times[i1])


def largest_lyapunov_timeseries(
    x,
    dt: float,
    *,
    dimension: int,
    delay: int | None = None,
    theiler: int | None = None,
    horizon: int | None = None,
    fit_range: tuple[float, float] | None = None,
    auto_fit: tuple[float, float] = (0.2, 0.7),
    n_references: int | None = 2000,
    method: str = "rosenstein",
    radius: float | None = None,
) -> TimeSeriesLyapunov:
    """The largest Lyapunov exponent of a sampled scalar signal (Rosenstein et al. 1993; Kantz 1994).

    Method: module docstring. Defaults follow Rosenstein et al.: ``delay`` where the autocorrelation has fallen
    to ``1/e`` (:func:`autocorrelation_delay`), a Theiler window of one mean period (estimated from the
    signal's mean frequency, at least ``(dimension - 1) delay``), the Euclidean norm.

    Args:
        x: samples ``x(n dt)``, shape ``(n,)`` (e.g. ``z`` of Eq. 7 from ``rj.solve(..., save=n)``), or
            ``(n, c)`` for a multichannel record (e.g. ``(z, z')``; every channel is delay-embedded; the first
            sets the default delay and mean period).
        dt: sampling interval (time unit of the result: per unit ``t*`` for Eq. 7).
        dimension: embedding dimension ``m`` (e.g. 3-5 for Lorenz; Eq. 7's extended phase space is 3-D, so
            ``m >= 3``, more for a safe Takens embedding).
        delay: embedding delay in samples (default: :func:`autocorrelation_delay`).
        theiler: neighbours closer than this many samples in time are excluded (default: one mean period).
        horizon: divergence steps followed, in samples (default: ``10`` mean periods or a fifth of the
            record, whichever is shorter).
        fit_range: ``(t_start, t_end)`` of the linear fit in time units of ``dt``; default: chosen
            automatically, the first stretch where the curve has risen from ``auto_fit[0]`` to ``auto_fit[1]``
            of its rise to saturation (default 20 % to 70 %: on Lorenz the first ~0.4 time units rise faster,
            while the neighbours' separation aligns with the unstable direction), or the whole curve when it
            rises by less than one e-fold. Always look at :func:`plot_divergence` before quoting the number.
        n_references: reference points (evenly spaced over the record; ``None``: all); neighbours are searched
            among all points (default 2000 references).
        method: ``"rosenstein"`` (nearest neighbour, default) or ``"kantz"`` (all neighbours within
            ``radius``; ``radius`` defaults to 2 % of the embedded points' spread).

    Returns:
        :class:`TimeSeriesLyapunov`, with the divergence curve and the fit range.
    """
    x = np.asarray(x, dtype=float)
    if x.ndim not in (1, 2) or x.shape[0] < 10:
        raise ValueError(f"x has shape {x.shape}; expected (n,) or (n, channels) with n >= 10")
    if not np.all(np.isfinite(x)):
        raise ValueError("x must be finite")
    dt = finite_float("dt", dt)
    check_positive("dt", dt)
    check_choice("method", method, ("rosenstein", "kantz"))
    dimension = check_int("dimension", dimension, lower=1)
    first = x if x.ndim == 1 else x[:, 0]  # the first channel sets the default delay and mean period
    delay = autocorrelation_delay(first) if delay is None else check_int("delay", delay, lower=1)
    delay = max(delay, 1)
    # mean period from the mean frequency of the power spectrum (Rosenstein et al. 1993, sec. 3)
    xc = first - first.mean()
    power = np.abs(np.fft.rfft(xc)) ** 2
    freqs = np.fft.rfftfreq(first.size, dt)
    mean_f = float(np.sum(freqs[1:] * power[1:]) / max(np.sum(power[1:]), 1e-300))
    mean_period = int(np.ceil(1.0 / (mean_f * dt))) if mean_f > 0 else first.size // 10
    if theiler is None:
        theiler = max(mean_period, (dimension - 1) * delay)
    theiler = check_int("theiler", theiler, lower=0)
    points = delay_embedding(x, dimension, delay)
    n_points = points.shape[0]
    if horizon is None:
        horizon = max(10, min(10 * mean_period, n_points // 5))
    horizon = check_int("horizon", horizon, lower=2)
    usable = n_points - horizon
    if usable < 2 * theiler + 10:
        raise ValueError(f"{x.shape[0]} samples are too few for horizon {horizon} and Theiler window {theiler}: "
                         "lengthen the record or shorten them")
    candidates = np.arange(usable)
    if n_references is None or n_references >= usable:
        refs = candidates
    else:
        n_references = check_int("n_references", n_references, lower=10)
        refs = np.unique(np.linspace(0, usable - 1, n_references).round().astype(np.int64))

    if method == "rosenstein":
        nn = _nearest_neighbours(points, refs, candidates, theiler)
        keep = nn >= 0
        r, k = refs[keep], nn[keep]
        steps = np.arange(horizon + 1)
        dist = np.linalg.norm(points[r[:, None] + steps[None, :]] - points[k[:, None] + steps[None, :]], axis=-1)
        good = dist > 0
        logs = np.where(good, np.log(np.where(good, dist, 1.0)), 0.0)
        counts = good.sum(axis=0)
        curve = np.where(counts > 0, logs.sum(axis=0) / np.maximum(counts, 1), np.nan)
    else:
        if radius is None:
            radius = 0.02 * float(np.ptp(points, axis=0).max())
        check_positive("radius", radius)
        curve, counts = _kantz_curve(points, refs, candidates, theiler, float(radius), horizon)

    times = np.arange(horizon + 1) * dt
    finite = np.isfinite(curve)
    if fit_range is None:
        fit_range = _auto_fit_range(times[finite], curve[finite], *auto_fit)
    else:
        fit_range = (finite_float("fit_range[0]", fit_range[0]), finite_float("fit_range[1]", fit_range[1]))
        if not fit_range[1] > fit_range[0]:
            raise ValueError(f"fit_range = {fit_range} must be increasing")
    sel = finite & (times >= fit_range[0] - 1e-12 * dt) & (times <= fit_range[1] + 1e-12 * dt)
    if sel.sum() < 3:
        raise ValueError(f"fit_range = {fit_range} covers fewer than 3 divergence steps (dt = {dt})")
    t, s = times[sel], curve[sel]
    design = np.stack([np.ones_like(t), t], axis=1)
    coef, *_ = np.linalg.lstsq(design, s, rcond=None)
    resid = s - design @ coef
    dof = max(t.size - 2, 1)
    stderr = float(np.sqrt(np.sum(resid**2) / dof / np.sum((t - t.mean()) ** 2)))
    return TimeSeriesLyapunov(float(coef[1]), stderr, float(coef[0]), times, curve, np.asarray(counts),
                              (float(t[0]), float(t[-1])), dimension, int(delay), int(theiler), dt, method)


def plot_divergence(result: TimeSeriesLyapunov, ax=None, path=None, time_label: str = "t"):
    """The mean log divergence ``S(t)`` with the fitted line over the fit range (shaded). Returns the axes."""
    from .._analysis.plots import plot_divergence_curve

    t, line = result.fitted_line()
    title = (f"{result.method.capitalize()} divergence (m = {result.dimension}, delay = {result.delay}, "
             f"Theiler = {result.theiler})")
    return plot_divergence_curve(result.times, result.divergence, t, line, result.exponent, result.stderr, title,
                                 ax=ax, path=path, time_label=time_label)


__all__ = ["TimeSeriesLyapunov", "autocorrelation_delay", "delay_embedding", "largest_lyapunov_timeseries",
           "plot_divergence"]
