"""Monte Carlo estimators with confidence intervals (numpy/scipy, on the host).

Every interval is two-sided at ``level`` (default 0.95):

- mean: ``xbar +- t_{n-1} s / sqrt(n)``; for antithetic pairs the pair means are the independent samples;
- variance: the chi-square interval ``((n-1) s^2 / chi2_{1-a/2}, (n-1) s^2 / chi2_{a/2})`` (normal data);
- quantile: distribution-free order-statistic interval (ranks from the binomial(n, q) distribution);
- probability: Wilson score interval;
- exceedance ``P(X > x)``: empirical survival function with the Dvoretzky-Kiefer-Wolfowitz band
  ``+- sqrt(ln(2 / a) / 2n)``.
"""

from __future__ import annotations

import numpy as np


def _stats():
    # imported on first use: scipy.stats takes ~0.5 s to import, a quarter of what `import rattlejax` (and so
    # every `rattlejax` command) costs on top of jax
    from scipy import stats

    return stats


def _clean(x) -> np.ndarray:
    x = np.asarray(x, dtype=float).reshape(-1)
    return x[np.isfinite(x)]


def mean_ci(x, level: float = 0.95, *, antithetic: bool = False) -> tuple[float, float, float]:
    """``(mean, low, high)``. ``antithetic``: consecutive entries ``(2k, 2k+1)`` are antithetic pairs."""
    x = np.asarray(x, dtype=float).reshape(-1)
    if antithetic:
        n = x.size // 2 * 2
        pairs = x[:n].reshape(-1, 2)
        x = pairs[np.all(np.isfinite(pairs), axis=1)].mean(axis=1)
    x = _clean(x)
    n = x.size
    if n == 0:
        return np.nan, np.nan, np.nan
    m = float(x.mean())
    if n < 2:
        return m, np.nan, np.nan
    half = float(_stats().t.ppf(0.5 + level / 2, n - 1) * x.std(ddof=1) / np.sqrt(n))
    return m, m - half, m + half


def variance_ci(x, level: float = 0.95) -> tuple[float, float, float]:
    """``(variance, low, high)`` (sample variance, ``ddof = 1``; the interval assumes normal data)."""
    x = _clean(x)
    n = x.size
    if n < 2:
        return np.nan, np.nan, np.nan
    s2 = float(x.var(ddof=1))
    a = 1.0 - level
    return s2, (n - 1) * s2 / _stats().chi2.ppf(1 - a / 2, n - 1), (n - 1) * s2 / _stats().chi2.ppf(a / 2, n - 1)


def quantile_ci(x, q: float, level: float = 0.95) -> tuple[float, float, float]:
    """``(quantile, low, high)``: the sample quantile and order statistics ``x_(l) <= x_q <= x_(u)`` with
    ranks from the binomial(n, q) quantiles (NaN bounds where n is too small for the level: fewer than
    :func:`quantile_ci_min_n` samples)."""
    x = np.sort(_clean(x))
    n = x.size
    if n == 0:
        return np.nan, np.nan, np.nan
    a = 1.0 - level
    lo = int(_stats().binom.ppf(a / 2, n, q)) - 1
    hi = int(_stats().binom.ppf(1 - a / 2, n, q))
    low = x[lo] if 0 <= lo < n else np.nan
    high = x[hi] if 0 <= hi < n else np.nan
    return float(np.quantile(x, q)), float(low), float(high)


def quantile_ci_min_n(q: float, level: float = 0.95) -> int:
    """The fewest samples for which :func:`quantile_ci` has both bounds: the upper rank exists when
    ``q^n <= a / 2`` and the lower one when ``(1 - q)^n < a / 2`` (``a = 1 - level``); 72 for the 95 % interval of
    the 0.95 quantile, 368 for the 0.99 quantile, 6 for the median."""
    half = np.log((1.0 - level) / 2.0)
    upper = int(np.ceil(half / np.log(q) - 1e-12))
    lower = int(np.floor(half / np.log1p(-q))) + 1
    return max(upper, lower)


def wilson_ci(successes: int, n: int, level: float = 0.95) -> tuple[float, float, float]:
    """``(p_hat, low, high)`` of a binomial proportion (Wilson score interval)."""
    if n == 0:
        return np.nan, np.nan, np.nan
    z = float(_stats().norm.ppf(0.5 + level / 2))
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    # at p = 0 and p = 1 the bound is exactly 0 or 1 (centre - half and centre + half round to 1 - 1e-16)
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return float(p), float(lo), float(hi)


def exceedance(x, level: float = 0.95) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(sorted values, P(X > value), low, high)``: empirical exceedance curve with its DKW band."""
    x = np.sort(_clean(x))
    n = x.size
    p = 1.0 - np.arange(1, n + 1) / n
    eps = np.sqrt(np.log(2.0 / (1.0 - level)) / (2.0 * max(n, 1)))
    return x, p, np.clip(p - eps, 0, 1), np.clip(p + eps, 0, 1)
