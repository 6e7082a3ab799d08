"""``run_ensemble`` on the affine engine (``SolverSettings.engine``) against the diffrax path of the same entry
point, on every regime (no impact, single-sided, double-sided, pitch jumps), against the event-located scipy
reference (``tests/reference.py``), and the per-member failure report.

The two engines compute the statistics from the same samples (32 per mesh cycle): at zeta = 0.05 (periodic, no
error amplification) they agree to the diffrax path's integration error (rtol = atol = 1e-10 here)."""

import warnings

import numpy as np
import pytest

import rattlejax as rj
from rattlejax._ensembles.affine_statistics import AFFINE_RESULT_BASE, affine_member_statistics
from rattlejax._ensembles.ensemble import plan_ensemble
from rattlejax._solver.affine_engine import CODE_OVERFLOW

from horizon import assert_window_split, count_traces
from reference import reference_solution

GEAR = rj.default_gear_pair()
BASE = rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False)
# no mean load: double-sided; mean load 1: single-sided (eta 16.67); mean load 3 keeps the mesh in contact
GRID = {"eta": [1.0, 16.6666], "mean_force": [0.0, 1.0, 3.0]}
KW = dict(grid=GRID, realisations=2, transient=2, duration=12, unit="mesh", n_poincare=6, progress=False)
CONTINUOUS = ("deflection_min", "deflection_max", "deflection_mean", "deflection_rms", "force_min", "force_max",
              "force_mean", "force_rms")
COUNTS = ("drive_losses", "drive_impacts", "back_impacts", "fraction_gap", "fraction_back")


def settings(engine):
    return rj.SolverSettings(engine=engine, rtol=1e-10, atol=1e-10)


@pytest.fixture(scope="module")
def runs():
    out = {}
    for bound in (0.5, 2.0):  # 2.0: pitch jumps that switch the branch at cycle starts
        sampler = rj.PitchSampler("uniform", bound, bound, GEAR.z2)
        with warnings.catch_warnings():  # deviations beyond the eta = 1 gap on purpose: no unit mistake here
            warnings.filterwarnings("ignore", "pitch deviations up to", UserWarning)
            out[bound] = tuple(rj.run_ensemble(BASE, pitch=sampler, solver=settings(e), **KW)
                               for e in ("auto", "diffrax"))
    return out


def regime(ds):
    """Impact class per member from the samples: 0 none, 1 single-sided, 2 double-sided."""
    drive = np.asarray(ds.drive_impacts) > 0
    back = np.asarray(ds.back_impacts) > 0
    return np.where(back, 2, np.where(drive | (np.asarray(ds.fraction_gap) > 0), 1, 0))


def test_auto_picks_the_affine_engine_and_names_it(runs):
    aff, dif = runs[0.5]
    assert aff.attrs["engine"] == "affine" and dif.attrs["engine"] == "diffrax"
    assert '"engine": "auto"' in aff.attrs["solver"]


def test_a_run_of_another_length_reuses_its_program_and_splits_its_window(runs):
    """The horizon and the averaging window are traced (issue 16: a study that changes its transient or duration
    recompiled, ~5 s): two runs of other lengths trace nothing, and a window of twice the duration is the union of
    the fixture's window and the next one."""
    kw = dict(KW, pitch=rj.PitchSampler("uniform", 0.5, 0.5, GEAR.z2), solver=settings("auto"))
    with count_traces() as traces:
        later = rj.run_ensemble(BASE, **dict(kw, transient=KW["transient"] + KW["duration"]))
        both = rj.run_ensemble(BASE, **dict(kw, duration=2 * KW["duration"]))
    assert len(traces) == 0
    assert later.attrs["engine"] == both.attrs["engine"] == "affine"
    assert_window_split(runs[0.5][0], later, both)


@pytest.mark.parametrize("bound", [0.5, 2.0])
def test_affine_statistics_match_the_diffrax_path_on_every_regime(runs, bound):
    aff, dif = runs[bound]
    assert bool(aff.success.all()) and bool(dif.success.all())
    classes = set(regime(dif).ravel().tolist())
    assert classes == {0, 1, 2} if bound == 0.5 else 2 in classes  # every regime is exercised
    # diffrax steps over the kinks without locating them: at rtol = 1e-10 its states are off by up to ~3e-6 on
    # |z| ~ 17 (measured against tests/reference.py, which agrees with the affine engine to 1e-8 there); the
    # tight check is test_affine_samples_match_the_event_located_reference
    for name in CONTINUOUS:
        np.testing.assert_allclose(aff[name].values, dif[name].values, rtol=0, atol=1e-5, err_msg=name)
    for name in COUNTS:  # transitions between the same samples: equal unless a sample sits within 1e-6 of a flank
        np.testing.assert_allclose(aff[name].values, dif[name].values, rtol=1e-12, atol=0, err_msg=name)
    np.testing.assert_allclose(aff.poincare.values, dif.poincare.values, rtol=0, atol=1e-5)


@pytest.mark.parametrize("bound", [0.5, 2.0])
def test_the_engine_counters_cover_every_sampled_transition(runs, bound):
    """Each contact change seen between two samples is a branch change the engine located between them, so the
    run's crossing counter bounds the window's losses and impacts from above; grazing crossings are a part of
    the crossings. The diffrax path has no such counters."""
    aff, dif = runs[bound]
    seen = aff.drive_losses.values + aff.drive_impacts.values + aff.back_impacts.values
    assert seen.max() > 0
    assert np.all(aff.engine_crossings.values >= seen)
    assert np.all((aff.engine_grazing.values >= 0) & (aff.engine_grazing.values <= aff.engine_crossings.values))
    assert aff.engine_crossings.attrs["description"]
    assert "engine_crossings" not in dif and "engine_redone_steps" not in dif


def test_affine_samples_match_the_event_located_reference(runs):
    """The statistics of one double-sided member recomputed from the scipy reference's states at the same
    sample times (an independent integration and an independent evaluation of the definitions)."""
    aff, _ = runs[0.5]
    sampler = rj.PitchSampler("uniform", 0.5, 0.5, GEAR.z2)
    p = sampler.realisation(0, 1, GEAR.z1)
    m = rj.with_pitch(rj.set_path(BASE, "eta", 1.0), p)
    period = float(m.mesh_period)
    first, n, fine = 3, 12 * 32, 16  # transient 2 cycles + the discarded first sampled cycle
    ts = (first + np.arange(n * fine) / (32 * fine)) * period  # 16 reference states per statistics sample
    ys, _ = reference_solution(zeta=0.05, eta=1.0, nu=float(m.nu), z1=m.z1, amplitudes=np.asarray(m.amplitudes),
                               eps=float(m.stiffness.eps_alpha), pinion=np.asarray(p.pinion),
                               wheel=np.asarray(p.wheel), t_end=ts[-1] + period / 32, t_eval=ts)
    cyc = np.floor(ts / period + 1e-9).astype(int)
    e = np.asarray(p.pinion)[cyc % GEAR.z1] - np.asarray(p.wheel)[cyc % GEAR.z2]
    d_all = ys[:, 0] + e
    k = np.array([float(m.stiffness(t, period)) for t in ts])
    f_all = k * np.where(d_all > 0, d_all, np.where(d_all < -1.0, d_all + 1.0, 0.0)) + 0.1 * ys[:, 1]
    d, f = d_all[::fine], f_all[::fine]  # the statistics' samples
    mine = aff.sel(eta=1.0, mean_force=0.0, realisation=1)
    # sums over the samples: the samples' values
    np.testing.assert_allclose([float(mine.force_rms), float(mine.deflection_mean)],
                               [np.sqrt(np.mean(f**2)), np.mean(d)], rtol=0, atol=1e-8)
    # extremes and impacts also between the samples: the dense reference's (the first sample: after a virtual drive
    # contact); the peak within the cubic interpolant's error, never below the samples' own largest value
    assert float(mine.force_max) >= f.max() - 1e-8
    assert float(mine.force_max) == pytest.approx(f_all.max(), rel=0.02)
    drive, back = d_all > 0, d_all < -1.0
    assert int(mine.drive_impacts) == int(np.sum(drive[1:] & ~drive[:-1]))
    assert int(mine.back_impacts) == int(np.sum(back[1:] & ~back[:-1]) + int(back[0]))
    assert int(mine.back_impacts) > 0
    np.testing.assert_allclose(mine.poincare.values, ys[:: 32 * fine][:6], rtol=0, atol=1e-8)


def test_a_member_that_overflows_the_buffer_is_reported_for_that_member_only():
    sampler = rj.PitchSampler("uniform", 0.5, 0.5, GEAR.z2)
    ms = [rj.with_pitch(rj.set_path(BASE, "eta", 1.0), sampler.realisation(0, r, GEAR.z1)) for r in range(16)]
    stacked = rj.stack_models(ms)
    full = affine_member_statistics(stacked, 1, 1, 4, samples_per_cycle=32, capacity=8, max_passes=8)
    tight = affine_member_statistics(stacked, 1, 1, 4, samples_per_cycle=32, capacity=8, max_passes=1)
    flagged = tight["result"] != 0
    assert np.all(full["result"] == 0) and flagged.any() and not flagged.all()
    assert np.all(tight["result"][flagged] & CODE_OVERFLOW == (AFFINE_RESULT_BASE + CODE_OVERFLOW) & CODE_OVERFLOW)
    assert np.all(tight["result"][flagged] >= AFFINE_RESULT_BASE)
    # the members that were not flagged are exact: the same as with room for every member
    np.testing.assert_allclose(tight["force_rms"][~flagged], full["force_rms"][~flagged], rtol=0, atol=1e-12)


def test_engine_choice_is_made_before_compiling():
    smooth = rj.set_path(BASE, "backlash_width", 0.1)
    with pytest.raises(ValueError, match="backlash_width"):
        rj.run_ensemble(smooth, solver=rj.SolverSettings(engine="affine"), progress=False)
    plan = plan_ensemble(smooth, progress=False)
    assert plan.engine == "diffrax" and "backlash_width" in plan.engine_reason
    # a grid value out of the engine's scope decides too
    plan = plan_ensemble(BASE, grid={"backlash_width": [0.0, 0.1]}, progress=False)
    assert plan.engine == "diffrax"
    with pytest.raises(ValueError, match="GearRattle1DOF"):
        plan_ensemble(rj.default_driveline(), solver=rj.SolverSettings(engine="affine"), progress=False)
    assert plan_ensemble(BASE, progress=False).engine == "affine"
    per_pair = rj.GearRattle1DOF(zeta=0.05, eta=BASE.eta, nu=BASE.nu, amplitudes=BASE.amplitudes, z1=BASE.z1,
                                 stiffness=BASE.stiffness, pitch_sharing="per_pair")
    plan = plan_ensemble(per_pair, progress=False)
    assert plan.engine == "diffrax" and "pitch_sharing" in plan.engine_reason
    # settings that only mean something to diffrax keep it
    assert plan_ensemble(BASE, solver=rj.SolverSettings(method="bosh3"), progress=False).engine == "diffrax"
    assert plan_ensemble(BASE, max_steps=1000, progress=False).engine == "diffrax"


def test_bifurcation_diagrams_and_regime_maps_on_the_affine_engine():
    """The diagram's samples against ``rj.solve_affine`` (its own grid and full-horizon tables, validated against
    the scipy reference in test_affine_engine.py); the regime map against the statistics of the scipy reference's
    own samples."""
    m = rj.with_pitch(BASE, rj.PitchSampler("uniform", 0.5, 0.5, GEAR.z2).realisation(0, 0, GEAR.z1))
    diagram = rj.bifurcation_diagram(m, "eta", [1.0, 16.6666], transient_cycles=3, n_samples=4)
    assert diagram.engine == "affine" and diagram.success.all()
    for i, eta in enumerate([1.0, 16.6666]):
        r = rj.solve_affine(rj.set_path(m, "eta", eta), 7, unit="mesh", steps_per_mesh=10, poincare=True)
        np.testing.assert_allclose(diagram.samples[i], np.asarray(r.poincare)[2:6], rtol=0, atol=1e-9)
        np.testing.assert_allclose(diagram.final[i], np.asarray(r.ys), rtol=0, atol=1e-9)
    # the same batch size and cycles as the diagram: one compilation for both
    rm = rj.regime_map(m, "eta", [1.0, 16.6666], "mean_force", [0.0], transient_cycles=3, n_cycles=4)
    assert rm.engine == "affine"
    period = float(m.mesh_period)
    ts = (3 + np.arange(4 * 32 + 1) / 32) * period
    p = m.pitch
    ys, _ = reference_solution(zeta=0.05, eta=1.0, nu=float(m.nu), z1=m.z1, amplitudes=np.asarray(m.amplitudes),
                               eps=float(m.stiffness.eps_alpha), pinion=np.asarray(p.pinion),
                               wheel=np.asarray(p.wheel), t_end=ts[-1], t_eval=ts)
    cyc = np.floor(ts / period + 1e-9).astype(int)
    d = ys[:, 0] + np.asarray(p.pinion)[cyc % GEAR.z1] - np.asarray(p.wheel)[cyc % GEAR.z2]
    k = np.array([float(m.stiffness(t, period)) for t in ts])
    f = k * np.where(d > 0, d, np.where(d < -1.0, d + 1.0, 0.0)) + 0.1 * ys[:, 1]
    stats = rj.impact_statistics(ts, d, ys[:, 1], 1.0)
    assert int(rm.impact_class[0, 0]) == int(stats.impact_class) == 2
    np.testing.assert_allclose(rm.rms_force[0, 0], np.sqrt(np.mean((f - f.mean()) ** 2)), rtol=0, atol=1e-8)
    np.testing.assert_allclose(rm.impact_rate[0, 0], stats.impact_rate, rtol=1e-12)


def test_a_run_that_starts_one_hunting_period_later_is_the_same_run():
    """The periodic tables and the pitch index of a later start (continuation diagrams start where the previous
    value ended): the forcing repeats after 12 mesh cycles and the tooth pairs after lcm(z1, z2) cycles, so a start
    one common period later must give the states of a start at cycle 0, and a start at cycle 12 different ones."""
    import math

    from rattlejax._solver.affine_samples import affine_sample_cycles

    hunting = math.lcm(12, GEAR.z1, GEAR.z2)
    m = rj.with_pitch(rj.set_path(BASE, "eta", 1.0), rj.PitchSampler("uniform", 0.5, 0.5, GEAR.z2).realisation(0, 0, GEAR.z1))
    batch = rj.stack_models([m, rj.set_path(m, "eta", 16.6666)])  # the diagram's shapes: no new compilation
    ref = affine_sample_cycles(batch, np.zeros(2), 0, 3, 4, samples_per_cycle=32)["ys"]
    later = affine_sample_cycles(batch, np.zeros(2), hunting, 3, 4, samples_per_cycle=32)["ys"]
    other = affine_sample_cycles(batch, np.zeros(2), 12, 3, 4, samples_per_cycle=32)["ys"]
    np.testing.assert_allclose(later, ref, rtol=0, atol=1e-11)
    assert np.max(np.abs(other - ref)) > 1e-3
