"""``rj.run_ensemble`` on the driveline engine (Eq. 3, :mod:`rattlejax._ensembles.driveline_statistics`): the
engine is chosen for drivelines; its statistics are the diffrax path's (an independent integrator, Dopri8 at
rtol 1e-12) on rattling members with pitch deviations and on members whose teeth never separate; a member with a
NaN parameter is flagged alone and leaves the others' results bit for bit as they were.

Every engine run has the same static configuration (one chunk of 32 members, the same cycles, pitch deviations)
and every diffrax reference too, so each compiles once."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rattlejax as rj
from rattlejax._ensembles.driveline_statistics import DRIVELINE_RESULT_BASE, driveline_member_statistics
from rattlejax._ensembles.ensemble import STAT_NAMES, _stacked_members, failure_reasons, plan_ensemble
from rattlejax._solver.driveline_engine import CODE_NONFINITE

from horizon import assert_window_split, count_traces

# transient 1 and duration 1 excitation periods (12 mesh cycles each) of rj.periodic_rattle_driveline()
TRANSIENT, DURATION = 1, 1
CYCLES = 12
RTOL = 1e-10
TIGHT = rj.SolverSettings(method="dopri8", rtol=1e-12, atol=1e-15, engine="diffrax")


def settings(base, sigma=3e-6):
    """Two backlash values, each with a Gaussian pitch realisation (``sigma`` per tooth; 3 um: 3 % of the
    backlash)."""
    return dict(grid={"backlash": [1.0e-4, 1.2e-4]}, realisations=1, seed=3, transient=TRANSIENT, duration=DURATION,
                n_poincare=CYCLES, progress=False, pitch=rj.PitchSampler("gaussian", sigma, sigma, int(base.params.z2)))


@pytest.fixture(scope="module")
def runs():
    """``{name: (base, engine dataset, reference dataset)}`` for the rattling default and a loaded variant (a mean
    drag 4000x the default's, with the engine mean that balances it, and pitch deviations of 10 nm, below the
    teeth's static compression: the flanks stay together; 3 um jumps of the transmission error would separate
    them at every cycle start)."""
    out = {}
    for name, base, sigma in (("rattling", rj.periodic_rattle_driveline(), 3e-6),
                              ("loaded", rj.periodic_rattle_driveline(drag_torque=8.0, backlash=0.8e-4), 1e-8)):
        kw = settings(base, sigma)
        ds = rj.run_ensemble(base, rtol=RTOL, **kw)
        ref = rj.run_ensemble(base, solver=TIGHT, batch_width=2, **kw)
        out[name] = (base, ds, ref)
    return out


def compare(ds, ref):
    ref = {k: ref[k].values for k in ref.data_vars}
    for k in ("drive_impacts", "back_impacts", "drive_losses", "fraction_gap", "fraction_back"):
        np.testing.assert_allclose(ds[k].values, ref[k], rtol=1e-12, err_msg=k)  # counts: the same samples
    for k in ("deflection_mean", "deflection_rms", "force_rms", "force_mean"):
        np.testing.assert_allclose(ds[k].values, ref[k], rtol=1e-5, err_msg=k)
    for k in ("deflection_min", "deflection_max", "force_min", "force_max"):
        scale = np.abs(ref[k.split("_")[0] + "_min"]) + np.abs(ref[k.split("_")[0] + "_max"])
        np.testing.assert_allclose(ds[k].values, ref[k], rtol=0, atol=1e-4 * scale.max(), err_msg=k)
    p = ds.poincare.values  # (..., n_poincare, 6)
    scale = np.abs(ref["poincare"]).max(axis=tuple(range(ref["poincare"].ndim - 1)))
    np.testing.assert_allclose(p / scale, ref["poincare"] / scale, rtol=0, atol=1e-6)


def test_run_ensemble_picks_the_driveline_engine_and_matches_diffrax(runs):
    base, ds, ref = runs["rattling"]
    plan = plan_ensemble(base, **settings(base))
    assert plan.engine == "driveline" and plan.engine_reason is None
    assert ds.attrs["engine"] == "driveline" and ref.attrs["engine"] == "diffrax"
    assert bool(ds.success.all())
    # SI units on every statistic, whichever engine ran it
    for d in (ds, ref):
        assert d.force_rms.attrs["units"] == "N" and d.deflection_min.attrs["units"] == "m"
        assert d.drive_impacts.attrs["units"] == "1" and "impacts" in d.drive_impacts.attrs["long_name"]
    # rattle in the window, still on the way from rest: the teeth of both members leave the drive flank and hit a
    # flank again, most samples are in the gap
    assert np.all(ref.drive_losses.values >= 1) and np.all(ref.drive_impacts.values + ref.back_impacts.values >= 1)
    assert np.all(ref.fraction_gap.values > 0.9)
    compare(ds, ref)


def test_a_run_of_another_length_reuses_its_program_and_splits_its_window(runs):
    """The horizon and the averaging window are traced (issue 16): two runs of other lengths trace nothing, and a
    window of twice the duration is the union of the fixture's window and the next one (the same grid steps)."""
    base, ds, _ = runs["rattling"]
    kw = settings(base)
    with count_traces() as traces:
        later = rj.run_ensemble(base, rtol=RTOL, **dict(kw, transient=TRANSIENT + DURATION))
        both = rj.run_ensemble(base, rtol=RTOL, **dict(kw, duration=2 * DURATION))
    assert len(traces) == 0
    assert later.attrs["engine"] == both.attrs["engine"] == "driveline"
    assert_window_split(ds, later, both)


def test_the_engine_counters_cover_every_sampled_transition(runs):
    """Each contact change seen between two samples is a change of the smooth piece inside a grid step between
    them, which the engine redoes: the run's redone-step counter bounds the window's losses and impacts from
    above (the clutch's stage and friction changes add to it); grazed steps are a part of the redone ones."""
    _, ds, ref = runs["rattling"]
    seen = ds.drive_losses.values + ds.drive_impacts.values + ds.back_impacts.values
    assert seen.min() > 0
    assert np.all(ds.engine_redone_steps.values >= seen)
    assert np.all((ds.engine_grazed_steps.values >= 0)
                  & (ds.engine_grazed_steps.values <= ds.engine_redone_steps.values))
    assert "engine_redone_steps" not in ref


def test_members_whose_teeth_stay_in_contact_match_diffrax(runs):
    _, ds, ref = runs["loaded"]
    assert ds.attrs["engine"] == "driveline" and bool(ds.success.all())
    # no impact: the teeth never leave the drive flank
    assert np.all(ref.drive_losses.values == 0) and np.all(ref.back_impacts.values == 0)
    assert np.all(ref.fraction_gap.values == 0)
    compare(ds, ref)


def test_a_nan_member_is_flagged_alone_and_the_others_are_untouched(runs):
    base, ds, _ = runs["rattling"]
    plan = plan_ensemble(base, rtol=RTOL, **settings(base))
    members = _stacked_members(plan, 0, 2)  # the run's two members, as run_ensemble built them
    width = plan.chunk_size  # one chunk, as run_ensemble pads it (8: one vector of members)
    assert width == 8
    idx = jnp.asarray(np.arange(width) % 2)
    stacked = jax.tree_util.tree_map(lambda a: a[idx] if eqx.is_array(a) else a, members)
    bad = np.arange(width) % 3 == 2
    stacked = eqx.tree_at(lambda m: m.params.mesh_damping, stacked,
                          stacked.params.mesh_damping * jnp.asarray(np.where(bad, np.nan, 1.0)))
    out = driveline_member_statistics(stacked, CYCLES, 1, CYCLES, samples_per_cycle=32, n_poincare=CYCLES,
                                      rtol=RTOL)
    assert np.all(out["result"][bad] == DRIVELINE_RESULT_BASE + CODE_NONFINITE)
    assert np.all(out["result"][~bad] == 0) and not out["finite"][bad].any() and out["finite"][~bad].all()
    alone = {k: ds[k].values.reshape(-1) for k in STAT_NAMES}
    for i in np.flatnonzero(~bad):
        for k in STAT_NAMES:
            assert out[k][i] == alone[k][i % 2], (i, k)
    # the poisoned members' reason reaches an ensemble's failure list
    import xarray as xr

    flagged = xr.Dataset({"result": ("m", out["result"]), "success": ("m", out["result"] == 0)})
    assert failure_reasons(flagged) == [f"driveline engine: non-finite state ({int(bad.sum())})"]


def test_engine_choice_for_drivelines_is_made_before_compiling():
    base = rj.periodic_rattle_driveline()
    # the time-only terms are shared by the engine's members: a grid over the engine speed keeps diffrax
    plan = plan_ensemble(base, grid={"engine.speed": [2 * np.pi * 14, 2 * np.pi * 15]}, progress=False)
    assert plan.engine == "diffrax" and "time-only" in plan.engine_reason
    with pytest.raises(ValueError, match="time-only"):
        plan_ensemble(base, grid={"engine.speed": [2 * np.pi * 14, 2 * np.pi * 15]}, progress=False,
                      solver=rj.SolverSettings(engine="driveline"))
    with pytest.raises(ValueError, match="Driveline3DOF"):
        plan_ensemble(rj.GearRattle1DOF.paper_fig4(), solver=rj.SolverSettings(engine="driveline"), progress=False)
    assert plan_ensemble(base, solver=rj.SolverSettings(method="kvaerno5"), progress=False).engine == "diffrax"
    # the driveline engine named for a single-DOF model is refused by name
    with pytest.raises(ValueError, match="does not apply.*Driveline3DOF"):
        rj.lyapunov_map(rj.GearRattle1DOF.paper_fig4(), eta=[16.6666], zeta=[1e-3], duration=1,
                        solver=rj.SolverSettings(engine="driveline"))


def test_bifurcation_diagram_on_the_driveline_engine_matches_diffrax():
    """Poincare samples of two backlash values on the driveline engine against diffrax Dopri8 at rtol 1e-12."""
    base = rj.periodic_rattle_driveline()
    kw = dict(transient_cycles=CYCLES, n_samples=CYCLES)
    values = [1.0e-4, 1.2e-4]
    bd = rj.bifurcation_diagram(base, "backlash", values, rtol=RTOL, **kw)
    assert bd.engine == "driveline" and bool(bd.success.all())
    ref = rj.bifurcation_diagram(base, "backlash", values, solver=TIGHT, **kw)
    assert ref.engine == "diffrax"
    scale = np.abs(ref.samples).max(axis=(0, 1))
    np.testing.assert_allclose(bd.samples / scale, ref.samples / scale, rtol=0, atol=1e-6)
    np.testing.assert_allclose(bd.final / scale, ref.final / scale, rtol=0, atol=1e-6)


def test_regime_map_on_the_driveline_engine_matches_diffrax():
    """Impact class, period, RMS dynamic force and impact rates over backlash x clutch hysteresis against diffrax
    Dopri8 at rtol 1e-12 (the same samples: 32 per mesh cycle, the end included)."""
    base = rj.periodic_rattle_driveline()
    args = (base, "backlash", [1.0e-4, 1.2e-4], "clutch.hysteresis", [0.15])
    kw = dict(transient_cycles=CYCLES, n_cycles=CYCLES)
    rm = rj.regime_map(*args, rtol=RTOL, **kw)
    ref = rj.regime_map(*args, solver=TIGHT, **kw)
    assert rm.engine == "driveline" and ref.engine == "diffrax" and bool(rm.success.all())
    assert np.all(ref.impact_class >= 1)  # the teeth hit a flank in the window
    np.testing.assert_array_equal(rm.impact_class, ref.impact_class)
    np.testing.assert_array_equal(rm.period, ref.period)
    np.testing.assert_allclose(rm.impact_rate, ref.impact_rate, rtol=1e-12)
    np.testing.assert_allclose(rm.back_impact_rate, ref.back_impact_rate, rtol=1e-12)
    np.testing.assert_allclose(rm.rms_force, ref.rms_force, rtol=1e-5)


def test_force_mean_and_rms_are_time_averages_that_resolve_the_impacts():
    """An ensemble's ``force_mean`` and ``force_rms`` of a driveline are the time averages over its window: the
    alternating RMS ``sqrt(force_rms^2 - force_mean^2)`` equals ``rj.RattleObjective``'s (a time integral of the
    same trajectory, integrated by diffrax with the state, one member at a time, an independent code path) and the
    mean force equals the wheel drag it balances. The 32 samples per mesh cycle alias the drive-flank impacts (each
    shorter than a sample spacing): over periods 20-24 their RMS read 0.70 N for 2.01 N (0.09 N m s/rad) and 1.86 N for
    2.51 N (0.11)."""
    base = rj.periodic_rattle_driveline()
    values = [0.09, 0.11]
    ds = rj.run_ensemble(base, grid={"clutch.c1": values}, transient=6, duration=2, rtol=RTOL, progress=False)
    assert ds.attrs["engine"] == "driveline" and ds.attrs["force_average"] == "time"
    assert "time average" in ds.force_rms.attrs["long_name"]
    assert np.all(ds["drive_impacts"].values >= 4) and np.all(ds["back_impacts"].values >= 2)  # it rattles
    objective = rj.RattleObjective(transient=6, duration=2, rtol=1e-10, atol=1e-13)
    expected = rj.sensitivity_sweep(base, "clutch.c1", values, objective=objective).intensity
    rms, mean = ds["force_rms"].values, ds["force_mean"].values
    # (to 1e-4: the transient's two integrations part by 2e-5 after 6 periods; after 20, within 1e-8)
    np.testing.assert_allclose(np.sqrt(rms**2 - mean**2), expected, rtol=1e-4)
    p = base.params
    np.testing.assert_allclose(mean, float(p.drag_torque) / float(p.base_radius4), rtol=0.05)
