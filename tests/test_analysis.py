"""Analysis: spectra, impact classification, period detection, bifurcation diagrams, rattle metrics."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rattlejax as rj


def test_spectrum_recovers_bin_centred_lines_exactly():
    dt, n = 0.01, 4000
    t = np.arange(n) * dt
    df = 1 / (n * dt)
    f1, f2 = 40 * df, 130 * df
    x = 0.3 + 2.0 * np.sin(2 * np.pi * f1 * t + 0.4) + 0.25 * np.sin(2 * np.pi * f2 * t - 1.0)
    for window in ("hann", "rect"):
        f, a = rj.amplitude_spectrum(x, dt, window=window)
        assert a[40] == pytest.approx(2.0, rel=1e-10) and a[130] == pytest.approx(0.25, rel=1e-10)
    peaks = rj.find_peaks(f, a, lines={"E1": f1, "mesh": f2}, n=2)
    assert [(p.label, round(p.frequency / df)) for p in peaks] == [("E1", 40), ("mesh", 130)]


def test_peak_frequency_is_refined_between_bins_and_labels_only_the_line_it_is():
    dt, n = 0.01, 1000
    t = np.arange(n) * dt
    df = 1 / (n * dt)
    for offset in (0.0, 0.25, 0.45, 0.7):
        f, a = rj.amplitude_spectrum(np.sin(2 * np.pi * (40 + offset) * df * t), dt)
        # the true line, not the bin centre; another line 0.95 bins off is not this one (it is within 1.5 bins of
        # the largest bin, where the label used to be decided)
        true, other = (40 + offset) * df, (40 + offset + 0.95) * df
        (p,) = rj.find_peaks(f, a, lines={"true": true}, n=1)
        assert abs(p.frequency - true) < 0.02 * df and p.label == "true"
        assert rj.find_peaks(f, a, lines={"other": other}, n=1)[0].label == ""


def test_flattop_reads_off_bin_amplitudes():
    dt, n = 0.01, 4000
    t = np.arange(n) * dt
    df = 1 / (n * dt)
    x = 1.5 * np.sin(2 * np.pi * 40.5 * df * t)  # half-way between bins: the worst case
    _, hann = rj.amplitude_spectrum(x, dt, window="hann")
    _, flat = rj.amplitude_spectrum(x, dt, window="flattop")
    assert hann.max() < 0.9 * 1.5  # Hann's scalloping loss (-1.42 dB)
    assert flat.max() == pytest.approx(1.5, rel=2e-3)


def test_impact_classes_and_counts_on_constructed_trajectories():
    t = np.linspace(0.0, 10.0, 20001)  # ten periods of sin(2 pi t)
    s, c = np.sin(2 * np.pi * t), 2 * np.pi * np.cos(2 * np.pi * t)
    gap = 1.5
    none = rj.impact_statistics(t, 1.0 + 0.5 * s, 0.5 * c, gap)
    single = rj.impact_statistics(t, 0.2 + 0.5 * s, 0.5 * c, gap)
    double = rj.impact_statistics(t, -0.5 + 2.0 * s, 2.0 * c, gap)
    assert [int(none.impact_class), int(single.impact_class), int(double.impact_class)] == [0, 1, 2]
    assert int(single.drive_losses) == 10 and int(single.drive_impacts) == 10 and int(single.back_impacts) == 0
    assert int(double.back_impacts) == 10 and int(double.back_losses) == 10
    # 0.2 + 0.5 sin < 0 where sin < -0.4: the fraction (pi - 2 asin(0.4)) / (2 pi) of each period
    assert float(single.fraction_gap) == pytest.approx((np.pi - 2 * np.arcsin(0.4)) / (2 * np.pi), abs=1e-3)
    # the approach speed at re-contact is |d'| where d = 0: 0.5 * 2 pi * cos(asin(0.4))
    assert float(single.drive_impact_speed) == pytest.approx(np.pi * np.sqrt(1 - 0.16), rel=1e-3)
    per = rj.impacts_per_cycle(t, -0.5 + 2.0 * s, gap, 1.0)
    np.testing.assert_array_equal(per["back_impacts"], np.ones(10, dtype=int))
    # batches: leading axes are kept
    both = rj.impact_statistics(t, np.stack([1.0 + 0.5 * s, -0.5 + 2.0 * s]), np.stack([0.5 * c, 2.0 * c]), gap)
    np.testing.assert_array_equal(both.impact_class, [0, 2])


def test_model_regimes_known_from_physics():
    base = dict(zeta=0.05, nu=2 * np.pi * rj.PAPER_MESH_FREQUENCY, z1=24, stiffness=rj.SatoStiffness(1.6))
    heavy = rj.GearRattle1DOF(**base, eta=2.0, mean_force=3.0, amplitudes=[0.3, 0.05])
    free = rj.GearRattle1DOF(**base, eta=0.5, mean_force=0.0, amplitudes=[2.5, 0.6])
    y_static = jnp.array([3.0 / float(heavy.stiffness.mean()), 0.0])
    # the loaded gear never leaves the drive flank, and the metrics say so (a study that does not rattle says so)
    with pytest.warns(rj.NoRattleWarning, match="does not rattle"):
        a = rj.solution_metrics(rj.solve(heavy, 10, unit="excitation", y0=y_static, save=4000, save_from=5))
    b = rj.solution_metrics(rj.solve(free, 10, unit="excitation", save=4000, save_from=5))
    assert int(a["impact_class"]) == 0 and float(a["impact_rate"]) == 0.0
    assert int(b["impact_class"]) == 2 and float(b["back_impact_rate"]) > 0


def test_period_detection():
    # a forced linear oscillator sampled once per forcing period: one Poincare point
    m = rj.GearRattle1DOF(zeta=0.05, eta=2.0, nu=0.6, z1=20, mean_force=4.0, amplitudes=[0.5],
                          stiffness=rj.ConstantStiffness(1.0))
    T = float(m.excitation_period)
    sol = rj.solve(m, 80, unit="excitation", save=np.arange(40, 81) * 1.0, rtol=1e-11, atol=1e-11)
    assert int(rj.detect_period(np.asarray(sol.ys))) == 1
    k = np.arange(200)
    period2 = np.stack([np.where(k % 2 == 0, 1.0, -0.5), np.where(k % 2 == 0, 0.3, 0.7)], axis=-1)
    assert int(rj.detect_period(period2)) == 2
    quasi = np.stack([np.sin(k * np.sqrt(2.0)), np.cos(k * np.sqrt(2.0))], axis=-1)
    assert int(rj.detect_period(quasi)) == 0
    assert T > 0


def test_bifurcation_fig5_setting_runs_and_continuation_returns_to_unique_branch():
    fig5 = rj.GearRattle1DOF.paper_fig4(zeta=0.01, pitch_errors=False)
    d = rj.bifurcation_diagram(fig5, "eta", [4.0, 16.6666], transient_cycles=24, n_samples=24)
    assert d.samples.shape == (2, 24, 2) and np.all(np.isfinite(d.samples)) and d.success.all()
    # a strongly damped setting with a unique periodic response: up and down sweeps land on the same points
    m = rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False)
    vals = [14.0, 16.6666, 20.0]
    up, down = rj.bifurcation_diagram(m, "eta", vals, mode="continuation", transient_cycles=240, n_samples=48)
    np.testing.assert_array_equal(down.values, vals[::-1])
    assert list(up.period) == [12, 12, 12] and list(down.period) == [12, 12, 12]  # the forcing period
    # compare the sets of Poincare points (the phase within the forcing period differs between the sweeps)
    for i in range(3):
        a = np.sort(up.samples[i, -12:, 0])
        b = np.sort(down.samples[2 - i, -12:, 0])
        np.testing.assert_allclose(a, b, atol=1e-5)


def test_rattle_intensity_gradient_matches_finite_difference():
    m0 = rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False)
    m0 = eqx.tree_at(lambda m: m.backlash_width, m0, jnp.asarray(0.5))
    y_orbit = rj.solve(m0, 20, unit="excitation", rtol=1e-11, atol=1e-11).ys[-1]
    T = float(m0.excitation_period)
    ts = jnp.linspace(20 * T, 20.5 * T, 257)
    cfg = rj.SolveConfig(n_cycles=16, save_final=False, max_steps=200_000)

    def intensity(zeta):
        m = eqx.tree_at(lambda q: q.zeta, m0, zeta)
        sol = rj.solve_traced(m, y_orbit, 20 * T, 20.5 * T, 1e-10, 1e-10, ts, None, cfg)
        return rj.rattle_intensity(m, sol.ts, sol.ys)

    g = float(jax.grad(intensity)(jnp.asarray(0.05)))
    h = 1e-5
    fd = (float(intensity(jnp.asarray(0.05 + h))) - float(intensity(jnp.asarray(0.05 - h)))) / (2 * h)
    assert g == pytest.approx(fd, rel=1e-4)


def test_reference_lines_of_the_paper_case():
    m = rj.GearRattle1DOF.paper_fig4()
    lines = rj.reference_lines(m)
    assert lines["E1"] == pytest.approx(2 * rj.PAPER_MESH_FREQUENCY / 24)
    assert lines["mesh"] == pytest.approx(rj.PAPER_MESH_FREQUENCY)
    assert lines["rot*1"] == pytest.approx(lines["E1"] / 2)
    d = rj.reference_lines(rj.default_driveline())
    assert d["mesh"] == pytest.approx(360.0) and d["E1"] == pytest.approx(30.0) and d["mode1"] == pytest.approx(10.0, rel=1e-3)
    # four cylinders fire twice per turn: the even rotational harmonics are engine orders and carry their names
    # (computed by two routes they differed in the last bit, and a 29.88 Hz peak was labelled rot*2, not E1)
    assert "rot*2" not in d and "rot*4" not in d and d["rot*1"] == pytest.approx(15.0) and "rot*3" in d
    peaks = rj.find_peaks(np.arange(0.0, 100.0, 0.5), np.exp(-((np.arange(0.0, 100.0, 0.5) - 29.9) / 0.6) ** 2),
                          lines=d)
    assert peaks[0].label == "E1"


def test_exponent_map_centres_each_cell_on_its_values_in_any_order():
    """Unsorted grid values (matplotlib's "nearest" shading misplaced cells and dropped a row) and a one-value axis
    (it drew nothing): each cell holds its own member, centred on its own values."""
    from matplotlib.figure import Figure

    lam = np.array([[1.0, 2.0], [3.0, 4.0]])
    ax = Figure().subplots()
    rj.plot_exponent_map(lam, np.ones((2, 2), bool), [2.0, 1.0], [1e-2, 1e-3], ax=ax, marked=lam > 3.5)
    mesh = ax.collections[0]
    # rows eta = 1, 2 and columns zeta = 1e-3, 1e-2 after sorting
    np.testing.assert_array_equal(np.asarray(mesh.get_array()).reshape(2, 2), [[4.0, 3.0], [2.0, 1.0]])
    corners = mesh.get_coordinates()  # (rows + 1, cols + 1, 2): cell edges, geometric midpoints on the log axis
    np.testing.assert_allclose(corners[0, :, 0], [1e-3 / np.sqrt(10), np.sqrt(1e-5), 1e-2 * np.sqrt(10)])
    np.testing.assert_allclose(corners[:, 0, 1], [0.5, 1.5, 2.5])
    dots = ax.lines[0].get_xydata()
    np.testing.assert_array_equal(dots, [[1e-3, 1.0]])  # the marked member (lam = 4) at its own values
    ax = Figure().subplots()
    rj.plot_exponent_map([[0.5]], [[True]], [4.0], [1e-2], ax=ax)
    corners = ax.collections[0].get_coordinates()
    assert corners[0, 1, 0] > corners[0, 0, 0] and corners[1, 0, 1] > corners[0, 0, 1]  # a cell, not a line


def test_plot_functions_draw_on_the_given_axes_and_never_switch_the_backend(tmp_path):
    import matplotlib
    from matplotlib.figure import Figure

    backend = matplotlib.get_backend()
    lam = np.array([[0.1, -0.2], [np.inf, 0.3]])
    ok = np.array([[True, True], [False, True]])
    ax = Figure().subplots()
    assert rj.plot_exponent_map(lam, ok, [1.0, 2.0], [1e-3, 1e-2], ax=ax) is ax
    shown = np.ma.filled(ax.collections[0].get_array().astype(float), np.nan).reshape(2, 2)
    np.testing.assert_array_equal(shown, np.where(ok, lam, np.nan))  # a failed member is left blank
    ax = Figure().subplots()
    values, intensity, gradient = np.array([1.0, 2.0, 3.0, 4.0]), np.array([1.0, 4.0, 9.0, 16.0]), 2 * np.arange(1.0, 5)
    keep = np.array([True, True, False, True])
    assert rj.plot_sensitivity_curve("k1", values, intensity, gradient, keep, ax=ax) is ax
    np.testing.assert_array_equal(ax.lines[0].get_ydata(), intensity[keep])
    x = np.random.default_rng(0).normal(size=200)
    sizes = np.array([10, 100, 200])
    conv = np.array([[x[:n].mean(), x[:n].mean() - 0.1, x[:n].mean() + 0.1] for n in sizes])
    fig = rj.plot_distributions({"q": x}, {"q": rj.exceedance(x, 0.95)}, sizes, {"q": conv}, {"q": "q [N]"}, 0.95,
                                path=tmp_path / "mc.png")
    counts = [p.get_height() for p in fig.axes[0].patches]
    assert sum(counts) == x.size and (tmp_path / "mc.png").stat().st_size > 0
    assert matplotlib.get_backend() == backend


def test_a_period_needs_more_than_twice_its_samples():
    # a sequence of period 12 (one forcing period of the paper's data): found from 25 samples, not from 24
    rng = np.random.default_rng(0)
    orbit = rng.normal(size=(12, 2))
    points = np.tile(orbit, (3, 1))
    assert rj.detect_period(points[:25]) == 12 and rj.detect_period(points[:24]) == 0


def test_a_long_period_is_checked_over_a_whole_period_of_pairs():
    """A sequence that repeats after 24 samples only over its last 12 pairs (72 samples, the last half compared: 12
    pairs, half a period) is not periodic: the samples 48-59 do not repeat 24-35. The same sequence with a whole
    period repeated is."""
    rng = np.random.default_rng(1)
    points = rng.normal(size=(72, 2))
    points[60:] = points[36:48]
    assert rj.detect_period(points, max_period=35) == 0
    points[48:] = points[24:48]
    assert rj.detect_period(points, max_period=35) == 24


def test_a_failed_member_of_a_regime_map_has_no_class_and_no_period():
    """A member whose solve failed read impact class 0 ("none") and period 0 ("aperiodic") from its unfinished
    samples: now -1 for both, as a basin map's failed member is labelled, whichever engine built the result (the
    rule is the result's own: every path constructs it); the bifurcation diagram's period likewise."""
    ok = np.array([[True, False]])
    rm = rj.RegimeMap("eta", np.array([4.0]), "zeta", np.array([0.01, 0.02]), np.array([[2, 0]]),
                      np.array([[12, 0]]), np.ones((1, 2)), np.ones((1, 2)), np.ones((1, 2)), ok)
    assert rm.impact_class.tolist() == [[2, -1]] and rm.period.tolist() == [[12, -1]]
    bd = rj.BifurcationDiagram(np.array([4.0, 16.0]), np.zeros((2, 3, 2)), np.zeros((2, 2)), np.array([12, 0]),
                               ok[0], "independent", "eta")
    assert bd.period.tolist() == [12, -1]


def test_a_driveline_bifurcation_figure_names_the_mesh_coordinate_and_units():
    """With the model, a driveline's diagram shows psi3 (the loose gear's coordinate, not the clutch angle psi1 of
    component 0) in rad, and the parameter with its unit; an Eq. 7 diagram without the model still reads z."""
    import matplotlib

    matplotlib.use("Agg")
    m = rj.periodic_rattle_driveline()
    samples = np.arange(2 * 3 * 6, dtype=float).reshape(2, 3, 6)
    d = rj.BifurcationDiagram(np.array([1e-4, 1.2e-4]), samples, samples[:, -1], np.zeros(2, int),
                              np.ones(2, bool), "independent", "backlash", "driveline")
    ax = rj.plot_bifurcation(d, model=m)
    assert ax.get_ylabel().startswith("psi3 [rad]") and ax.get_xlabel() == "backlash [m]"
    np.testing.assert_array_equal(ax.lines[0].get_ydata(), samples[..., 2].ravel())
    e = rj.BifurcationDiagram(np.array([1.0]), np.zeros((1, 3, 2)), np.zeros((1, 2)), np.zeros(1, int),
                              np.ones(1, bool), "independent", "eta")
    assert rj.plot_bifurcation(e).get_ylabel().startswith("z (")
