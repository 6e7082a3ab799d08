"""``rj.run_ensemble`` on the driveline engine (Eq. 3, :mod:`rattlejax._ensembles.driveline_statistics`): the
engine is chosen for drivelines, its statistics are the diffrax path's (an independent integrator, tight
tolerances) on a rattling, a double-sided and a non-impacting member, and a member with a NaN parameter is
flagged alone.

Both tests run the engine at the same static configuration (32 members, the same cycles), so it compiles once."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rattlejax as rj
from rattlejax._ensembles.driveline_statistics import DRIVELINE_RESULT_BASE, driveline_member_statistics
from rattlejax._ensembles.ensemble import STAT_NAMES, failure_reasons, member_statistics, plan_ensemble
from rattlejax._solver.driveline_engine import CODE_NONFINITE

# transient 1 and duration 1 excitation periods (12 mesh cycles each) of rj.periodic_rattle_driveline()
TRANSIENT, DURATION = 1, 1
CYCLES = 12
RTOL = 1e-10


def diffrax_statistics(models):
    """``member_statistics`` of the diffrax path at tight tolerances (diffrax's Dopri8, the same tableau as the
    engine's main step but its own adaptive steps, kink handling and interpolation), vmapped over stacked
    members."""
    fn = jax.jit(jax.vmap(lambda m: member_statistics(m, m.rest_state(), CYCLES, 1, CYCLES, 1e-12, 1e-15,
                                                      n_poincare=CYCLES, solver="dopri8")))
    return {k: np.asarray(v) for k, v in fn(models).items()}


def test_run_ensemble_picks_the_driveline_engine_and_matches_diffrax():
    base = rj.periodic_rattle_driveline()
    # two backlash values, each with a Gaussian pitch realisation (sigma 3 um per tooth: 3 % of the backlash)
    kw = dict(grid={"backlash": [1.0e-4, 1.2e-4]}, realisations=1, seed=3, transient=TRANSIENT, duration=DURATION,
              n_poincare=CYCLES, progress=False,
              pitch=rj.PitchSampler("gaussian", 3e-6, 3e-6, int(base.params.z2)))
    plan = plan_ensemble(base, **kw)
    assert plan.engine == "driveline" and plan.engine_reason is None
    ds = rj.run_ensemble(base, rtol=RTOL, **kw)
    assert ds.attrs["engine"] == "driveline"
    assert bool(ds.success.all())
    tight = rj.SolverSettings(method="dopri8", rtol=1e-12, atol=1e-15, engine="diffrax")
    ref = rj.run_ensemble(base, solver=tight, batch_width=2, **kw)
    assert ref.attrs["engine"] == "diffrax"
    ref = {k: ref[k].values for k in ref.data_vars}
    # rattle in the window, still on the way from rest: the teeth of both members leave the drive flank and hit a
    # flank again, most samples are in the gap
    assert np.all(ref["drive_losses"] >= 1) and np.all(ref["drive_impacts"] + ref["back_impacts"] >= 1)
    assert np.all(ref["fraction_gap"] > 0.9)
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


def test_no_impact_member_and_a_nan_member_flagged_alone():
    rattling = rj.periodic_rattle_driveline()
    # a mean drag 4000x the rattling default's (with the engine mean that balances it) holds the flanks together
    loaded = rj.periodic_rattle_driveline(drag_torque=8.0, backlash=0.8e-4)
    ms = [rattling, loaded, rattling]
    stacked = rj.stack_models([ms[i % 3] for i in range(32)])
    poison = jnp.asarray(np.where(np.arange(32) % 3 == 2, np.nan, 1.0))
    stacked = eqx.tree_at(lambda m: m.params.mesh_damping, stacked, stacked.params.mesh_damping * poison)
    out = driveline_member_statistics(stacked, CYCLES, 1, CYCLES, samples_per_cycle=32, n_poincare=CYCLES,
                                      rtol=RTOL)
    bad = np.arange(32) % 3 == 2
    assert np.all(out["result"][bad] == DRIVELINE_RESULT_BASE + CODE_NONFINITE)
    assert np.all(out["result"][~bad] == 0) and not out["finite"][bad].any() and out["finite"][~bad].all()
    ref = diffrax_statistics(rj.stack_models(ms[:2]))
    assert ref["drive_impacts"][1] == 0 and ref["back_impacts"][1] == 0 and ref["fraction_gap"][1] == 0
    for i in (0, 1):
        got = {k: out[k][i::3][: (~bad[i::3]).sum()] for k in STAT_NAMES}
        for k in ("drive_impacts", "back_impacts", "fraction_gap"):
            np.testing.assert_allclose(got[k], ref[k][i], rtol=1e-12, err_msg=f"{i} {k}")
        np.testing.assert_allclose(got["force_rms"], ref["force_rms"][i], rtol=1e-5)
    # the poisoned members' reason reaches an ensemble's failure list
    import xarray as xr

    ds = xr.Dataset({"result": ("m", out["result"]), "success": ("m", out["result"] == 0)})
    assert failure_reasons(ds) == [f"driveline engine: non-finite state ({int(bad.sum())})"]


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
    # an entry point without the driveline engine refuses it by name
    with pytest.raises(ValueError, match="not available here"):
        rj.bifurcation_diagram(base, "backlash", [1e-4], solver=rj.SolverSettings(engine="driveline"))
