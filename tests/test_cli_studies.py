"""Every study subcommand end to end at --quick size; bad configuration exits with code 2 before compiling."""

import json

import numpy as np
import pytest

from rattlejax._cli.cli import main
from rattlejax._cli.study import StudyError, builtin_studies, load

# ``reproduce --quick`` (40 s) and ``sensitivity --quick`` (45 s, compiling a reverse-mode gradient through a
# driveline solve) run in the documentation stage of .ci/run instead: tests/test_doc_blocks.py runs the reproduce
# page's and the NVH tutorial's commands and checks their summary, files, figures and (sensitivity) ``ok`` the same
# way; tests/test_sensitivity.py checks the gradients themselves
COMMANDS = ("simulate", "sweep", "bifurcation", "lyapunov", "montecarlo")


@pytest.mark.parametrize("command", COMMANDS)
def test_subcommand_quick_end_to_end(command, tmp_path):
    out = tmp_path / command
    assert main([command, "--quick", "--no-progress", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["command"] == command and summary["quick"] is True  # settings hold the study, not what ran
    for name in summary["files"]:
        assert (out / name).exists(), name
    if command != "reproduce":  # every study command writes a dataset and records the solver it ran
        assert any(name.endswith(".nc") for name in summary["files"]), summary["files"]
        assert summary["solver"]["method"] == "tsit5" and summary["solver"]["max_steps"] >= 1
    pngs = list(out.glob("*.png"))
    assert pngs and all(p.stat().st_size > 5_000 for p in pngs)
    if command in ("sweep", "montecarlo", "bifurcation"):  # the engine that ran it, as the dataset records it
        import xarray as xr

        nc = next(name for name in summary["files"] if name.endswith(".nc"))
        with xr.open_dataset(out / nc) as ds:
            assert summary["engine"] == ds.attrs["engine"] and summary["engine"] in ("affine", "diffrax")
    if command == "sweep":  # --quick keeps both ends of the study's ranges (eta 2-24 x 12, zeta 1e-3-1e-1 x 8, log)
        import xarray as xr

        with xr.open_dataset(out / "results.nc") as ds:
            np.testing.assert_allclose(ds.eta.values[[0, -1]], [2.0, 24.0], rtol=1e-15)
            np.testing.assert_allclose(ds.zeta.values[[0, -1]], [1e-3, 1e-1], rtol=1e-15)
            # Eq. 7's units on the statistics (the written file keeps them)
            assert ds.force_rms.attrs["units"] == "P_N" and ds.deflection_rms.attrs["units"] == "x_st"
    if command == "simulate":  # Eq. 7's units named with the metrics
        assert summary["units"]["impact_rate"] == "1/t*" and summary["units"]["rms_dynamic_force"] == "P_N"
    if command == "montecarlo":
        assert summary["units"] == {"peak_force": "P_N", "rattle_intensity": "P_N", "impact_rate": "1/mesh cycle",
                                    "double_sided": "1",
                                    "sampler": "x_st (uniform: half-widths; gaussian: standard deviations)"}
        # the class in micrometres: ISO 1328-1:2013 f_pT = (0.001 d + 0.4 m + 5) sqrt2^(A - 5), d = 48 mm, m = 2 mm
        tol = summary["pitch_tolerance"]
        assert tol["iso1328_class"] == 6 and tol["f_pT_um"]["pinion"] == pytest.approx((0.048 + 0.8 + 5) * 2**0.5)
        # on the line of action, in x_st = 6 um: the sampler's sigma
        assert tol["sigma_um"]["pinion"] == pytest.approx(summary["sampler"]["pinion"] * 6.0, rel=1e-12)
    if command == "lyapunov":  # the identity of Eq. 7: the exponents sum to -2 zeta
        assert summary["identity_sum_minus_2zeta"] == pytest.approx(0.0, abs=1e-6)
        # the engine that ran, not the study's "auto" (a single spectrum runs the diffrax tangent flow)
        assert summary["engine"] == "diffrax" and summary["solver"]["engine"] == "auto"
        import xarray as xr

        # what ran, not the study as written (200 excitation periods): the dataset's running estimate ends there
        ran = summary["ran"]
        assert ran["duration_excitation_periods"] < summary["settings"]["lyapunov"]["duration"]
        _, model, _ = load(None, "lyapunov_paper")  # the command's built-in study
        with xr.open_dataset(out / "results.nc") as ds:
            end = float(ds.time.values[-1])  # model time after the transient
        assert end == pytest.approx(ran["duration_excitation_periods"] * float(model.excitation_period), rel=1e-9)
        assert summary["units"]["exponents"] == "1/t*"
    if command == "bifurcation":  # what ran: the dataset's values and samples
        import xarray as xr

        with xr.open_dataset(out / "results.nc") as ds:
            assert summary["ran"]["n_values"] == ds.sizes[summary["param"]]
            assert summary["ran"]["samples"] == ds.sizes["sample"]


def test_lyapunov_map_quick_keeps_liouvilles_sum_in_every_member(tmp_path):
    """``rattlejax lyapunov`` with ``[lyapunov] grid``: the map on the affine engine, a 3 x 3 grid at --quick, and
    in every member the two exponents of Eq. 7 summing to -2 zeta (Liouville's formula, not our computation)."""
    import xarray as xr

    out = tmp_path / "map"
    # stored: three chunks of one eta row each (tests/test_lyapunov_store.py interrupts and resumes one), apart
    # from a full run's store (chunks-quick), which the full map into the same --out would otherwise refuse
    assert main(["lyapunov", "lyapunov_map", "--quick", "--no-progress", "--out", str(out), "--set",
                 "lyapunov.store=chunks"]) == 0
    assert len(list((out / "chunks-quick").glob("chunk_*.npz"))) == 3 and not (out / "chunks").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["map"] and summary["engine"] == "affine" and summary["members"] == 9 and summary["success"]
    with xr.open_dataset(out / "results.nc") as ds:
        assert ds.exponents.dims == ("eta", "zeta", "exponent") and ds.exponents.shape == (3, 3, 2)
        assert ds.attrs["engine"] == "affine"
        zeta = ds.zeta.values[None, :]
        np.testing.assert_allclose(ds.exponents.sum("exponent").values, -2 * zeta * np.ones((3, 1)), rtol=0,
                                   atol=1e-10)
        assert int(ds.chaotic.sum()) == summary["chaotic_members"]
    assert summary["identity_sum_minus_2zeta_max_abs"] < 1e-10
    assert (out / "lyapunov_map.png").stat().st_size > 5_000


@pytest.mark.parametrize("override, needle", [
    ("lyapunov.interval=0.1", "lyapunov.interval is not used with lyapunov.grid"),
    ("lyapunov.grid={zeta_typo=[0.01]}", "'zeta_typo' is not a scalar parameter"),
    ("lyapunov.grid={zeta=[-0.01]}", "zeta = -0.01 is out of range"),
    ("lyapunov.duration=0.1", "lyapunov.duration = 0.1 is out of range"),
    ("lyapunov.k=3", "lyapunov.k = 3"),
    ("lyapunov.grid={eta={start=1.0, stop=2.0, num=1000}, zeta={start=0.01, stop=0.02, num=1000}}",
     "lyapunov.grid has 1e+06 members: allowed at most 100000"),
    ('lyapunov.grid={stiffness={width=[0.1]}}', 'a dotted parameter path must be quoted in TOML, e.g. "stiffness.width"'),
    ("parameters.zeta=0.5", "lyapunov.grid.zeta and parameters.zeta both set 'zeta'"),
])
def test_lyapunov_map_bad_input_is_one_line_exit_2(override, needle, tmp_path, capsys):
    out = tmp_path / "bad"
    # not --quick: it would cut the large grid to 3 x 3 before the member count is checked
    assert main(["lyapunov", "lyapunov_map", "--no-progress", "--out", str(out), "--set", override]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err
    assert not out.exists()


def test_lyapunov_map_over_a_clutch_rate_width_refuses_an_exact_member(tmp_path, capsys):
    """Every grid value is checked before anything is written: a rate_width of 0 (the exact friction sign, whose
    tangent drops the friction jump) among the values, not only on the base model."""
    study = tmp_path / "map.toml"
    study.write_text('[model]\ntype = "driveline3dof"\n[lyapunov]\ngrid = { "clutch.rate_width" = [0.0, 0.1] }\n'
                     "duration = 5\n")
    out = tmp_path / "out"
    assert main(["lyapunov", str(study), "--no-progress", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "rate_width = 0" in err, err
    assert not out.exists()


def test_cli_leaves_the_matplotlib_backend_alone(tmp_path):
    """The commands draw on bare Figures: the caller's backend stays what it was and no pyplot figure is left
    open (the library once forced "Agg")."""
    import matplotlib
    import matplotlib.pyplot as plt

    before = matplotlib.get_backend()
    plt.close("all")
    matplotlib.use("svg")
    try:
        assert main(["simulate", "--quick", "--no-progress", "--out", str(tmp_path / "sim")]) == 0
        assert matplotlib.get_backend() == "svg" and plt.get_fignums() == []
    finally:
        matplotlib.use(before)


def test_zarr_output_reloads_with_labels(tmp_path):
    """The state names are written as variable-length strings, which Zarr v3 specifies (fixed-width ones made zarr
    warn that other readers may not read them), and come back as labels."""
    import warnings

    import xarray as xr

    out = tmp_path / "simulate"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert main(["simulate", "--quick", "--no-progress", "--out", str(out), "--set", "output.format=zarr"]) == 0
    assert not [w for w in caught if "Zarr V3 specification" in str(w.message)]
    ds = xr.open_zarr(out / "results.zarr", consolidated=False)
    assert list(ds.state_name.values) == ["z", "dz"] and ds.state.dims == ("time", "state_name")


def test_sweep_summary_names_the_engine_it_was_told(tmp_path):
    """``solver.engine = "diffrax"`` reaches the ensemble: the summary and the dataset name diffrax, with no
    fallback reason (auto's default run is checked against its dataset in the end-to-end test)."""
    import xarray as xr

    out = tmp_path / "sweep"
    assert main(["sweep", "--quick", "--no-progress", "--out", str(out), "--set", 'solver.engine="diffrax"']) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["engine"] == "diffrax" and summary["engine_reason"] == ""
    with xr.open_dataset(out / "results.nc") as ds:
        assert ds.attrs["engine"] == "diffrax"


def test_driveline_sweep_runs_on_the_driveline_engine_and_totals_its_counters(tmp_path):
    """The built-in driveline sweep (two members, two excitation periods) names the driveline engine, and the
    summary's counter totals are the dataset's per-member counters summed."""
    import xarray as xr

    out = tmp_path / "dsweep"
    argv = ["sweep", "driveline_sweep", "--no-progress", "--out", str(out), "--set", "sweep.grid.backlash=[1e-4]",
            "--set", "sweep.grid.'clutch.hysteresis'=[0.05, 0.15]", "--set", "time.transient=1",
            "--set", "time.duration=1"]
    assert main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    with xr.open_dataset(out / "results.nc") as ds:
        assert ds.attrs["engine"] == summary["engine"] == "driveline"
        assert summary["engine_counters"] == {k: int(ds[k].sum()) for k in ("engine_redone_steps",
                                                                            "engine_grazed_steps")}
        assert summary["engine_counters"]["engine_redone_steps"] > 0  # the default rattles: contacts change
    # the study's rtol 1e-8, and the engine's redo a hundred times tighter
    assert summary["engine_settings"]["rtol"] == 1e-8
    assert summary["engine_settings"]["redo_rtol"] == pytest.approx(1e-10, rel=1e-12)


def test_a_pitch_key_of_another_kind_is_named_not_silently_dropped(capsys):
    from rattlejax._cli.study import build_sampler

    data, model, _ = load(None, "iso_montecarlo", ["pitch.pinion=0.1"])
    iso = build_sampler(data, model)
    assert "pitch.pinion = 0.1 is not used with pitch.kind = 'iso'" in capsys.readouterr().err
    data, model, _ = load(None, "iso_montecarlo", ["pitch.kind=uniform", "pitch.pinion=0.1", "pitch.wheel=0.2"])
    uniform = build_sampler(data, model)
    assert (uniform.kind, uniform.pinion, uniform.wheel) == ("uniform", 0.1, 0.2) and iso.kind == "gaussian"
    assert "pitch.grade = 6 is not used with pitch.kind = 'uniform'" in capsys.readouterr().err


def test_set_overrides_reach_the_model():
    _, model, _ = load(None, "paper_fig4", ["parameters.zeta=0.02", "parameters.eta=8"])
    assert float(model.zeta) == 0.02 and float(model.eta) == 8.0
    _, model, _ = load(None, "clutch_sensitivity", ["parameters.clutch.k1=7.5", "model.type=driveline4dof"])
    assert float(model.params.clutch.k1) == 7.5 and type(model).__name__ == "Driveline4DOF"
    data, _, _ = load(None, "backlash_damping_sweep", ["sweep.grid.eta=[3, 4]"])
    assert data["sweep"]["grid"]["eta"] == [3, 4]
    _, model, _ = load(None, "paper_fig4", ["model.pitch_sharing=\"per_pair\""])
    assert model.pitch_sharing == "per_pair"
    assert load(None, "paper_fig4", [])[1].pitch_sharing == "lumped"
    with pytest.raises(StudyError, match="model.pitch_sharing = 'per_pair' is not read by model.type = 'driveline3dof'"):
        load(None, "driveline_default", ["model.pitch_sharing=\"per_pair\""])


@pytest.mark.parametrize("overrides, message", [
    (["solver.rtoll=1e-9"], "unknown key solver.rtoll (did you mean 'rtol'?)"),
    (["solvr.rtol=1e-9"], "unknown table 'solvr' (did you mean 'solver'?)"),
    (["solver.rtol=\"tight\""], "solver.rtol = 'tight' has type str; expected int or float"),
    (["parameters.zeta=-1"], "zeta = -1"),
    (["parameters.zetta=0.1"], "did you mean 'zeta'?"),
    (["model.type=gear2dof"], "model.type = 'gear2dof' is not allowed"),
    (["model.pitch_sharing=\"shared\""], "model.pitch_sharing = 'shared' is not allowed; allowed: lumped, per_pair"),
    (["pitch.kind=iso"], None),  # valid: reaches the model builder
])
def test_bad_configuration_exits_2_with_one_line(overrides, message, tmp_path, capsys):
    out = tmp_path / "never"
    argv = ["simulate", "--quick", "--out", str(out)] + [a for o in overrides for a in ("--set", o)]
    if message is None:
        load(None, "paper_fig4", overrides)
        return
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not out.exists()  # rejected before anything ran


def test_unknown_study_file_and_studies_listing(capsys):
    assert main(["simulate", "paper_fig5"]) == 2
    assert "did you mean 'paper_fig4'" in capsys.readouterr().err
    assert main(["studies"]) == 0
    listing = capsys.readouterr().out
    assert all(name in listing for name in builtin_studies())
    # each study's first sentence, whole (its first comment line alone can stop mid-sentence), without usage lines
    for line in listing.splitlines():
        assert line.endswith("."), line
        assert "rattlejax " not in line, line
    assert main(["studies", "iso_montecarlo"]) == 0
    assert "grade = 6" in capsys.readouterr().out
    assert main(["studies", "--paths", "driveline3dof"]) == 0
    assert "clutch.k1" in capsys.readouterr().out.split()
    # every settable path of every model type is listed with its default and a unit (a new parameter needs one)
    from rattlejax._paths import scalar_paths

    for kind in ("gear1dof", "driveline3dof", "driveline4dof"):
        assert main(["studies", "--paths", kind]) == 0
        rows = {line.split()[0]: line.split()[1:] for line in capsys.readouterr().out.splitlines()[1:]}
        model = load(None, {"gear1dof": "paper_fig4", "driveline3dof": "driveline_default",
                            "driveline4dof": "driveline_default"}[kind], [f'model.type="{kind}"'])[1]
        assert set(rows) == set(scalar_paths(model)), kind
        for path, (default, *unit) in rows.items():
            assert unit, f"{kind} {path} has no unit"
        assert rows["engine.speed" if kind != "gear1dof" else "eta"][1].startswith("rad/s" if kind != "gear1dof"
                                                                                   else "x_st")


def test_every_builtin_study_validates():
    for name in builtin_studies():
        data, model, _ = load(name, name)
        assert np.isfinite(float(model.mesh_period))


@pytest.mark.parametrize("study", ["driveline_periodic", "clutch_sensitivity"])
def test_periodic_driveline_studies_are_the_librarys_periodic_driveline(study):
    """The study files spell out rattlejax.periodic_rattle_driveline() (whose regime tests/test_sensitivity.py
    measures): the same model, leaf by leaf."""
    import jax

    import rattlejax as rj

    _, model, _ = load(study, study)
    ref = rj.periodic_rattle_driveline()
    assert jax.tree.structure(model) == jax.tree.structure(ref)
    for a, b in zip(jax.tree.leaves(model), jax.tree.leaves(ref)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-14, atol=0)


def test_sweep_figure_cells_are_centred_on_the_grid_values():
    """A log grid gets geometric cell edges (each value the geometric mean of its cell's edges), a linear grid
    arithmetic ones."""
    from rattlejax._analysis.plots import cell_edges as _cell_edges

    edges = _cell_edges(np.array([0.05, 0.5, 5.0]), True)
    np.testing.assert_allclose(np.sqrt(edges[:-1] * edges[1:]), [0.05, 0.5, 5.0], rtol=1e-12)
    np.testing.assert_allclose(_cell_edges(np.array([1.0, 2.0, 4.0]), False), [0.5, 1.5, 3.0, 5.0])


def test_simulate_on_a_driveline_shows_the_spectrum_of_the_mesh_deflection(tmp_path):
    """A driveline's state 0 is the clutch angle (rad); the spectrum ``simulate`` shows and lists is of the mesh
    deflection (m), so no line can be larger than the deflection's own excursion about its mean."""
    import xarray as xr

    out = tmp_path / "dl"
    assert main(["simulate", "driveline_default", "--quick", "--no-progress", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["spectrum_of"] == "mesh deflection" and s["units"]["peak_amplitude"] == "m"
    with xr.open_dataset(out / "results.nc") as ds:
        d = np.asarray(ds.mesh_deflection)
    assert s["peaks"] and max(p["amplitude"] for p in s["peaks"]) <= np.max(np.abs(d - d.mean()))
    assert s["units"]["dynamic_load_factor"].startswith("N")
