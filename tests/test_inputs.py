"""Every input checked before compute (one stderr line naming key, value and allowed range; exit code 2; nothing
written), the solver a study names is the solver that runs, failed runs exit 3 with their metrics null, units and
keys per model type, and datasets for every study command."""

import json
import math
import os
import re

import numpy as np
import pytest
import xarray as xr

import rattlejax as rj
from rattlejax._cli.cli import main
from rattlejax._cli.study import build_sampler, load

# a tiny sweep (one eta, one realisation, short spans): seconds, not minutes
TINY = ["--set", "sweep.grid={eta=[6.0]}", "--set", "sweep.realisations=2", "--set", "sweep.chunk_size=1",
        "--set", "sweep.batch_width=1",
        "--set", "time.transient=0.5", "--set", "time.duration=1", "--no-progress"]


def _strict_json(path):
    def refuse(name):
        raise ValueError(f"not JSON: {name}")

    return json.loads(path.read_text(), parse_constant=refuse)


def _config_error(argv, capsys, *needles):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    for needle in needles:
        assert needle in err, err
    return err


BAD = [
    ("simulate", "time.duration=inf", ("time.duration = inf", "allowed")),
    ("simulate", "time.duration=nan", ("time.duration = nan", "allowed")),
    # a number too large for a float reads as inf: refused as not finite, not as out of its bounds
    ("simulate", "parameters.zeta=1e400", ("parameters.zeta = inf", "allowed zeta >= 0, finite")),
    ("simulate", "time.duration=1e7", ("time.duration = 10000000.0", "<= 100000")),
    ("simulate", "time.duration=0", ("time.duration = 0", "> 0")),
    ("simulate", "time.samples_per_period=0", ("time.samples_per_period = 0", ">= 2")),
    ("sweep", "solver.rtol=-1", ("solver.rtol = -1", "> 0")),
    ("sweep", "solver.max_steps=0", ("solver.max_steps = 0", ">= 1")),
    ("sweep", "solver.name=rk4", ("solver.name = 'rk4'", "tsit5")),
    ("sweep", "sweep.grid.eta={start=1.0, stop=2.0, num=3, lgo=true}", ("sweep.grid.eta", "unknown key lgo",)),
    ("sweep", "sweep.grid.eta={start=1.0, stop=2.0, num=0}", ("sweep.grid.eta.num = 0", "1 <= sweep.grid.eta.num")),
    ("sweep", "sweep.grid.eta=[4.0, 8.0, 4.0]", ("sweep.grid.eta", "repeats 4", "distinct")),
    ("sweep", "sweep.grid.eta=[-4.0, 8.0]", ("sweep.grid.eta: eta = -4.0 x_st is out of range", "eta > 0")),
    ("sweep", "sweep.grid.etaa=[4.0]", ("sweep.grid.etaa = 'etaa'", "did you mean 'eta'")),
    ("sweep", "sweep.grid.zeta={start=1e-3, stop=1e-2, num=1, log=true}",
     ("sweep.grid.zeta", "has one value between two ends", "num >= 2")),
    ("sweep", "sweep.n_poincare=-1", ("sweep.n_poincare = -1", ">= 0")),
    ("sweep", "parameters.eta=5.0", ("sweep.grid.eta and parameters.eta both set 'eta'", "remove one")),
    ("sweep", "sweep.memory_budget_mb=nan", ("sweep.memory_budget_mb = nan", "> 0")),
    # metres per model length unit (x_st ~ 6e-6 m): 6 (for 6 um) would draw pitch errors 1e6 times too small
    ("sweep", "pitch.length_unit=6", ("pitch.length_unit = 6", "<= 0.001")),
    ("sweep", "pitch.seed=9223372036854775808", ("pitch.seed = 9223372036854775808", "<= 9223372036854775807")),
    ("sweep", "sweep.realisations=10000000", ("needs about", "GiB")),
    # the study has [pitch] (kind = uniform): zero realisations would drop it silently (run_ensemble refuses too)
    ("sweep", "sweep.realisations=0", ("sweep.realisations = 0", "[pitch] has kind = 'uniform'", "pitch.kind")),
    ("sensitivity", "sensitivity.design_bounds=[]", ("sensitivity.design_bounds = []", "[low, high]")),
    ("sensitivity", "sensitivity.sweep_values=[-1.0, 2.0]", ("sensitivity.sweep_values: ", "= -1.0", "out of range")),
    ("simulate", "output.figures=false", ("output.figures", "allowed: folder, format")),
    ("simulate", "pitch.kind=uniform", ("[pitch] is not used by the simulate command",)),
    ("montecarlo", "time.samples_per_period=64", ("time.samples_per_period is not used by the montecarlo",)),
    ("bifurcation", "bifurcation.values=[2.0, -1.0]", ("bifurcation.values: eta = -1.0", "out of range")),
    ("bifurcation", "bifurcation.param=etaa", ("bifurcation.param = 'etaa'", "did you mean 'eta'")),
    # the study sets parameters.zeta = 0.01: sweeping zeta would replace it without a word
    ("bifurcation", "bifurcation.param=zeta", ("bifurcation.param = 'zeta' and parameters.zeta both set 'zeta'",)),
    ("lyapunov", "lyapunov.k=3", ("lyapunov.k = 3", "<= 2")),
    ("lyapunov", "lyapunov.store=chunks", ("lyapunov.store is used with lyapunov.grid",)),
    ("montecarlo", 'montecarlo.store=""', ("montecarlo.store = '' is out of range", "a folder name")),
    # the store must lie under --out: "." is --out itself (and its --quick twin NAME-quick a sibling of --out)
    ("montecarlo", 'montecarlo.store="."', ("montecarlo.store = '.' is out of range", "not --out itself")),
    ("sweep", 'sweep.store="../elsewhere"', ("sweep.store = '../elsewhere' is out of range", "outside it")),
    ("sensitivity", "sensitivity.fd_tolerance=0", ("sensitivity.fd_tolerance = 0", "allowed")),
    ("reproduce", "parameters.zeta=0.1", ("reproduce takes no study file and no --set",)),
    # a table, list or quoted string that TOML refuses is reported as such, not later as a string of the wrong type
    ("sweep", "sweep.grid={eta=[1.0], eta=[2.0]}", ("--set 'sweep.grid={eta=[1.0], eta=[2.0]}'", "not valid TOML",
                                                    "a key given twice")),
    ("sweep", "sweep.grid={eta=[1.0,}", ("the value '{eta=[1.0,}' is not valid TOML",)),
    ("simulate", 'solver.name="tsit5', ("the value '\"tsit5' is not valid TOML", "Unterminated string")),
    ("simulate", "parameters.zeta=0.0x", ("parameters.zeta = '0.0x' must be a number",)),
    ("montecarlo", "model.type=driveline3dof", None),  # valid (see the units test), not run here
]


@pytest.mark.parametrize("command, override, needles", [b for b in BAD if b[2] is not None])
def test_bad_input_is_one_line_exit_2_and_nothing_written(command, override, needles, tmp_path, capsys):
    out = tmp_path / "out"
    quick = ["--quick"] if "realisations" not in override else []  # --quick would cap the realisations
    _config_error([command, *quick, "--out", str(out), "--set", override], capsys, *needles)
    assert not out.exists()


def test_an_engine_speed_that_looks_like_rpm_gets_a_note(capsys):
    from rattlejax._cli.cli import _note_engine_speed

    _note_engine_speed({"parameters": {"engine.speed": 800.0}})
    assert capsys.readouterr().err == ("rattlejax: parameters.engine.speed = 800 rad/s = 7639 rpm (the unit is rad/s: "
                                       "800 rpm would be 83.78 rad/s)\n")
    _note_engine_speed({"parameters": {"engine.speed": 94.25}})  # the default's 900 rpm idle: no note
    _note_engine_speed({"parameters": {"zeta": 0.01}})
    assert capsys.readouterr().err == ""


def test_reproduce_help_offers_only_what_reproduce_takes(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "--help"])
    text = capsys.readouterr().out
    assert exc.value.code == 0 and "--no-progress" in text and "--quick" in text
    usage, options = text.split("\n\n")[0], text.split("options:")[1]
    assert "--set" not in usage + options and "study" not in usage and "Default study" not in text


def test_out_that_is_a_file_or_lies_under_one_is_refused(tmp_path, capsys):
    f = tmp_path / "a_file"
    f.write_text("keep me")
    _config_error(["simulate", "--quick", "--out", str(f)], capsys, "--out", "is an existing file")
    _config_error(["simulate", "--quick", "--out", str(f / "sub")], capsys, "--out", "lies under the file")
    assert f.read_text() == "keep me"


def test_quick_into_the_folder_of_a_full_run_is_refused(tmp_path, capsys):
    out = tmp_path / "full"
    out.mkdir()
    full = json.dumps({"command": "sweep", "quick": False, "metrics": [1.0]})
    (out / "summary.json").write_text(full)
    _config_error(["sweep", "--quick", "--out", str(out)], capsys, "--out", "quick = false", "another --out")
    assert (out / "summary.json").read_text() == full and sorted(p.name for p in out.iterdir()) == ["summary.json"]
    (out / "summary.json").write_text(json.dumps({"quick": True}))  # a quick run's folder is a quick run's to reuse
    from rattlejax._cli.cli import _refuse_to_replace_a_full_run

    _refuse_to_replace_a_full_run(out)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_store_is_refused_before_compute(tmp_path, capsys):
    out = tmp_path / "out"
    (out / "chunks").mkdir(parents=True)
    os.chmod(out / "chunks", 0o500)
    try:
        _config_error(["sweep", "--out", str(out)] + TINY, capsys, "store", "not writable")
    finally:
        os.chmod(out / "chunks", 0o700)


def test_units_and_keys_per_model_type(tmp_path, capsys):
    data, model, _ = load(None, "iso_montecarlo", ["model.type=driveline3dof"])
    sampler = build_sampler(data, model)
    # SI: ISO class 6 sigma ~ 3 um on the line of action, far below the 0.1 mm backlash
    assert 1e-7 < sampler.pinion < 1e-5 and 1e-7 < sampler.wheel < 1e-5
    assert float(model.params.backlash) > 10 * sampler.pinion
    data, model, _ = load(None, "iso_montecarlo")
    x_st = rj.DEFAULT_NOMINAL_LOAD / 1e8
    gear = build_sampler(data, model)
    assert gear.pinion == pytest.approx(sampler.pinion / x_st, rel=1e-12)  # the same metres, in x_st
    _config_error(["montecarlo", "--out", str(tmp_path / "o"), "--set", "model.type=driveline3dof",
                   "--set", "pitch.length_unit=6e-6"], capsys, "pitch.length_unit = 6e-06", "SI")
    _config_error(["simulate", "--out", str(tmp_path / "o"), "--set", "model.type=driveline3dof",
                   "--set", "model.seed=3"], capsys, "model.seed = 3", "gear1dof")
    assert not (tmp_path / "o").exists()


def test_quick_says_which_time_span_it_replaced(capsys):
    from rattlejax._cli.cli import _note_quick_spans

    _note_quick_spans(["time.duration=30", "time.transient = 1.5"], {"time": {"duration": 30.0, "transient": 1.5}})
    assert capsys.readouterr().err == ("rattlejax: --quick: time.duration = 30 runs as 2 (the quick span; drop --quick "
                                       "for the span you set)\n")
    # the study's own spans (not set on the command line) are cut without a word: --quick says it runs short
    _note_quick_spans(["parameters.zeta=0.01"], {"time": {"duration": 30.0}})
    assert capsys.readouterr().err == ""
    # TOML's quoted key names the same span (as --set applies it): the note must not go silent
    from rattlejax._cli.study import apply_overrides

    items = ['time."duration"=30']
    data = apply_overrides({"time": {}}, items)
    assert data == {"time": {"duration": 30}}
    _note_quick_spans(items, data)
    assert "time.duration = 30 runs as 2" in capsys.readouterr().err


@pytest.mark.parametrize("kwargs, needle", [
    (dict(transient=3, periods=3), "periods = 3.0 excitation periods is out of range: allowed periods >= 4"),
    (dict(periods=12, shown=4), "allowed shown > 0 and shown <= 2"),
    (dict(transient=-1), "allowed transient >= 0"),
])
def test_driveline_rattle_figure_refuses_a_window_that_does_not_fit(kwargs, needle, monkeypatch):
    import rattlejax._analysis.reproduce as reproduce

    monkeypatch.setattr(reproduce, "solve", lambda *a, **k: pytest.fail("solved before the check"))
    with pytest.raises(ValueError, match=re.escape(needle)):
        rj.driveline_rattle_figure(**kwargs)


class _Traced(Exception):
    pass


@pytest.mark.parametrize("command, extra", [
    ("sweep", TINY), ("montecarlo", ["--quick", "--no-progress"]),
    ("bifurcation", ["--quick", "--set", "bifurcation.values=[6.0]"]),
    ("lyapunov", ["--quick"]),
])
def test_kvaerno5_and_max_steps_of_a_study_reach_the_diffrax_solve(command, extra, tmp_path, monkeypatch):
    """The solver object diffrax is built from, and its step limit, as the study names them: caught while the
    first solve is traced (before XLA compiles it, so this takes a second, not the 40 s of compiling Kvaerno5)."""
    import diffrax

    seen = {}

    def spy(*args, **kwargs):
        seen["solver"], seen["max_steps"] = type(args[1]).__name__, kwargs.get("max_steps")
        raise _Traced

    monkeypatch.setattr(diffrax, "diffeqsolve", spy)
    with pytest.raises(_Traced):
        main([command, "--out", str(tmp_path / "o"), "--set", "solver.name=kvaerno5",
              "--set", "solver.max_steps=12345"] + extra)
    assert seen == {"solver": "Kvaerno5", "max_steps": 12345}


def test_solver_settings_validate_and_replace():
    with pytest.raises(ValueError, match="solver = 'rk4'"):
        rj.SolverSettings("rk4")
    with pytest.raises(ValueError, match="max_steps = 0"):
        rj.SolverSettings(max_steps=0)
    assert rj.SolverSettings().replace(rtol=1e-6) == rj.SolverSettings(rtol=1e-6)
    assert rj.SolverSettings().asdict() == {"method": "tsit5", "rtol": 1e-8, "atol": 1e-8, "max_steps": 1_000_000,
                                            "engine": "auto"}


def test_a_failed_self_check_exits_3_with_its_reason(tmp_path, capsys, monkeypatch):
    """A summary with ok = false (sensitivity: the gradient disagrees with its central differences beyond
    fd_tolerance) is a failed run: one stderr line with the reason, exit code 3."""
    from rattlejax._cli import commands

    def disagreeing(data, model, label, out, quick=False, progress=True):
        return {"command": "sensitivity", "ok": False, "files": [],
                "check": "the gradient disagrees with the central differences: relative error 0.048 > "
                         "sensitivity.fd_tolerance = 1e-06"}

    monkeypatch.setitem(commands.COMMANDS, "sensitivity", (disagreeing, "clutch_sensitivity"))
    assert main(["sensitivity", "--out", str(tmp_path / "s")]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the check failed: the gradient disagrees" in err[0] and "exit code 3" in err[0]


def test_a_library_warning_reads_as_the_tool_s_not_as_a_source_line(tmp_path, monkeypatch):
    import warnings

    from rattlejax._cli import commands

    seen = []

    def command(data, model, label, out, quick=False, progress=True):
        # what Python prints for a warning raised while the command runs (pytest records warnings instead)
        seen.append(warnings.formatwarning("pitch deviations up to 9 exceed the backlash gap 2", UserWarning,
                                           "/site-packages/rattlejax/_ensembles/ensemble.py", 447))
        return {"command": "sensitivity", "ok": True, "files": []}

    monkeypatch.setitem(commands.COMMANDS, "sensitivity", (command, "clutch_sensitivity"))
    before = warnings.formatwarning
    assert main(["sensitivity", "--out", str(tmp_path / "s")]) == 0
    assert seen == ["rattlejax: warning: pitch deviations up to 9 exceed the backlash gap 2\n"]
    assert warnings.formatwarning is before  # main leaves Python's format as it found it
    assert rj.wilson_ci(256, 256)[2] == 1.0 and rj.wilson_ci(0, 10)[1] == 0.0  # exact at p = 1 and p = 0


def test_failed_solve_exits_3_with_one_line_and_null_metrics(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "--quick", "--out", str(out), "--set", "solver.max_steps=100"]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "1 of 1 members failed" in err[0] and "exit code 3" in err[0]
    summary = _strict_json(out / "summary.json")
    assert summary["success"] is False and summary["metrics"] is None
    assert summary["failures"]["failed"] == 1 and summary["failures"]["reasons"]


def test_failed_members_of_a_sweep_exit_3_and_summary_is_valid_json(tmp_path, capsys, monkeypatch):
    import rattlejax._ensembles.ensemble as ensemble

    def every_member_fails(plan, run, place, tol, c):  # what a step limit does (test_ensemble: the real one)
        lo, hi = plan.chunk_range(c)
        out = {k: np.full(hi - lo, np.nan) for k in rj.STAT_NAMES}
        out.update(result=np.full(hi - lo, 5), finite=np.zeros(hi - lo, bool))
        out.update({k: np.zeros(hi - lo, np.int64) for k in ensemble.ENGINE_COUNTERS.get(plan.engine, {})})
        return out

    monkeypatch.setattr(ensemble, "_compute_chunk", every_member_fails)
    out = tmp_path / "sw"
    assert main(["sweep", "--out", str(out)] + TINY) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "2 of 2 members failed" in err[0] and "exit code 3" in err[0]
    summary = _strict_json(out / "summary.json")  # was NaN (invalid JSON) in force_rms_range
    assert summary["failed_members"] == 2 and summary["force_rms_range"] is None
    assert summary["failures"]["reasons"] and (out / "results.nc").exists()


def test_a_value_error_after_the_checks_is_not_a_configuration_error(tmp_path, capsys, monkeypatch):
    import rattlejax._ensembles.ensemble as ensemble

    def broken(*args, **kwargs):
        raise ValueError("something inside the run")

    monkeypatch.setattr(ensemble, "_compute_chunk", broken)
    rc = main(["sweep", "--out", str(tmp_path / "sw")] + TINY)
    err = capsys.readouterr().err.strip()
    assert rc == 1 and "run failed" in err and "something inside the run" in err and len(err.splitlines()) == 1


def test_continuation_dataset_keeps_both_sweeps(tmp_path):
    out = tmp_path / "bif"
    assert main(["bifurcation", "--out", str(out), "--set", "bifurcation.mode=continuation",
                 "--set", "bifurcation.values=[8.0, 12.0, 16.0]", "--set", "bifurcation.transient_cycles=6",
                 "--set", "bifurcation.samples=4"]) == 0
    ds = xr.open_dataset(out / "results.nc", engine="scipy")
    assert list(ds.direction.values) == ["up", "down"] and ds.poincare.shape[:2] == (2, 3)
    np.testing.assert_array_equal(ds.eta.values, [8.0, 12.0, 16.0])
    # the two sweeps start from different states, so they differ (the down sweep starts where the up one ended)
    assert not np.array_equal(ds.poincare.sel(direction="up").values, ds.poincare.sel(direction="down").values)
    summary = _strict_json(out / "summary.json")
    assert summary["values_down"] == [16.0, 12.0, 8.0] and math.isfinite(summary["wall_s"])


@pytest.mark.parametrize("call, needle", [
    (lambda: rj.run_ensemble(_EQ7, duration="10", progress=False), "duration = '10' must be a real number"),
    (lambda: rj.run_ensemble(_EQ7, duration=1e9, progress=False), "transient + duration = 10 + 1e+09"),
    (lambda: rj.run_ensemble(_EQ7, grid={"eta": ["a", "b"]}, progress=False), "grid eta = ['a', 'b']"),
    (lambda: rj.PitchSampler("uniform", "0.5", 0.6, z2=50), "pinion (one bound per gear) = '0.5'"),
    (lambda: rj.SolverSettings(rtol="1e-8"), "rtol = '1e-8' must be a number"),
    (lambda: rj.run_ensemble(rj.default_driveline(), realisations=2, progress=False,
                             pitch=rj.PitchSampler("uniform", 1e-6, 1e-6, z2=57)), "pitch.z2 = 57 is out of range"),
    (lambda: rj.run_ensemble(_EQ7, grid={"zeta": [1e12]}, progress=False),
     "rate sqrt(k) + 2 zeta + omega = 2e+12 is out of range"),
])
def test_library_inputs_are_refused_by_name_before_they_run(call, needle):
    """Strings where numbers go (numpy would read them as numbers and the value fail later, or never), a span past
    the engines' int32 sample count, a sampler for another wheel (57 deviations on a 50-tooth wheel changed the
    hunting period silently) and a zeta the affine engine's series cannot take (1e12 hung its table build): each
    a ValueError naming the parameter and the allowed range, before any member runs."""
    with pytest.raises(ValueError) as err:
        call()
    assert needle in str(err.value), str(err.value)


_EQ7 = rj.GearRattle1DOF.paper_fig4(pitch_errors=False)


def test_demo_periods_have_an_upper_bound(capsys):
    """``demo --periods 100000000`` asked numpy for 238 GiB and ended in a traceback; now an exit-2 range error."""
    with pytest.raises(SystemExit) as exc:
        main(["demo", "--periods", "100000000", "--out", "unused"])
    assert exc.value.code == 2 and "allowed 2 <= --periods <= 100000" in capsys.readouterr().err


def test_a_member_whose_statistics_overflow_fails_alone():
    """``mean_force = 1e200`` overflows the force statistics (inf) though the engine reported success: that member
    is failed (NaN statistics, counted, its reason named), the other is untouched."""
    ds = rj.run_ensemble(_EQ7, grid={"mean_force": [0.1, 1e200]}, transient=1, duration=1, progress=False)
    assert ds.success.values.tolist() == [True, False] and ds.attrs["failed_members"] == 1
    assert np.isfinite(ds.force_rms.values[0]) and np.isnan(ds.force_rms.values[1])
    from rattlejax._ensembles.ensemble import failure_reasons

    assert failure_reasons(ds) == ["non-finite values in the solution or its statistics (1)"]
