"""Ensembles: members equal single solves, chunking, devices and processes (two joined by jax.distributed) do not
change results, failures stay local, realisations depend only on (seed, index), an interrupted run resumes to the
uninterrupted result."""

import json
import os
import socket
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import rattlejax as rj
from ensemble_job import run as _run_job
from xla_flags import subprocess_env

HERE = Path(__file__).parent
_CACHE = {}


def run_job(store, chunk_size):
    """The shared small ensemble; in-memory runs are computed once per chunk size (compilation dominates)."""
    if store is not None:
        return _run_job(store, chunk_size)
    if chunk_size not in _CACHE:
        _CACHE[chunk_size] = _run_job(None, chunk_size)
    return _CACHE[chunk_size]


def _env(devices=1, xla_defaults=False):
    return subprocess_env(devices, xla_defaults=xla_defaults,
                          PYTHONPATH=str(HERE) + os.pathsep + os.environ.get("PYTHONPATH", ""))


_DEFAULT_RUNS = {}


def default_flags_job(tmp_path, chunks, devices=1):
    """The shared ensemble at each of ``chunks`` in a process compiled with XLA's defaults on ``devices`` devices
    (tests/xla_flags.py: the bit-identity claims are about one compiler's rounding); once per argument set."""
    key = (tuple(chunks), devices)
    if key not in _DEFAULT_RUNS:
        out = tmp_path / f"default_{devices}.json"
        subprocess.run([sys.executable, str(HERE / "ensemble_job.py"), "-", ",".join(map(str, chunks)), str(out)],
                       env=_env(devices, xla_defaults=True), check=True)
        _DEFAULT_RUNS[key] = json.loads(out.read_text())
    return _DEFAULT_RUNS[key]


def test_member_statistics_equal_an_independent_single_solve():
    ds = run_job(None, 4)
    assert ds.force_rms.dims == ("eta", "zeta", "realisation") and bool(ds.success.all())
    # rebuild member (eta=16.6666, zeta=5e-2, realisation 1) by hand and compute its statistics from a plain solve
    # (a damped member: at zeta = 1e-2 the response changes by 15 % between rtol 1e-8 and 1e-10, so no two
    # integrations of it agree)
    m = rj.GearRattle1DOF.paper_fig4(pitch_errors=False, eta=16.6666, zeta=5e-2)
    pitch = rj.PitchDeviations.uniform(rj.realisation_key(3, 1), 24, 50, 0.5, 0.6)
    m = rj.GearRattle1DOF(zeta=m.zeta, eta=m.eta, nu=m.nu, amplitudes=m.amplitudes, z1=24, pitch=pitch)
    per = float(m.excitation_period) / float(m.mesh_period)
    first, n_cycles = int(round(per)) + 1, int(round(per))
    ts = (first + np.arange(n_cycles * 32) / 32) * float(m.mesh_period)
    sol = rj.solve(m, ts[-1] + float(m.mesh_period) / 32, save=ts, rtol=1e-8, atol=1e-8)
    force, defl = np.asarray(sol.mesh_force()), np.asarray(sol.mesh_deflection())
    member = ds.sel(eta=16.6666, zeta=5e-2, realisation=1)
    assert float(member.force_rms) == pytest.approx(np.sqrt(np.mean(force**2)), rel=1e-4)
    assert float(member.deflection_min) == pytest.approx(defl.min(), rel=1e-4)
    assert float(member.fraction_gap) == pytest.approx(np.mean((defl <= 0) & (defl >= -16.6666)), abs=2 / defl.size)


def test_chunk_size_does_not_change_results_and_compiles_nothing_new():
    from jax import monitoring

    four = run_job(None, 4)
    # another chunk size (8 members in chunks of 3: a partial last chunk) runs the same compiled group program
    traced, listening = [], [True]
    monitoring.register_event_duration_secs_listener(
        lambda name, d, fun_name="", **kw: traced.append(fun_name)
        if listening[0] and name.endswith("jaxpr_trace_duration") and "chunk_fn" in fun_name else None)
    try:
        three = _run_job(None, 3)
    finally:
        listening[0] = False
    assert not traced, traced
    # so every member, the chaotic ones (zeta = 1e-2) included, is bit-identical whatever the chunk size
    for k in rj.STAT_NAMES:
        np.testing.assert_array_equal(four[k].values, three[k].values)
    chaotic = four["force_rms"].values[:, 0]  # zeta = 1e-2: the grid's first zeta
    assert float(np.std(chaotic)) > 0  # the chaotic members are there, and differ
    assert three.attrs["chunks_computed"] == 3 and four.attrs["chunks_computed"] == 2


def test_progress_moves_within_a_chunk():
    import rattlejax._ensembles.ensemble as ensemble

    ticks = []
    ensemble._GROUP_LISTENERS.append(ticks.append)
    try:
        _run_job(None, 4)  # 8 members, 2 chunks of 4, groups of one member (batch_width=1)
    finally:
        ensemble._GROUP_LISTENERS.remove(ticks.append)
    assert ticks == [1] * 8  # every group reports when it finishes, not only every chunk


def test_two_devices_equal_one(tmp_path):
    # two devices with one member each (chunks of 2), against one device with chunks of 4, both compiled with
    # XLA's defaults (tests/xla_flags.py)
    two = default_flags_job(tmp_path, [2], devices=2)["2"]
    one = default_flags_job(tmp_path, [4])["4"]
    # the same trajectory for every member, the chaotic ones included (same batch_width): the counts are
    # bit-identical; sums over a segment, and the extrema between samples (arithmetic on two samples), may differ in
    # the last bits between device layouts (measured: 3.5e-16 and 5e-16 relative)
    np.testing.assert_array_equal(one["drive_impacts"], two["drive_impacts"])
    for k in ("deflection_min", "force_rms"):
        np.testing.assert_allclose(one[k], two[k], rtol=1e-14, atol=0)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_split_the_chunks_and_match_one_process(tmp_path):
    """Multi-host: two processes joined by jax.distributed on loopback share the members of one ensemble."""
    store = tmp_path / "shared"
    store.mkdir()
    port = str(_free_port())
    # one device per process, XLA's default flags: compared bit for bit with a single process (tests/xla_flags.py)
    # in chunks of 4 (the shared one-device run of test_two_devices_equal_one): a chunk is one call of the same
    # compiled program per member, so the chunk size cannot change a member's result (see the chunk-size test)
    env = _env(1, xla_defaults=True)
    env["JAX_PLATFORMS"] = "cpu"
    procs = [subprocess.Popen([sys.executable, str(HERE / "distributed_job.py"), port, str(i), str(store)], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for i in range(2)]
    outs = [p.communicate(timeout=600)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs), outs
    single = default_flags_job(tmp_path, [4])["4"]
    computed = []
    for i in range(2):
        got = json.loads((store / f"out{i}.json").read_text())
        computed.append(got.pop("chunks_computed"))
        for key in rj.STAT_NAMES:
            np.testing.assert_array_equal(np.asarray(got[key]), np.asarray(single[key]))
    # both processes computed chunks: 8 members in chunks of 2 -> 4 chunk files, none left as temporaries
    assert len(list(store.glob("chunk_*.npz"))) == 4 and computed == [2, 2]
    assert not list(store.glob("*.tmp*"))
    assert (store / "ensemble.nc").exists()


def test_interrupted_run_resumes_to_the_uninterrupted_result(tmp_path):
    store = tmp_path / "store"
    # chunks of 4 (two chunks): the resumed run and the uninterrupted one reuse this worker's compiled chunk
    proc = subprocess.Popen([sys.executable, str(HERE / "ensemble_job.py"), str(store), "4"], env=_env(1))
    for _ in range(4800):  # poll for at most ~4 minutes (not a timing: the kill just has to land mid-run)
        if (store / "chunk_00000.npz").exists() or proc.poll() is not None:
            break
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    done_before = sorted(p.name for p in store.glob("chunk_*.npz"))
    finished = (store / "ensemble.nc").exists()
    assert len(done_before) == 1 or finished
    resumed = run_job(str(store), 4)
    if not finished:  # the finished chunk was read back, not recomputed
        assert resumed.attrs["chunks_computed"] == 1
    fresh = run_job(None, 4)
    for k in rj.STAT_NAMES:
        np.testing.assert_array_equal(resumed[k].values, fresh[k].values)
    back = xr.open_dataset(store / "ensemble.nc", engine="scipy")
    assert back.force_rms.dims == ("eta", "zeta", "realisation")
    np.testing.assert_array_equal(back.force_rms.values, fresh.force_rms.values)
    np.testing.assert_array_equal(back.eta.values, [6.0, 16.6666])


def test_store_with_other_settings_is_refused(tmp_path):
    from rattlejax._ensembles.ensemble import _ChunkStore

    (tmp_path / "settings.json").write_text(json.dumps({"hash": "another run", "settings": {}}))
    done = {k: np.ones(1) for k in rj.STAT_NAMES}
    done.update(result=np.zeros(1, int), finite=np.ones(1, bool))
    _ChunkStore(tmp_path, "another run", {}).save(0, 0, 1, done)  # a finished chunk of that run: results
    m = rj.GearRattle1DOF.paper_fig4(pitch_errors=False)
    with pytest.raises(ValueError, match="other settings"):
        rj.run_ensemble(m, grid={"eta": [6.0]}, duration=1, transient=1, store=tmp_path, progress=False)


def test_failed_member_is_flagged_and_others_unaffected():
    ok = run_job(None, 4)
    # every member's first solve (rest -> end of the transient cycle, 13 mesh cycles) needs a different number of
    # steps; a limit between the two largest makes the most demanding member fail (and maybe others whose later
    # segments need more steps than that), never all
    import ensemble_job

    steps = []
    for eta in ensemble_job.GRID["eta"]:
        for zeta in ensemble_job.GRID["zeta"]:
            for r in range(2):
                p = rj.PitchSampler("uniform", 0.5, 0.6, z2=50).draw(rj.realisation_key(ensemble_job.SEED, r), 24)
                m = rj.GearRattle1DOF.paper_fig4(pitch_errors=False, eta=eta, zeta=zeta)
                m = rj.GearRattle1DOF(zeta=m.zeta, eta=m.eta, nu=m.nu, amplitudes=m.amplitudes, z1=24, pitch=p)
                steps.append(int(rj.solve(m, 13, unit="mesh").num_steps))
    steps = np.array(steps)
    top2 = np.sort(steps)[-2:]
    assert top2[0] < top2[1]
    limited = _run_job(None, 4, max_steps=int(top2[0] + top2[1]) // 2)
    failed = ~limited.success.values.ravel()
    assert failed[np.argmax(steps)] and not failed.all()
    assert limited.attrs["failed_members"] == int(failed.sum())
    assert np.all(np.isnan(limited.force_rms.values.ravel()[failed]))
    np.testing.assert_array_equal(limited.force_rms.values.ravel()[~failed], ok.force_rms.values.ravel()[~failed])


def test_realisations_depend_only_on_seed_and_index():
    s = rj.PitchSampler("gaussian", 0.3, 0.2, z2=50)
    a = s.draw(rj.realisation_key(5, 7), 24)
    b = s.draw(rj.realisation_key(5, 7), 24)
    c = s.draw(rj.realisation_key(5, 8), 24)
    np.testing.assert_array_equal(a.pinion, b.pinion)
    assert not np.array_equal(a.pinion, c.pinion)


@pytest.mark.parametrize("kwargs,match", [(dict(realisations=3), "pitch sampler"), (dict(grid={"eta": [-1.0]}), "eta"),
                                          (dict(grid={"nonsense": [1.0]}), "nonsense"), (dict(unit="time"), "unit")])
def test_bad_ensemble_arguments(kwargs, match):
    m = rj.GearRattle1DOF.paper_fig4(pitch_errors=False)
    with pytest.raises(ValueError, match=match):
        rj.run_ensemble(m, **kwargs, progress=False)


def test_a_stack_of_models_is_refused_with_what_to_use_instead():
    m = rj.GearRattle1DOF.paper_fig4(pitch_errors=False)
    with pytest.raises(ValueError, match="run_ensemble takes one model and builds its members from grid="):
        rj.run_ensemble(rj.stack_models([m, m]), transient=1, duration=1, progress=False)
    with pytest.raises(ValueError, match="must be a rattlejax model"):
        rj.run_ensemble("paper_fig4", progress=False)


def test_pitch_deviations_larger_than_the_backlash_warn_before_compute():
    from rattlejax._ensembles.ensemble import plan_ensemble

    m = rj.GearRattle1DOF.paper_fig4(pitch_errors=False)  # eta = 16.6666 x_st
    z2 = rj.default_gear_pair().z2
    # 3 sigma of the difference: 3 sqrt(2) 4 = 16.97 > eta; a uniform 8 + 8 = 16 < eta is no unit mistake
    with pytest.warns(UserWarning, match=r"pitch deviations up to 16\.97 \(3 sigma\) exceed the backlash gap 16\.67"):
        plan_ensemble(m, realisations=2, pitch=rj.PitchSampler("gaussian", 4.0, 4.0, z2), progress=False)
    with pytest.warns(UserWarning, match="exceed the backlash gap 6"):  # the smallest gap of a grid
        plan_ensemble(m, grid={"eta": [6.0, 20.0]}, realisations=2, pitch=rj.PitchSampler("uniform", 4.0, 4.0, z2),
                      progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plan_ensemble(m, realisations=2, pitch=rj.PitchSampler("uniform", 8.0, 8.0, z2), progress=False)
        plan_ensemble(rj.GearRattle1DOF.paper_fig4(), grid={"zeta": [0.01, 0.02]}, progress=False)  # its own 0.5, 0.6
    # a model's own deviations: the paper's uniform draw scaled 40 times (max |x_p| + max |x_w| near 40 > eta)
    own = rj.GearRattle1DOF.paper_fig4()
    own = own.with_pitch(rj.PitchDeviations(40 * own.pitch.pinion, 40 * own.pitch.wheel, width=own.pitch.width))
    with pytest.warns(UserWarning, match=r"the model's max \|x_p\| \+ max \|x_w\|\) exceed the backlash gap 16\.67"):
        plan_ensemble(own, grid={"zeta": [0.01, 0.02]}, progress=False)


def test_a_module_given_in_millimetres_warns():
    with pytest.warns(UserWarning, match=r"module = 2\.0 m is larger than 0\.1 m .* takes metres \(SpurGearPair.from_mm"):
        rj.SpurGearPair(20, 50, 2.0)
    with pytest.warns(UserWarning, match=r"module_mm = 0\.002 mm is below 0\.05 mm"):
        rj.SpurGearPair.from_mm(20, 50, 0.002)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rj.SpurGearPair(20, 50, 2e-3)
        rj.SpurGearPair.from_mm(20, 50, 2.0)

