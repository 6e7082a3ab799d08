"""The time-series estimate of the largest Lyapunov exponent (Rosenstein et al. 1993; Kantz 1994)."""

import diffrax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rattlejax._dynamics.timeseries_lyapunov import (
    delay_embedding,
    largest_lyapunov_timeseries,
    plot_divergence,
)

LORENZ_LAMBDA = 0.9056  # (sigma, rho, beta) = (10, 28, 8/3), Sprott 2003, Table A.1
DT = 0.01


@pytest.fixture(scope="module")
def lorenz_x():
    def f(t, y):
        return [10 * (y[1] - y[0]), y[0] * (28 - y[2]) - y[1], y[0] * y[1] - 8 / 3 * y[2]]

    n = 10_000  # 100 time units after a 10-unit transient
    sol = solve_ivp(f, (0.0, 10.0 + n * DT), [1.0, 1.0, 1.0], method="DOP853", rtol=1e-9, atol=1e-9,
                    t_eval=10.0 + np.arange(n) * DT)
    return sol.y[0]


def test_delay_embedding_layout():
    x = np.arange(10.0)
    y = delay_embedding(x, 3, 2)
    assert y.shape == (6, 3)
    np.testing.assert_array_equal(y[1], [1.0, 3.0, 5.0])
    two = delay_embedding(np.stack([x, -x], axis=1), 2, 3)  # channels, delay-major
    assert two.shape == (7, 4)
    np.testing.assert_array_equal(two[0], [0.0, -0.0, 3.0, -3.0])
    with pytest.raises(ValueError, match="too few"):
        delay_embedding(x, 6, 2)


def test_rosenstein_on_lorenz(lorenz_x):
    r = largest_lyapunov_timeseries(lorenz_x, DT, dimension=5, delay=10, horizon=400)
    # measured 0.93-0.99 over realisations, and 0.87-1.03 over six records from other initial states (scipy 1.17.1)
    assert r.exponent == pytest.approx(LORENZ_LAMBDA, rel=0.15)
    t0, t1 = r.fit_range
    assert 0.0 < t0 < t1 < r.times[-1]
    # the reported exponent is the least-squares slope of the reported curve over the reported range
    sel = (r.times >= t0 - 1e-9) & (r.times <= t1 + 1e-9)
    slope = np.polyfit(r.times[sel], r.divergence[sel], 1)[0]
    assert r.exponent == pytest.approx(slope, rel=1e-10)
    # an explicit fit range is honoured, and inside the linear range gives the same exponent
    fixed = largest_lyapunov_timeseries(lorenz_x, DT, dimension=5, delay=10, horizon=400, fit_range=(0.5, 2.0))
    assert fixed.fit_range == pytest.approx((0.5, 2.0))
    assert fixed.exponent == pytest.approx(LORENZ_LAMBDA, rel=0.15)


def test_kantz_on_lorenz(lorenz_x):
    # the log of the neighbourhood-mean separation weights the large separations: it reads high, measured +8 % to
    # +24 % over six Lorenz records (initial states (1, 1, 1), (1, 1, 1.001), (2, 1, 20), (-3, 2, 25), (0.5, -1, 10),
    # (5, 5, 5)); the norm over the whole embedding vector instead of Kantz's scalar distance read +14 % to +37 %
    r = largest_lyapunov_timeseries(lorenz_x, DT, dimension=5, delay=10, horizon=400, method="kantz")
    assert r.exponent == pytest.approx(LORENZ_LAMBDA, rel=0.3)
    assert r.method == "kantz" and r.n_pairs[0] > 100


def test_rosenstein_on_the_forced_duffing_oscillator():
    # Ueda's chaotic Duffing oscillator x'' + 0.05 x' + x^3 = 7.5 cos t. Reference: the tangent method,
    # rj.lyapunov_spectrum(f, [1, 0], duration=2000, transient=100, interval=1, k=1, rtol=atol=1e-9) = 0.1042
    # (block stderr 0.0065). The time-series estimate of x alone runs low on this forced system: measured
    # 0.084-0.091 (-13 % to -20 %) over records of 20000-40000 samples and 1000-2000 references
    reference = 0.1042
    dt, n = 2 * np.pi / 40, 25_000
    ts = 100.0 + np.arange(n) * dt
    f = lambda t, y, a: jnp.stack([y[1], -0.05 * y[1] - y[0] ** 3 + 7.5 * jnp.cos(t)])
    sol = diffrax.diffeqsolve(diffrax.ODETerm(f), diffrax.Tsit5(), 0.0, float(ts[-1]), None, jnp.array([1.0, 0.0]),
                              saveat=diffrax.SaveAt(ts=jnp.asarray(ts)), max_steps=2_000_000,
                              stepsize_controller=diffrax.PIDController(rtol=1e-9, atol=1e-9))
    r = largest_lyapunov_timeseries(np.asarray(sol.ys[:, 0]), dt, dimension=5, delay=10, horizon=400,
                                    n_references=1000)
    assert r.exponent == pytest.approx(reference, rel=0.25)


@pytest.mark.parametrize("second", [3.0, np.sqrt(2.0)])
def test_periodic_and_quasiperiodic_signals_do_not_diverge(second):
    t = np.arange(6000) * 0.05
    x = np.sin(t) + 0.4 * np.sin(second * t + 1.0)
    r = largest_lyapunov_timeseries(x, 0.05, dimension=4, horizon=400)
    # no exponential divergence: the curve rises by less than one e-fold, the fit covers it all, slope ~ 0
    assert r.fit_range == pytest.approx((0.0, r.times[-1]))
    assert abs(r.exponent) < 0.01 * LORENZ_LAMBDA


def test_plot_and_bad_arguments(lorenz_x, tmp_path):
    r = largest_lyapunov_timeseries(lorenz_x[:3000], DT, dimension=3, delay=10, horizon=200, n_references=300)
    plot_divergence(r, path=tmp_path / "divergence.png")
    assert (tmp_path / "divergence.png").stat().st_size > 0
    with pytest.raises(ValueError, match="method"):
        largest_lyapunov_timeseries(lorenz_x, DT, dimension=3, method="wolf")
    with pytest.raises(ValueError, match="too few"):
        largest_lyapunov_timeseries(lorenz_x[:500], DT, dimension=3, delay=10, horizon=400)
    with pytest.raises(ValueError, match="fit_range"):
        largest_lyapunov_timeseries(lorenz_x, DT, dimension=3, delay=10, horizon=100, fit_range=(2.0, 1.0))
