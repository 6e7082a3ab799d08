"""Gradients of the rattle intensity: AD (reverse and forward) against central differences; design."""

import warnings

import numpy as np
import pytest

import rattlejax as rj

DESIGN = rj.RattleObjective(transient=1, duration=1)  # transient: see TIGHT
# Eq. 7 at zeta = 0.05 forgets its start within ~100 t*, far less than one excitation period (645 t*): one period
# of transient and one averaged (the periodic response repeats every excitation period)
TIGHT = rj.RattleObjective(transient=1, duration=1, rtol=1e-10, atol=1e-10)


def periodic_gear(width=0.05):
    """Eq. 7 at zeta = 0.05: a periodic regime (the paper's chaos needs zeta ~ 1e-3), backlash kinks smoothed
    over 0.05 x_st (the AD gradient through an exact kink converges only like the tolerance to the power ~0.4:
    2e-3 relative at 1e-9, 3.5e-4 at 1e-11, against 2e-6 smoothed at 1e-11)."""
    return rj.set_path(rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False), "backlash_width", width)


def test_gear_gradient_matches_central_difference():
    # nu moves the stiffness breakpoints in time: its gradient needs smoothed Eq. 8 kinks (see sensitivity)
    model = rj.set_path(periodic_gear(), "stiffness.width", 0.02)
    # reverse mode against central differences here ("auto" would take forward mode for three parameters)
    s = rj.sensitivity(model, ("zeta", "eta", "nu"), objective=TIGHT, mode="reverse")
    assert bool(s.ok) and s.mode == "reverse"
    assert np.all(np.abs(s.finite_difference) > 0)
    assert np.max(s.relative_error[:2]) < 1e-4, str(s)
    # nu moves the breakpoints, which the gradient holds fixed: measured 6e-4 (1e-10), 5e-4 (1e-12)
    assert s.relative_error[2] < 2e-3, str(s)


def test_forward_and_reverse_modes_agree():
    # the model and parameters of the test above: the reverse-mode function is compiled once for both
    model = rj.set_path(periodic_gear(), "stiffness.width", 0.02)
    rev = rj.sensitivity(model, ("zeta", "eta", "nu"), objective=TIGHT, mode="reverse", check=False)
    fwd = rj.sensitivity(model, ("zeta", "eta", "nu"), objective=TIGHT, mode="forward", check=False)
    assert fwd.finite_difference is None
    np.testing.assert_allclose(fwd.value, rev.value, rtol=1e-8)
    # ForwardMode takes slightly different steps (values differ by 1e-9): both carry the kink error, and for nu
    # the error of the fixed breakpoints (< 2e-3 against central differences, above)
    np.testing.assert_allclose(fwd.gradient[:2], rev.gradient[:2], rtol=1e-4)
    np.testing.assert_allclose(fwd.gradient[2], rev.gradient[2], rtol=2e-3)


# the periodic impacting driveline: periods 20-24 after rest, where it repeats every excitation period
RATTLING = rj.RattleObjective(transient=20, duration=4, rtol=1e-10, atol=1e-13)


def test_clutch_gradients_through_eq3_where_the_teeth_hit_match_central_differences():
    """Issue 12: dR/dk_c1 and dR/dH_c on a driveline that rattles (two drive-flank and one back-flank impact
    per excitation period, periodic), AD against central differences to 1e-3 relative."""
    model = rj.periodic_rattle_driveline()
    sol = rj.solve(model, 24, unit="excitation", save=4 * 4096, save_from=20, rtol=1e-10, atol=1e-13)
    counts = rj.impacts_per_cycle(sol.ts, sol.mesh_deflection(), model.backlash_gap, float(model.excitation_period))
    assert np.all(counts["drive_impacts"] >= 1) and np.all(counts["back_impacts"] >= 1)
    s = rj.sensitivity(model, ("clutch.k1", "clutch.hysteresis"), objective=RATTLING, mode="forward")
    assert bool(s.ok)
    # measured 6e-5 and 1.5e-5
    assert np.max(s.relative_error) < 1e-3, str(s)
    # stiffer first stage, more rattle: the 10 Hz clutch mode moves towards the 30 Hz firing order
    assert s.gradient[0] > 0


def test_ensemble_mean_gradient_agrees_with_difference_of_mean():
    gear = rj.default_gear_pair()
    sampler = rj.PitchSampler("gaussian", 0.3, 0.3, gear.z2)
    # forward mode: the same estimator, and its program compiles in 19 s against reverse mode's 26 s (the reverse
    # path is checked against central differences by the single-member tests above)
    s = rj.sensitivity(periodic_gear(), ("zeta",), objective=TIGHT, realisations=2, pitch=sampler,
                       seed=3, mode="forward")
    assert s.value.shape == (2,) and s.gradient.shape == (2, 1)
    assert np.all(s.ok)
    assert np.max(s.relative_error) < 3e-4
    summary = s.ensemble_summary()
    assert bool(summary["agree"][0])
    # the realisations differ, so the per-member gradients do too
    assert summary["gradient_spread"][0] > 0


def test_sweep_gradient_matches_slope_of_the_curve():
    # in the periodic impacting window (from rest, the first periods' impact onsets make R(k_c1) rough)
    model = rj.periodic_rattle_driveline()
    ks = np.array([8.0, 8.01])
    sw = rj.sensitivity_sweep(model, "clutch.k1", ks, objective=RATTLING)
    assert np.all(sw.ok)
    slope = np.diff(sw.intensity) / 0.01
    mid = 0.5 * (sw.gradient[0] + sw.gradient[1])
    np.testing.assert_allclose(mid, slope, rtol=1e-3)
    assert list(sw.to_dataset().dims) == ["clutch.k1"]
    assert np.all(sw.slope_check()["agree"]) and np.all(sw.to_dataset().slope_agrees)


def test_slope_check_flags_a_gradient_the_curve_does_not_bear_out():
    # R = v^3: the trapezoid of R' = 3 v^2 over [a, b] misses R(b) - R(a) by (b - a)^3 / 2 exactly
    v = np.array([1.0, 0.5, 2.0, 1.5, 2.5])  # any order: checked along the sorted values
    ok = np.ones(5, bool)
    sw = rj.SensitivitySweep("x", v, v**3, 3 * v**2, ok)
    c = sw.slope_check()
    np.testing.assert_allclose(c["low"], [0.5, 1.0, 1.5, 2.0])
    np.testing.assert_allclose(c["integral"] - c["difference"], 0.5**3 / 2)
    # relative misses 0.0625 / 0.875 = 7 % (first interval) down to 0.0625 / 7.625 = 0.8 % (last)
    assert np.all(c["agree"]) and not sw.slope_check(rtol=0.05)["agree"][0]
    # a chaotic-looking gradient at v = 2 (1e20): both of its intervals disagree, its neighbours keep their other
    bad = sw.gradient.copy()
    bad[2] = 1e20
    c = rj.SensitivitySweep("x", v, v**3, bad, ok).slope_check()
    np.testing.assert_array_equal(c["agree"], [True, True, False, False])
    np.testing.assert_array_equal(c["point_agrees"], [True, True, False, True, False])
    # a failed member is left out: the interval bridges it, and the member itself is not said to agree
    ok[2] = False
    c = rj.SensitivitySweep("x", v, v**3, bad, ok).slope_check()
    np.testing.assert_allclose(c["low"], [0.5, 1.0, 1.5])
    assert not c["point_agrees"][2]
    with pytest.raises(ValueError, match="rtol"):
        sw.slope_check(rtol=0.0)
    # the figure: the 1e20 gradient is a red cross clipped to an axis scaled by the others, not a flattened plot
    from matplotlib.figure import Figure

    ax = Figure().subplots()
    rj.plot_sensitivity_sweep(rj.SensitivitySweep("x", v, v**3, bad, np.ones(5, bool)), ax=ax)
    ax2 = ax.figure.axes[1]
    assert ax2.get_ylim()[1] < 100
    crosses = [line for line in ax2.get_lines() if line.get_label().startswith("gradient (AD) not borne out")]
    assert len(crosses) == 1 and crosses[0].get_ydata().size == 2  # v = 2 and v = 2.5 (its one interval is bad)


def test_the_text_flags_a_gradient_that_disagrees_with_its_differences():
    s = rj.Sensitivity(params=("zeta", "eta"), at=np.array([0.05, 6.0]), value=np.array(1.0),
                       gradient=np.array([2.0, 1.0]), finite_difference=np.array([2.001, 1.5]),
                       ok=np.array(True), mode="forward", fd_step=1e-4)
    zeta, eta = str(s).splitlines()[2:]
    assert "rel. diff 5.0e-04" in zeta and "DISAGREE" not in zeta  # 5e-4 <= 1e-3
    assert "rel. diff 3.3e-01  DISAGREE (> 0.001: loose solver tolerances" in eta
    # the CLI's own fd_tolerance (0.1 at --quick) is the one its text applies, and the value carries its unit
    value, _, eta = s.text(tolerance=0.5, unit="N").splitlines()[1:]
    assert value == "  value = 1 N" and "DISAGREE" not in eta


def test_timing_parameter_with_exact_kinks_warns():
    # the warning comes before the values are checked: an empty sweep stops right after it, nothing compiles
    with pytest.warns(UserWarning, match="stiffness.width"), pytest.raises(ValueError, match="values"):
        rj.sensitivity_sweep(periodic_gear(), "nu", [])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # smoothed kinks: silent
        with pytest.raises(ValueError, match="values"):
            rj.sensitivity_sweep(rj.set_path(periodic_gear(), "stiffness.width", 0.02), "nu", [])


def test_auto_mode_is_forward_up_to_four_parameters_and_reverse_above():
    from rattlejax._design.sensitivity import FORWARD_MAX_PARAMS, resolve_mode

    assert FORWARD_MAX_PARAMS == 4
    assert [resolve_mode("auto", n) for n in (1, 4, 5, 26)] == ["forward", "forward", "reverse", "reverse"]
    assert resolve_mode("reverse", 1) == "reverse" and resolve_mode("forward", 26) == "forward"
    with pytest.raises(ValueError, match="mode = 'sideways'.*auto"):
        resolve_mode("sideways", 1)


def test_bad_parameter_names_and_modes_fail_before_compiling():
    model = rj.default_driveline()
    with pytest.raises(ValueError, match=r"'clutch\.k3'.*did you mean 'clutch\.k2'"):
        rj.sensitivity(model, "clutch.k3")
    with pytest.raises(ValueError, match="mode"):
        rj.sensitivity(model, "clutch.k1", mode="sideways")
    with pytest.raises(ValueError, match="k_c1"):
        rj.sensitivity_sweep(model, "clutch.k1", [5.0, -1.0])
    with pytest.raises(ValueError, match="bounds"):
        rj.minimise_rattle(model, "clutch.k1", (10.0, 5.0))
    with pytest.raises(ValueError, match="duration"):
        rj.RattleObjective(duration=0)


def test_optimiser_finds_the_grid_minimum_of_the_mean_load():
    """A mean load B0 (a drag) has an interior optimum for Eq. 7 at zeta = 0.05: it first holds the teeth in
    contact (fewer impacts), then the load's own stiffness-parametric forcing grows. L-BFGS-B must land within
    one grid spacing of the grid search's best point and not above it."""
    model = periodic_gear()
    # (below 0.2 there is a second, shallower minimum at the bound: B0 = 0.1 is a local minimum of R)
    grid = np.linspace(0.2, 0.6, 5)
    g = rj.grid_search(model, "mean_force", [grid], objective=DESIGN)
    # refined from the grid's best point, as a design study would (from the model's B0 = 0.1 it took 26 evaluations)
    opt = rj.minimise_rattle(model, "mean_force", (0.2, 0.6), x0=g.x, objective=DESIGN, max_iterations=20)
    assert 0.2 < g.x[0] < 0.6  # interior on the grid
    assert opt.value <= g.value * (1 + 1e-9)
    assert abs(opt.x[0] - g.x[0]) <= grid[1] - grid[0]
    # first-order condition at an interior optimum, in the optimiser's unit-box coordinate
    assert abs(opt.gradient[0]) * 0.4 < 2e-2 * opt.value


def test_ensemble_summary_flags_diverging_member_gradients():
    """Chaotic members: AD gradients of a time average of 1e20 and more (measured for Eq. 7 at zeta = 1e-3)
    beside O(10) central differences must not be reported as agreeing, however wide their interval."""
    fd = np.array([[-7.7], [25.5], [-9.3], [-12.9]])
    chaotic = rj.Sensitivity(("eta",), np.array([16.67]), np.ones(4), np.array([[7e19], [3.8e20], [2.4e22], [-1.2e21]]),
                             fd, np.ones(4, bool), "reverse", 1e-4)
    s = chaotic.ensemble_summary()
    assert s["ill_conditioned"][0] and not s["agree"][0]
    periodic = rj.Sensitivity(("eta",), np.array([16.67]), np.ones(4), fd * (1 + 1e-5), fd, np.ones(4, bool), "reverse", 1e-4)
    s = periodic.ensemble_summary()
    assert not s["ill_conditioned"][0] and s["agree"][0]


def test_solver_settings_reach_the_objective_and_the_loose_form_still_works():
    settings = rj.SolverSettings(rtol=1e-10, atol=1e-9)
    assert rj.RattleObjective(rtol=1e-10).settings == settings == rj.RattleObjective(settings=settings).settings
    assert rj.RattleObjective().settings == rj.SolverSettings(rtol=1e-9, atol=1e-9)  # the objective's default
    assert rj.RattleObjective(settings=settings, rtol=1e-7).rtol == 1e-7  # a loose keyword overrides
    # a step limit of 3 cannot cover one excitation period: the member must report the failure
    tiny = rj.RattleObjective(transient=0.0, duration=0.2)
    sw = rj.sensitivity_sweep(periodic_gear(), "zeta", [0.05], objective=tiny,
                              settings=rj.SolverSettings(max_steps=3))
    assert not sw.ok[0]
