"""Coexisting attractors and basins: a bistable pre-loaded backlash oscillator, the grouping rules, exponents per
attractor."""

import math

import numpy as np
import pytest

import rattlejax as rj
from rattlejax._dynamics.attractor_lyapunov import attractor_lyapunov
from rattlejax._dynamics.basins import basins, group_attractors, reduce_periods
from rattlejax._dynamics.periodic_orbit import periodic_orbit

W, B1, ZETA, B0 = 0.8, 0.2, 0.02, 1.0


@pytest.fixture(scope="module")
def bistable():
    # constant stiffness, mean load B0 = 1, backlash 2, forcing at w = 0.8 below the natural frequency 1: a small
    # contact-free orbit (the linear steady state, amplitude 0.56 < B0) coexists with a large double-sided one
    m = rj.GearRattle1DOF(zeta=ZETA, eta=2.0, nu=12 * W, z1=24, amplitudes=[B1], mean_force=B0,
                          stiffness=rj.ConstantStiffness(1.0))
    return m, basins(m, np.linspace(-3, 4, 6), np.linspace(-3, 3, 6), transient=200, window=3)


def test_two_coexisting_orbits_with_their_basins(bistable):
    m, b = bistable
    assert b.label.shape == (6, 6) and bool(b.success.all()) and b.multistable
    assert [(a.period, rj.IMPACT_CLASSES[a.impact_class]) for a in b.attractors] == [(12, "double-sided"),
                                                                                    (12, "none")]
    assert sum(a.count for a in b.attractors) == 36 and b.fractions.sum() == pytest.approx(1.0)
    assert 0 < b.fractions[1] < b.fractions[0]
    assert np.all(b.label[b.impact_class == 0] == 1) and np.all(b.label[b.impact_class == 2] == 0)
    assert set(np.unique(b.label)) == {0, 1}


@pytest.fixture(scope="module")
def rattle_orbit(bistable):
    m, b = bistable
    return periodic_orbit(m, 1.0, y0=b.attractors[0].state, t0=b.t_end)


def test_attractors_agree_with_the_closed_form_and_with_shooting(bistable, rattle_orbit):
    m, b = bistable
    quiet, rattle = b.attractors[1], b.attractors[0]
    # the contact-free attractor is the linear steady state z = B0 + Im(H B1 exp(i w t))
    h = B1 / (1 - W**2 + 2j * ZETA * W)
    phase = np.exp(1j * W * b.t_end)
    np.testing.assert_allclose(quiet.state, [B0 + (h * phase).imag, (1j * W * h * phase).imag], atol=1e-6)
    # the rattling attractor is a stable periodic orbit: shooting from it converges without moving far
    o = rattle_orbit
    assert bool(o.converged) and bool(o.stable)
    np.testing.assert_allclose(o.y0, rattle.state, atol=1e-4)
    assert float(o.liouville) == pytest.approx(-2 * ZETA, rel=1e-6)


def test_basin_plot(bistable, tmp_path):
    _, b = bistable
    b.plot(path=tmp_path / "basins.png")
    assert (tmp_path / "basins.png").stat().st_size > 0
    assert "period 12, none" in b.summary()


def test_grouping_rules():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(4, 2))            # a period-4 cycle
    c = rng.normal(size=(4, 2)) + 5.0      # another period-4 cycle
    cycles = np.stack([a, np.roll(a, 2, axis=0), np.roll(a, 1, axis=0), c, a, a, a])
    period = np.array([4, 4, 4, 4, 0, 0, 4])
    impact = np.array([2, 2, 2, 2, 2, 1, 2])
    ok = np.array([True, True, True, True, True, True, False])
    labels, reps = group_attractors(cycles, period, impact, ok, shift=2, tol=1e-9)
    # a shift by a whole forcing period (2 samples) is the same attractor; by one sample it is not
    assert labels[1] == labels[0] and labels[2] != labels[0]
    assert labels[3] not in (labels[0], labels[2])
    # aperiodic members group by impact class; a failed member gets -1
    assert labels[4] != labels[5] and labels[6] == -1
    assert len(reps) == 5 and len(set(labels[:6])) == 5


def test_bad_basin_arguments():
    m = rj.GearRattle1DOF.paper_fig4(pitch_errors=False)
    with pytest.raises(ValueError, match="components"):
        basins(m, [0.0], [0.0], components=(0, 0))
    with pytest.raises(ValueError, match="max_period"):
        basins(m, [0.0], [0.0], window=1.0, max_period=12)


def test_exponent_per_attractor_with_its_spreads(bistable, rattle_orbit):
    m, b = bistable
    n_periods = 5
    # on a periodic orbit the k = 1 tangent run from e1 has grown to |M^N e1| after N periods (M: the shooting
    # monodromy), so the finite-time exponent is log|M^N e1| / (N T): the derivative paths of both engines agree
    # with it (the shifted affine start moves the tangent's start direction by ~1e-9 only)
    mono = np.linalg.matrix_power(rattle_orbit.monodromy, n_periods)
    expected = math.log(np.linalg.norm(mono[:, 0])) / (n_periods * float(rattle_orbit.period))
    for engine in ("affine", "diffrax"):
        r = b.lyapunov(m, members=2, duration=n_periods, rtols=(1e-8, 1e-10), engine=engine)
        assert r.engine == engine and len(r.runs) == 2
        assert r.exponents.shape == (2, 2, 2) and np.all(np.isfinite(r.exponents))
        assert r.names == tuple(a.name for a in b.attractors)
        np.testing.assert_allclose(r.exponents[0], expected, atol=2e-5)
        # the contact-free orbit is linear: its exponents are -zeta (a complex pair), up to the finite time
        assert r.mean[1] == pytest.approx(-ZETA, abs=2e-4)
        assert np.all(r.spread_members < 1e-5) and np.all(r.spread_tolerance < 1e-5)
    assert "over a 1e-09 start shift" in b.lyapunov(m, members=1, duration=n_periods).summary()
    with pytest.raises(ValueError, match="n_blocks"):
        attractor_lyapunov(m, b, duration=0.5)
    with pytest.raises(ValueError, match="perturbation"):
        attractor_lyapunov(m, b, perturbation=-1.0)


def test_period_reduced_to_the_orbit_a_member_approaches():
    # approaching a period-2 cycle along a multiplier -0.5 per cycle: the deviation flips sign every cycle
    cycle = np.array([[1.0, 0.0], [-1.0, 0.5]])
    n = np.arange(40)
    dev = 1e-3 * (-0.5) ** (n // 2)
    x = cycle[n % 2] + dev[:, None]
    assert list(reduce_periods(x[None], np.array([4]), tol=1e-2)) == [2]
    assert list(reduce_periods(x[None], np.array([4]), tol=1e-12)) == [4]
    assert list(reduce_periods(x[None], np.array([0]), tol=1e-2)) == [0]


def test_initial_phase_is_a_start_time(bistable):
    # a member started at phase 1/2 from the state a phase-0 member has reached at T_e / 2 is the same trajectory:
    # the same end state and attractor (a start time ignored or mis-scaled would give another trajectory)
    m, _ = bistable
    y_start = np.array([3.0, 0.5])
    te = float(m.excitation_period)
    half = rj.solve(m, 0.5 * te, unit="time", y0=y_start, save="final", solver="tsit5", rtol=1e-10, atol=1e-10)
    y_half = np.asarray(half.ys[-1])
    kw = dict(transient=20, window=3, rtol=1e-10, atol=1e-10)
    a = basins(m, [y_start[0]], [y_start[1]], phases=[0.0], **kw)
    b = basins(m, [y_half[0]], [y_half[1]], phases=[0.5], **kw)
    assert a.label.shape == (1, 1, 1) and b.phases.tolist() == [0.5]
    np.testing.assert_allclose(b.final[0, 0, 0], a.final[0, 0, 0], atol=1e-6)
    # the same state at the two phases is two initial conditions: not the same trajectory
    c = basins(m, [y_start[0]], [y_start[1]], phases=[0.5], **kw)
    assert np.max(np.abs(c.final[0, 0, 0] - a.final[0, 0, 0])) > 1e-3 or c.attractors[0].name != a.attractors[0].name


def test_phase_axis_and_fractions(bistable):
    m, _ = bistable
    b = basins(m, np.linspace(-3, 4, 3), np.linspace(-3, 3, 3), phases=[0.0, 0.25, 0.5], transient=100, window=3)
    assert b.label.shape == (3, 3, 3) and b.final.shape == (3, 3, 3, 2)
    f = b.phase_fractions()
    assert f.shape == (3, len(b.attractors))
    np.testing.assert_allclose(f.sum(axis=1), 1.0)  # no failed member here: every member is on an attractor
    np.testing.assert_allclose(f.mean(axis=0), b.fractions)
    r = b.lyapunov(m, members=1, duration=2, rtols=(1e-8,), n_blocks=2)
    assert r.members.shape[-1] == 3 and np.all(np.isfinite(r.exponents))
    with pytest.raises(ValueError, match="phases"):
        basins(m, [0.0], [0.0], phases=[1.0])


def test_multistability_per_parameter_point(bistable):
    # the batched map (models vmapped with the members) at W = 0.8 finds what basins() found on the same grid, and
    # far below resonance (W = 0.3: linear amplitude 0.22 < B0, |H| B1 small) the grid reaches one attractor
    m, b = bistable
    r = rj.multistability(m, "nu", [12 * W, 12 * 0.3], np.linspace(-3, 4, 6), np.linspace(-3, 3, 6), transient=200,
                          window=3)
    assert r.n_attractors[0] == 2 and bool(r.multistable[0])
    assert [a.name for a in r.attractors[0]] == [a.name for a in b.attractors]
    np.testing.assert_allclose([a.fraction for a in r.attractors[0]], b.fractions)
    np.testing.assert_allclose([sum(d.values()) for d in r.fractions()], 1.0)
    assert r.failed.tolist() == [0, 0] and r.n_members == 36
    assert "multistable" in r.summary() and r.engine == "affine"
    # the same map on diffrax: this oscillator is not chaotic, so every member lands where the exact engine's does,
    # the states to diffrax's error (tolerance 1e-10 over 200 excitation periods)
    d = rj.multistability(m, "nu", [12 * W, 12 * 0.3], np.linspace(-3, 4, 6), np.linspace(-3, 3, 6), transient=200,
                          window=3, engine="diffrax", rtol=1e-10, atol=1e-10)
    assert d.engine == "diffrax" and d.n_attractors.tolist() == r.n_attractors.tolist()
    assert d.fractions() == r.fractions()
    for x, y in zip(d.attractors, r.attractors):
        np.testing.assert_allclose([a.state for a in x], [a.state for a in y], atol=1e-6)
    ax = r.plot()
    assert ax[0].get_title().startswith("Coexisting attractors")


def test_attractor_exponent_text_says_when_a_spread_or_a_sign_cannot_be_known():
    from rattlejax._dynamics.attractor_lyapunov import AttractorLyapunov

    one = AttractorLyapunov(names=("period 12",), members=np.zeros((1, 1, 2), int), rtols=np.array([1e-8]),
                            exponents=np.array([[[0.004]]]), block_stderr=np.array([[[0.0094]]]),
                            mean=np.array([0.004]), spread_members=np.array([0.0]), spread_tolerance=np.array([0.0]),
                            duration=1.0)
    assert one.summary() == ("period 12: lambda_1 = 0.004 (spread over members n/a (1 member), over tolerance n/a "
                             "(1 tolerance), block stderr 0.0094; within 2 block stderr of 0: sign not resolved)")
    two = AttractorLyapunov(names=("chaos",), members=np.zeros((1, 2, 2), int), rtols=np.array([1e-8, 1e-10]),
                            exponents=np.array([[[0.0040, 0.0041], [0.0038, 0.0039]]]),
                            block_stderr=np.full((1, 2, 2), 1e-4), mean=np.array([0.00395]),
                            spread_members=np.array([1.4e-4]), spread_tolerance=np.array([1e-4]), duration=1.0)
    assert two.summary() == ("chaos: lambda_1 = 0.00395 (spread over members 0.00014, over tolerance 0.0001, block "
                             "stderr 0.0001)")


def test_the_affine_engine_samples_what_diffrax_samples_and_falls_back_off_the_cycle_starts():
    # the paper's case well damped (zeta = 0.05): every member on the period-12 double-sided orbit; both engines
    # from the same starts at two phases must find it member by member, the end states to diffrax's tolerance
    m = rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False)
    grid = (np.linspace(-18.0, 2.0, 3), np.linspace(-2.0, 2.0, 2))
    kw = dict(phases=[0.0, 0.5], transient=30, window=6, rtol=1e-10, atol=1e-10)
    a = basins(m, *grid, **kw)
    d = basins(m, *grid, engine="diffrax", **kw)
    assert (a.engine, d.engine) == ("affine", "diffrax")
    assert [(x.period, x.impact_class) for x in a.attractors] == [(12, 2)]
    np.testing.assert_array_equal(a.period, d.period)
    np.testing.assert_array_equal(a.impact_class, d.impact_class)
    np.testing.assert_allclose(a.final, d.final, atol=1e-6)
    # a phase that does not start on a mesh cycle (0.05 T_e = 0.6 T_z): diffrax under auto, refused when insisted
    assert basins(m, [0.0], [0.0], phases=[0.05], transient=2, window=3).engine == "diffrax"
    with pytest.raises(ValueError, match="do not start on a mesh cycle"):
        basins(m, [0.0], [0.0], phases=[0.05], transient=2, window=3, engine="affine")


def test_a_periodic_group_with_a_positive_exponent_is_named_not_an_attractor():
    """An attracting periodic orbit has lambda_1 <= 0 (its Floquet exponents): a group labelled periodic whose
    exponent is positive beyond two block standard errors is flagged, in ``unstable_periodic`` and the summary;
    an aperiodic group with the same exponent and a periodic group with a negative one are not."""
    from rattlejax._dynamics.attractor_lyapunov import AttractorLyapunov

    names = ("aperiodic, double-sided", "period 12, double-sided", "period 24, double-sided", "period 6, none")
    mean = np.array([0.006, -0.001, 0.0063, 0.0004])
    exps = np.repeat(mean[:, None, None], 2, axis=2)
    err = np.full_like(exps, 0.001)  # the last group: within two block stderr of 0, unresolved, not flagged
    res = AttractorLyapunov(names, np.zeros((4, 1, 2), int), np.array([np.nan, np.nan]), exps, err, mean,
                            np.zeros(4), np.zeros(4), 100.0, "affine", ("start", "start shifted 1e-09"), 1e-9)
    assert res.unstable_periodic() == [2]
    lines = res.summary().splitlines()
    assert ["not on an attractor" in line for line in lines] == [False, False, True, False]


def test_a_window_too_short_for_the_forcing_period_is_warned():
    """With a window of one excitation period (12 mesh periods) the longest period looked for is 5: an orbit
    locked to the forcing (period 12) cannot be found, and every member would read aperiodic without a word."""
    m = rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False)
    with pytest.warns(UserWarning, match="below the forcing period"):
        b = rj.basins(m, np.linspace(-2.0, 2.0, 2), np.linspace(-1.0, 1.0, 2), transient=2, window=1,
                      components=("z", "dz"))  # by name, as the study files give them
    assert np.all(b.period[b.label >= 0] == 0) and b.components == (0, 1)
    with pytest.raises(ValueError, match="components\\[1\\] = 'zz' is not a state"):
        rj.basins(m, [0.0, 1.0], [0.0, 1.0], components=("z", "zz"))
