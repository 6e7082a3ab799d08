"""Monte Carlo over Gaussian pitch deviations: estimators, ISO 1328 sigma, a model with a known response."""

import json
import math

import numpy as np
import pytest

import rattlejax as rj


# ---- estimators, against distributions we know ---------------------------------------------------------
def test_mean_and_quantile_intervals_cover_at_their_level():
    rng = np.random.default_rng(1)
    trials, n = 1000, 40
    cover_mean = cover_median = cover_var = 0
    for _ in range(trials):
        x = rng.normal(2.0, 3.0, n)
        _, lo, hi = rj.mean_ci(x)
        cover_mean += lo <= 2.0 <= hi
        _, lo, hi = rj.quantile_ci(x, 0.5)
        cover_median += lo <= 2.0 <= hi
        _, lo, hi = rj.variance_ci(x)
        cover_var += lo <= 9.0 <= hi
    # binomial(1000, 0.95) has sd 0.007: 0.93 is 3 sd below the nominal level
    assert cover_mean / trials > 0.93
    assert cover_median / trials > 0.93  # order-statistic intervals are conservative
    assert cover_var / trials > 0.93


@pytest.mark.parametrize("q, level", [(0.5, 0.95), (0.95, 0.95), (0.99, 0.95), (0.05, 0.9), (0.9, 0.99)])
def test_a_quantile_interval_has_both_bounds_from_the_smallest_n_it_names(q, level):
    from scipy.stats import binom

    from rattlejax._ensembles.estimators import quantile_ci_min_n

    a = 1.0 - level
    # the order-statistic ranks, from scipy's binomial quantiles: the first n with both ranks inside 0 .. n - 1
    searched = next(n for n in range(1, 2000)
                    if binom.ppf(a / 2, n, q) >= 1 and binom.ppf(1 - a / 2, n, q) <= n - 1)
    need = quantile_ci_min_n(q, level)
    assert need == searched
    x = np.random.default_rng(0).normal(size=need)
    assert np.all(np.isfinite(rj.quantile_ci(x, q, level)))
    assert np.isnan(rj.quantile_ci(x[:-1], q, level)[1:]).any()


def test_intervals_of_antithetic_pairs_cover_at_their_level():
    """Pairs are not independent samples: the extreme case, each pair two equal values (a response even in the
    deviations), made the order-statistic interval of the median over all 200 members cover 0.86 of the time;
    taken over the pairs' first members it covers at least the level."""
    rng = np.random.default_rng(2)
    sampler = rj.PitchSampler("gaussian", 1.0, 1.0, 50, antithetic=True)
    trials, pairs, cover_median, cover_p = 1000, 100, 0, 0
    for _ in range(trials):
        x = np.repeat(rng.normal(size=pairs), 2)
        q = {"peak_force": x, "rattle_intensity": x, "impact_rate": x, "double_sided": (x > 1.0).astype(float)}
        est = rj.MonteCarloReport(None, q, sampler).estimates()
        lo, hi = est["peak_force"]["q0.5"]["ci"]
        cover_median += lo <= 0.0 <= hi
        lo, hi = est["p_double_sided"]["ci"]
        cover_p += lo <= 0.15865525393145707 <= hi  # P(N(0, 1) > 1)
    # binomial(1000, 0.95) has sd 0.007: 0.93 is 3 sd below the nominal level
    assert cover_median / trials > 0.93 and cover_p / trials > 0.93
    note = rj.MonteCarloReport(None, q, sampler).estimates()["peak_force"]["q0.99"]["ci_note"]
    assert note.endswith("needs n >= 368 antithetic pairs (here 100)")


def test_wilson_interval_matches_its_closed_form():
    # 0 successes in 10: upper bound z^2 / (n + z^2) with z = 1.959964
    p, lo, hi = rj.wilson_ci(0, 10)
    z = 1.959963984540054
    assert p == 0.0 and lo == 0.0
    assert hi == pytest.approx(z * z / (10 + z * z), rel=1e-12)


def test_exceedance_curve_and_band():
    x, p, lo, hi = rj.exceedance([3.0, 1.0, 2.0, 4.0])
    np.testing.assert_array_equal(x, [1, 2, 3, 4])
    np.testing.assert_allclose(p, [0.75, 0.5, 0.25, 0.0])
    assert np.all(lo <= p) and np.all(p <= hi)


# ---- ISO 1328 -------------------------------------------------------------------------------------------
def test_iso_tolerance_steps_by_sqrt2_per_class_and_checks_ranges():
    f5 = rj.single_pitch_tolerance(5, 2.0, 48.0)
    assert f5 == pytest.approx(0.001 * 48 + 0.4 * 2 + 5)  # class 5 is the base of the formula
    for a in range(1, 11):
        ratio = rj.single_pitch_tolerance(a + 1, 2.0, 48.0) / rj.single_pitch_tolerance(a, 2.0, 48.0)
        assert ratio == pytest.approx(math.sqrt(2.0), rel=1e-12)
    assert rj.single_pitch_tolerance(6, 2.0, 48.0, rounded=True) == 8.5
    with pytest.raises(ValueError, match="grade"):
        rj.single_pitch_tolerance(12, 2.0, 48.0)
    with pytest.raises(ValueError, match="module_mm"):
        rj.single_pitch_tolerance(6, 0.2, 48.0)


def test_iso_sampler_sigma_and_realised_variance():
    gear = rj.default_gear_pair()
    x_st = 6e-6
    s = rj.iso_pitch_sampler(6, gear, length_unit=x_st, remove_mean=False)
    d1 = 2e3 * gear.reference_radius1
    expected = rj.single_pitch_tolerance(6, 2.0, d1) / 3 * math.cos(gear.pressure_angle) * 1e-6 / x_st
    assert s.pinion == pytest.approx(expected, rel=1e-12)
    draws = np.stack([np.asarray(s.realisation(0, r, gear.z1).pinion) for r in range(400)])
    _, lo, hi = rj.variance_ci(draws.reshape(-1), level=0.999)
    assert lo <= s.pinion**2 <= hi
    anti = rj.iso_pitch_sampler(6, gear, length_unit=x_st, antithetic=True)
    a0, a1 = anti.realisation(7, 4, gear.z1), anti.realisation(7, 5, gear.z1)
    np.testing.assert_array_equal(np.asarray(a0.pinion), -np.asarray(a1.pinion))
    np.testing.assert_allclose(np.asarray(a0.pinion).mean(), 0.0, atol=1e-12)  # remove_mean


# ---- a model whose response to the error is linear ----------------------------------------------------
def linear_gear():
    """Eq. 7 with constant stiffness, one tooth per gear and a mean load that keeps the flanks in contact:
    ``z'' + 2 zeta z' + z + e = B0 + B1 sin(w t)`` with constant ``e = x_p - x_w``. The steady state is
    ``z = B0 - e + B1 Im(exp(i w t) / (1 - w^2 + 2 i zeta w))``, so the Poincare sample of ``z`` is normal with
    variance ``sigma_p^2 + sigma_w^2`` about the error-free value."""
    # forcing at w = 0.4 (off resonance); transients decay like exp(-0.1 t), 3e-14 after the 20-period transient
    return rj.GearRattle1DOF(zeta=0.1, eta=50.0, nu=0.2, amplitudes=[0.3], mean_force=2.0, z1=1,
                             stiffness=rj.ConstantStiffness())


def closed_form_z(model, t):
    w = 2.0 * math.pi / float(model.excitation_period)
    h = 1.0 / (1.0 - w * w + 2j * float(model.zeta) * w)
    return float(model.mean_force) + float(model.amplitudes[0]) * (np.exp(1j * w * t) * h).imag


@pytest.fixture(scope="module")
def linear_runs():
    model = linear_gear()
    plain = rj.PitchSampler("gaussian", 0.3, 0.4, 1)
    anti = rj.PitchSampler("gaussian", 0.3, 0.4, 1, antithetic=True)
    kw = dict(transient=20, duration=2, unit="excitation", n_poincare=1, progress=False, cycles_per_segment=1)
    return model, rj.monte_carlo(model, plain, 300, seed=5, **kw), rj.monte_carlo(model, anti, 300, seed=5, **kw)


def test_monte_carlo_recovers_mean_and_variance_of_a_linear_response(linear_runs):
    model, plain, _ = linear_runs
    z = np.asarray(plain.dataset.poincare)[:, 0, 0]
    settings = json.loads(plain.dataset.attrs["settings"])
    t = (settings["transient_cycles"] + 1) * float(model.mesh_period)
    _, lo, hi = rj.mean_ci(z, level=0.99)
    assert lo <= closed_form_z(model, t) <= hi
    _, lo, hi = rj.variance_ci(z, level=0.99)
    assert lo <= 0.3**2 + 0.4**2 <= hi
    # always in contact: no impacts, no double-sided members
    est = plain.estimates()
    assert est["p_double_sided"]["estimate"] == 0.0
    assert est["impact_rate"]["mean"] == 0.0


def test_antithetic_pairs_cancel_a_linear_response(linear_runs):
    model, plain, anti = linear_runs
    z_plain = np.asarray(plain.dataset.poincare)[:, 0, 0]
    z_anti = np.asarray(anti.dataset.poincare)[:, 0, 0]
    m, lo, hi = rj.mean_ci(z_anti, antithetic=True)
    _, plo, phi = rj.mean_ci(z_plain)
    settings = json.loads(anti.dataset.attrs["settings"])
    t = (settings["transient_cycles"] + 1) * float(model.mesh_period)
    assert m == pytest.approx(closed_form_z(model, t), abs=1e-7)
    assert (hi - lo) < 1e-4 * (phi - plo)


def test_monte_carlo_is_reproducible_by_seed_and_reports_intervals():
    model = rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False)
    sampler = rj.iso_pitch_sampler(7, rj.default_gear_pair(), length_unit=6e-6)
    kw = dict(transient=1, duration=1, progress=False)
    a = rj.monte_carlo(model, sampler, 6, seed=11, **kw)
    b = rj.monte_carlo(model, sampler, 6, seed=11, **kw)
    c = rj.monte_carlo(model, sampler, 6, seed=12, **kw)
    np.testing.assert_array_equal(a.quantities["rattle_intensity"], b.quantities["rattle_intensity"])
    assert not np.array_equal(a.quantities["rattle_intensity"], c.quantities["rattle_intensity"])
    summary = a.summary()
    json.dumps(summary)  # JSON-ready
    e = summary["estimates"]["rattle_intensity"]
    assert e["mean_ci"][0] <= e["mean"] <= e["mean_ci"][1]
    # 6 members: a median interval (n >= 6) but no upper bound of the 0.95 quantile (n >= 72), and it says so
    assert "ci_note" not in e["q0.5"] and np.isnan(e["q0.95"]["ci"][1])
    assert e["q0.95"]["ci_note"].endswith("needs n >= 72 members (here 6)")
    assert "(nan bounds: a distribution-free 95% interval of the 0.95 quantile needs n >= 72" in str(a)
    conv = a.convergence()
    assert conv["n"][-1] == 6 and conv["rattle_intensity"].shape == (len(conv["n"]), 3)
    # the probability's convergence row is the summary's Wilson interval (a t interval read [1, 1] at P = 1)
    p = summary["estimates"]["p_double_sided"]
    np.testing.assert_allclose(conv["double_sided"][-1], [p["estimate"], *p["ci"]])
    with pytest.raises(ValueError, match="level"):
        rj.monte_carlo(model, sampler, 6, level=1.5)
    # a grid would pool several parameter points into one sample; a per-tooth sigma, a missing sampler, a name
    # for a model: each refused naming what it got, before anything runs
    with pytest.raises(ValueError, match="grid = {'eta': 2}"):
        rj.monte_carlo(model, sampler, 6, grid={"eta": [4.0, 8.0]})
    with pytest.raises(ValueError, match="PitchSampler pinion"):
        rj.PitchSampler("gaussian", np.array([0.1, 0.2]), 0.1, z2=50)
    with pytest.raises(ValueError, match="sampler = NoneType"):
        rj.monte_carlo(model, None, 6)
    with pytest.raises(ValueError, match="model = str"):
        rj.monte_carlo("paper_fig4", sampler, 6)
    with pytest.raises(ValueError, match="gear = NoneType"):
        rj.iso_pitch_sampler(6, None, length_unit=6e-6)
