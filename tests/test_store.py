"""The ensemble store proves its chunks: foreign, corrupt, truncated or empty chunk files are never merged (moved
aside, named on stderr, recomputed); concurrent runs compute each chunk once; a stale settings file does not lock
the folder; the final files are written atomically; a default run has many chunks; Ctrl-C keeps finished chunks."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import rattlejax as rj

MODEL = rj.GearRattle1DOF.paper_fig4(pitch_errors=False)
KW = dict(grid={"eta": [6.0]}, realisations=4, pitch=rj.PitchSampler("uniform", 0.5, 0.6, z2=50), transient=0.5,
          duration=1, chunk_size=1, batch_width=1, progress=False)
_CACHE = {}


def run(store=None, seed=0, **extra):
    return rj.run_ensemble(MODEL, seed=seed, store=store, **KW, **extra)


def fresh(seed):
    """The in-memory result of the tiny run (4 chunks of one member), computed once per seed."""
    if seed not in _CACHE:
        _CACHE[seed] = run(None, seed)
    return _CACHE[seed]


def same(a, b):
    for k in rj.STAT_NAMES:
        np.testing.assert_array_equal(a[k].values, b[k].values)


def test_a_chunk_copied_from_another_seed_is_moved_aside_and_recomputed(tmp_path, capsys):
    a, b = tmp_path / "seed0", tmp_path / "seed1"
    run(a, 0)
    run(b, 1)
    assert not np.array_equal(fresh(0).force_rms.values, fresh(1).force_rms.values)
    shutil.copy(b / "chunk_00001.npz", a / "chunk_00001.npz")
    capsys.readouterr()
    ds = run(a, 0)
    same(ds, fresh(0))
    resumed, *err = capsys.readouterr().err.strip().splitlines()
    assert resumed == f"rattlejax: resuming: the store {a} holds 3 of 4 chunks; computing the other 1"
    assert len(err) == 1 and "chunk_00001.npz" in err[0] and "other settings" in err[0]
    assert len(list(a.glob("chunk_00001.npz.rejected-*"))) == 1
    assert ds.attrs["chunks_computed"] == 1  # only the foreign one


def test_deleted_settings_file_neither_lets_another_seed_in_nor_loses_the_chunks(tmp_path, capsys):
    store = tmp_path / "s"
    run(store, 0)
    (store / "settings.json").unlink()
    # the chunk files' own hashes still say whose they are: another seed is refused before anything runs (it set
    # them all aside before)
    with pytest.raises(ValueError, match="holds 4 chunk"):
        run(store, 1)
    assert len(list(store.glob("chunk_*.npz"))) == 4 and not list(store.glob("*.rejected-*"))
    ds = run(store, 0)  # and the run they belong to reads them back
    same(ds, fresh(0))
    assert ds.attrs["chunks_computed"] == 0


def test_a_chunk_with_the_wrong_index_inside_is_not_used(tmp_path, capsys):
    store = tmp_path / "s"
    run(store, 0)
    os.replace(store / "chunk_00002.npz", store / "chunk_00003.npz")  # a file renamed onto another chunk's name
    ds = run(store, 0)
    same(ds, fresh(0))
    err = capsys.readouterr().err
    assert "chunk_00003.npz holds another chunk (index 2" in err


@pytest.mark.parametrize("damage", ["empty", "truncated", "garbage", "pickled"])
def test_corrupt_chunks_are_named_moved_aside_and_recomputed(damage, tmp_path, capsys):
    store = tmp_path / "s"
    run(store, 0)
    path = store / "chunk_00002.npz"
    if damage == "empty":
        path.write_bytes(b"")
    elif damage == "truncated":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    elif damage == "garbage":
        path.write_bytes(b"not a zip file at all" * 10)
    else:  # an object array: loading it would need allow_pickle=True (arbitrary code on load)
        with open(path, "wb") as fh:
            np.savez(fh, force_rms=np.array([{"a": 1}], dtype=object))
    capsys.readouterr()
    ds = run(store, 0)
    same(ds, fresh(0))
    resumed, *err = capsys.readouterr().err.strip().splitlines()
    assert "holds 3 of 4 chunks; computing the other 1" in resumed
    assert len(err) == 1 and str(path) in err[0] and "recomputing" in err[0]
    assert "Traceback" not in "\n".join(err)
    assert ds.attrs["chunks_computed"] == 1


def test_stale_settings_of_a_run_without_results_does_not_lock_the_store(tmp_path):
    from rattlejax._ensembles.ensemble import _ChunkStore

    store = tmp_path / "s"
    store.mkdir()
    (store / "settings.json").write_text(json.dumps({"hash": "a failed run", "settings": {}}))
    # the failed run's chunks: every member failed (result != 0), so they are not results
    other = _ChunkStore(store, "a failed run", {})
    bad = {k: np.full(1, np.nan) for k in rj.STAT_NAMES}
    bad.update(result=np.full(1, 5), finite=np.zeros(1, bool))
    other.save(0, 0, 1, bad)
    ds = run(store, 0)
    same(ds, fresh(0))
    assert json.loads((store / "settings.json").read_text())["hash"] == ds.attrs["settings_hash"]


def test_store_with_results_of_other_settings_is_refused_before_compute(tmp_path):
    store = tmp_path / "s"
    run(store, 0)
    with pytest.raises(ValueError, match="holds 4 chunk.* other settings") as err:
        rj.run_ensemble(MODEL, seed=1, store=store, **KW)  # refused while planning, before any member runs
    # the message names what changed, as the store's settings file holds it
    assert "(seed: 0 in the store, 1 now)" in str(err.value)
    with pytest.raises(ValueError, match="other settings") as err:
        rj.run_ensemble(MODEL, seed=0, store=store, **{**KW, "chunk_size": 2})
    assert "(chunk_size: 1 in the store, 2 now)" in str(err.value), str(err.value)
    # a static field (the model's structure, not an array leaf) is a setting too: another damping_mode read the
    # store's chunks as its own
    contact = rj.GearRattle1DOF(zeta=MODEL.zeta, eta=MODEL.eta, nu=MODEL.nu, amplitudes=MODEL.amplitudes, z1=MODEL.z1,
                                damping_mode="contact")
    with pytest.raises(ValueError, match="other settings") as err:
        rj.run_ensemble(contact, seed=0, store=store, **KW)
    assert "model_static.damping_mode: 'always' in the store, 'contact' now" in str(err.value), str(err.value)


def test_a_refusal_names_what_the_user_set_and_each_solver_setting_once():
    from rattlejax._ensembles.ensemble import settings_changes

    held = {"n_segments": 4, "transient_cycles": 48, "rtol": 1e-8, "solver": {"rtol": 1e-8, "method": "tsit5"},
            "pitch": {"kind": "gaussian", "pinion": 0.86}, "seed": 0}
    now = {"n_segments": 5, "transient_cycles": 60, "rtol": 1e-9, "solver": {"rtol": 1e-9, "method": "tsit5"},
           "pitch": {"kind": "gaussian", "pinion": 0.61}, "seed": 0}
    msg = settings_changes(held, now, limit=10)
    assert msg.split("; ") == ["duration (n_segments): 4 in the store, 5 now",
                               "transient (transient_cycles, mesh cycles): 48 in the store, 60 now",
                               "solver.rtol: 1e-08 in the store, 1e-09 now",
                               "pitch deviations (pitch.pinion, which pitch.grade sets): 0.86 in the store, 0.61 now"]
    # a store with a grid against a run without one: the grid's entries, not "grid: absent in the store, {} now"
    assert settings_changes({"grid": {"eta": [1.0, 2.0]}, "seed": 0}, {"grid": {}, "seed": 0}) == (
        "the grid of eta: [1.0, 2.0] in the store, absent now")


def test_a_store_of_realisations_extends_to_more_and_serves_fewer(tmp_path, capsys):
    """Member r is realisation r whatever the count: a run of 7 reuses the 5-member store's full chunks (the last,
    partial one is computed whole and replaced), a default chunk size is the store's, and the merged result is the
    fresh run's; a run of 3 reads its members and leaves the store's record and dataset those of the 7."""
    store = tmp_path / "s"

    def runs(n, where, **extra):
        return rj.run_ensemble(MODEL, seed=0, store=where, **{**KW, "chunk_size": 2, "realisations": n, **extra})

    five = runs(5, store)
    assert five.attrs["chunks_computed"] == 3  # members 0-1, 2-3, 4
    capsys.readouterr()
    # the default chunk size would be 1 at 7 members (4 chunks per run); the store's 2 is kept, with a small memory
    # budget too (a soft target; the host limit still holds)
    seven = runs(7, store, chunk_size=None, memory_budget_mb=1e-3)
    assert seven.attrs["chunks_computed"] == 2 and seven.attrs["chunks_total"] == 4  # 4-5 (was 4 alone) and 6
    assert capsys.readouterr().err.strip() == f"rattlejax: resuming: the store {store} holds 2 of 4 chunks; " \
                                             "computing the other 2 (1 partial, of fewer realisations, computed whole)"
    same(seven, runs(7, None))
    assert not list(store.glob("*.rejected-*"))
    three = runs(3, store)
    assert three.attrs["chunks_computed"] == 0
    assert capsys.readouterr().err.strip() == f"rattlejax: reading all 2 chunks from the store {store}"
    np.testing.assert_array_equal(three.force_rms.values, seven.force_rms.values[..., :3])
    assert json.loads((store / "settings.json").read_text())["settings"]["realisations"] == 7
    assert xr.open_dataset(store / "ensemble.nc", engine="scipy").sizes["realisation"] == 7
    # without settings.json the chunk files' ranges and hashes say the chunk size
    (store / "settings.json").unlink()
    nine = runs(9, store, chunk_size=None)
    assert nine.attrs["chunks_computed"] == 2  # 6-7 (was 6 alone) and 8
    same(nine, runs(9, None))


def test_an_extendable_store_keeps_the_given_chunk_size_and_names_only_real_differences(tmp_path):
    store = tmp_path / "s"

    def runs(n, **extra):
        return rj.run_ensemble(MODEL, store=store, **{**KW, "realisations": n, "chunk_size": 16, **extra})

    runs(5)  # the fast engine would cut a chunk of 16 to the run's 8: the boundaries would move with the count
    assert json.loads((store / "settings.json").read_text())["settings"]["chunk_size"] == 16
    assert runs(20).attrs["chunks_computed"] == 2  # 0-15 (was 0-4) and 16-19
    with pytest.raises(ValueError) as err:
        runs(30, seed=1)
    assert "(seed: 0 in the store, 1 now)" in str(err.value), str(err.value)  # not the count, which may change
    # nor a default chunk size, which follows the count
    other = tmp_path / "default"
    rj.run_ensemble(MODEL, store=other, **{**KW, "realisations": 3, "chunk_size": None})
    with pytest.raises(ValueError) as err:
        rj.run_ensemble(MODEL, store=other, seed=1, **{**KW, "realisations": 40, "chunk_size": None})
    assert "(seed: 0 in the store, 1 now)" in str(err.value), str(err.value)
    # a grid of several values: the members move with the count, so another count is another run
    grid = {"eta": [6.0, 7.0]}
    rj.run_ensemble(MODEL, store=tmp_path / "g", **{**KW, "grid": grid, "realisations": 3})
    with pytest.raises(ValueError, match=r"realisations: 3 in the store, 4 now"):
        rj.run_ensemble(MODEL, store=tmp_path / "g", **{**KW, "grid": grid, "realisations": 4})


def test_ensemble_nc_is_written_to_a_temporary_name_then_renamed(tmp_path, monkeypatch):
    store = tmp_path / "s"
    run(store, 0)
    before = (store / "ensemble.nc").read_bytes()

    def broken(self, path, *args, **kwargs):
        Path(path).write_bytes(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(xr.Dataset, "to_netcdf", broken)
    with pytest.raises(OSError, match="disk full"):
        run(store, 0)
    assert (store / "ensemble.nc").read_bytes() == before
    assert not [p for p in store.iterdir() if p.name.endswith(".tmp")]


def test_a_default_run_has_many_chunks():
    from rattlejax._ensembles.ensemble import plan_ensemble

    sweep = plan_ensemble(MODEL, grid={"eta": np.linspace(2, 24, 12), "zeta": np.geomspace(1e-3, 1e-1, 8)},
                          realisations=4, pitch=KW["pitch"], progress=False)  # the built-in sweep: 384 members
    assert sweep.n_chunks >= 12 and sweep.chunk_size <= 32  # was one chunk of 384
    assert sweep.batch_width == 32 and sweep.chunk_size % sweep.batch_width == 0  # whole groups of the fixed width
    readme = plan_ensemble(MODEL, grid={"eta": [4.0, 8.0, 16.6666], "zeta": [1e-3, 1e-2, 5e-2]}, realisations=100,
                           pitch=KW["pitch"], progress=False)  # the README's 900 members
    assert readme.n_chunks >= 12  # 57 members a chunk, rounded up to whole groups of 32


def test_two_concurrent_runs_on_one_store_compute_each_chunk_once(tmp_path):
    import threading

    store = tmp_path / "shared"
    results, errors = [None, None], []

    def job(i):
        try:
            results[i] = run(store, 0)
        except BaseException as exc:  # noqa: BLE001 (reported below)
            errors.append(exc)

    threads = [threading.Thread(target=job, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    a, b = results
    assert a.attrs["chunks_computed"] + b.attrs["chunks_computed"] == 4  # each of the 4 chunks once
    same(a, fresh(0))
    same(b, fresh(0))
    assert sorted(p.name for p in store.glob("chunk_*")) == [f"chunk_{c:05d}.npz" for c in range(4)]
    assert not [p for p in store.iterdir() if p.name.endswith(".tmp")]


def test_a_running_run_with_other_settings_keeps_its_folder(tmp_path):
    """Two runs with other settings on one folder, the second started while the first had finished no chunk: each
    set the other's chunks aside and both exited 0 (a user's class-6 Monte Carlo silently became class 8). A run
    holds a lease on its store while it runs; a live lease of other settings refuses the folder, a dead one does
    not, and a run leaves none behind."""
    import socket
    import threading

    store = tmp_path / "s"
    store.mkdir()
    live = store / "run_0123456789abcdef_00000000.lease"  # another run's settings, this live process and thread
    live.write_text(f"{socket.gethostname()}:{os.getpid()}:{threading.get_ident()}")
    with pytest.raises(ValueError, match="in use by a running run with other settings"):
        run(store, 0)
    assert not list(store.glob("chunk_*"))  # refused before anything was computed
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    live.write_text(f"{socket.gethostname()}:{int(dead.stdout)}:1")  # its run has died
    same(run(store, 0), fresh(0))
    assert [p.name for p in store.glob("*.lease")] == [live.name]  # this run's own lease is gone
    # a run that fails while it opens the folder (here: settings.json cannot be written) leaves no lease either
    from rattlejax._ensembles.ensemble import _ChunkStore

    broken = tmp_path / "broken"
    (broken / "settings.json").mkdir(parents=True)
    with pytest.raises(OSError):
        _ChunkStore(broken, "k" * 16, {"realisations": 1}).open()
    assert not list(broken.glob("*.lease"))


def test_a_claim_of_a_dead_process_is_taken_over(tmp_path):
    from rattlejax._ensembles.ensemble import _ChunkStore

    store = tmp_path / "s"
    store.mkdir()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    import socket

    (store / "chunk_00001.claim").write_text(f"{socket.gethostname()}:{int(dead.stdout)}:1")
    ds = run(store, 0)
    same(ds, fresh(0))
    assert not list(store.glob("*.claim"))
    assert _ChunkStore(store, "k", {}).claim(0)  # a claim is exclusive: a second claim of the same chunk fails
    assert not _ChunkStore(store, "k", {}).claim(0)


def test_a_claim_being_written_is_respected_and_a_half_written_old_one_taken_over(tmp_path):
    """A claim file is created empty and its owner written a moment later: another run that read it in between
    took it for stale and computed the same chunk (two threads computed 5 of 4 chunks, seen in CI 2026-12-21)."""
    from rattlejax._ensembles.ensemble import _ChunkStore

    claim = tmp_path / "chunk_00000.claim"
    claim.write_text("")  # created, not yet written
    assert not _ChunkStore(tmp_path, "k", {}).claim(0)
    os.utime(claim, (0, 0))  # left empty by a run that died between the two (1970: older than the grace period)
    assert _ChunkStore(tmp_path, "k", {}).claim(0)
    assert claim.read_text().count(":") == 2  # now this run's claim


# the CLI's tiny sweep has the static configuration of KW (chunks of one member, groups of one): compiled once
CLI_TINY = ["--set", "sweep.grid={eta=[6.0]}", "--set", "sweep.realisations=2", "--set", "sweep.chunk_size=1",
            "--set", "sweep.batch_width=1", "--set", "time.transient=0.5", "--set", "time.duration=1", "--no-progress"]


def test_the_solver_a_study_names_is_the_solver_that_runs(tmp_path):
    from rattlejax._cli.cli import main

    def refuse(name):
        raise ValueError(f"not JSON: {name}")

    def _strict_json(path):
        return json.loads(path.read_text(), parse_constant=refuse)

    runs = {}
    for name in ("tsit5", "bosh3"):  # explicit: kvaerno5 compiles for ~40 s (test_inputs traces it)
        out = tmp_path / name
        assert main(["sweep", "--out", str(out), "--set", f"solver.name={name}"] + CLI_TINY) == 0
        ds = xr.open_dataset(out / "results.nc", engine="scipy")
        assert json.loads(ds.attrs["solver"])["method"] == name
        assert _strict_json(out / "summary.json")["solver"]["method"] == name
        runs[name] = ds.force_rms.values
    assert np.all(np.isfinite(runs["bosh3"]))
    assert not np.array_equal(runs["tsit5"], runs["bosh3"])  # bit-identical before: the name was dropped


def test_ctrl_c_keeps_finished_chunks_prints_one_line_and_exits_130(tmp_path, capsys, monkeypatch):
    import rattlejax._ensembles.ensemble as ensemble
    from rattlejax._cli.cli import main

    real, calls = ensemble._compute_chunk, []

    def ctrl_c_during_the_third_chunk(*args):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt  # where SIGINT lands: in the chunk loop, between two chunks' solves
        return real(*args)

    monkeypatch.setattr(ensemble, "_compute_chunk", ctrl_c_during_the_third_chunk)
    out = tmp_path / "out"
    rc = main(["sweep", "--no-progress", "--out", str(out), "--set", "sweep.grid={eta=[6.0, 7.0, 8.0]}",
               "--set", "sweep.realisations=4", "--set", "sweep.chunk_size=1", "--set", "sweep.batch_width=1", "--set", "time.transient=0.5",
               "--set", "time.duration=1"])
    err = capsys.readouterr().err
    assert rc == 130, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rattlejax: interrupted")
    store = out / "chunks"
    assert sorted(p.name for p in store.glob("chunk_*.npz")) == ["chunk_00000.npz", "chunk_00001.npz"]
    assert "2 of 12 chunks are kept" in lines[0]
    assert not list(store.glob("*.claim"))  # the interrupted chunk's claim is released
    assert not (out / "results.nc").exists()
    monkeypatch.setattr(ensemble, "_compute_chunk", real)  # rerun: resumes, computes only the 10 missing chunks
    assert main(["sweep", "--no-progress", "--out", str(out), "--set", "sweep.grid={eta=[6.0, 7.0, 8.0]}",
                 "--set", "sweep.realisations=4", "--set", "sweep.chunk_size=1", "--set", "sweep.batch_width=1", "--set", "time.transient=0.5",
                 "--set", "time.duration=1"]) == 0
    assert xr.open_dataset(out / "results.nc", engine="scipy").attrs["chunks_computed"] == 10


def test_sigterm_is_an_interrupt_that_keeps_the_chunks(tmp_path, capsys, monkeypatch):
    """What a batch scheduler (or ``timeout``) sends: the run ended at once, with no message and a claim left."""
    import signal

    import rattlejax._ensembles.ensemble as ensemble
    from rattlejax._cli.cli import main

    real, calls = ensemble._compute_chunk, []

    def terminated_during_the_third_chunk(*args):
        calls.append(1)
        if len(calls) == 3:
            os.kill(os.getpid(), signal.SIGTERM)
        return real(*args)

    monkeypatch.setattr(ensemble, "_compute_chunk", terminated_during_the_third_chunk)
    before = signal.getsignal(signal.SIGTERM)
    out = tmp_path / "out"
    rc = main(["sweep", "--out", str(out)] + CLI_TINY + ["--set", "sweep.realisations=4"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 130 and len(err) == 1 and "terminated" not in err[0] and "of 4 chunks are kept" in err[0], err
    assert not list((out / "chunks").glob("*.claim")) and not list((out / "chunks").glob("*.lease"))
    assert signal.getsignal(signal.SIGTERM) is before  # main leaves the process's handler as it found it


def test_an_interrupted_monte_carlo_keeps_its_chunks_and_resumes(tmp_path, capsys, monkeypatch):
    """``rattlejax montecarlo`` with ``[montecarlo] store`` (the built-in study has one): Ctrl-C keeps the finished
    chunks, the rerun computes only the rest, and the result equals an uninterrupted run's."""
    import rattlejax._ensembles.ensemble as ensemble
    from rattlejax._cli.cli import main

    real, calls = ensemble._compute_chunk, []

    def ctrl_c_during_the_third_chunk(*args):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*args)

    args = ["--no-progress", "--set", "montecarlo.n=4", "--set", "montecarlo.chunk_size=1", "--set",
            "montecarlo.batch_width=1", "--set", "time.transient=0.5", "--set", "time.duration=1"]
    monkeypatch.setattr(ensemble, "_compute_chunk", ctrl_c_during_the_third_chunk)
    out = tmp_path / "out"
    assert main(["montecarlo", "--out", str(out), *args]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "2 of 4 chunks are kept" in err[0], err
    assert sorted(p.name for p in (out / "chunks").glob("chunk_*.npz")) == ["chunk_00000.npz", "chunk_00001.npz"]
    monkeypatch.setattr(ensemble, "_compute_chunk", real)
    assert main(["montecarlo", "--out", str(out), *args]) == 0
    assert capsys.readouterr().err.strip().splitlines() == [
        f"rattlejax: resuming: the store {out / 'chunks'} holds 2 of 4 chunks; computing the other 2"]
    whole = tmp_path / "whole"
    assert main(["montecarlo", "--out", str(whole), *args, "--set", "montecarlo.store=other"]) == 0
    with xr.open_dataset(out / "results.nc", engine="scipy") as a, xr.open_dataset(whole / "results.nc",
                                                                                     engine="scipy") as b:
        assert a.attrs["chunks_computed"] == 2 and b.attrs["chunks_computed"] == 4
        same(a, b)


def test_a_store_resumes_on_another_device_count_in_its_own_chunks(tmp_path):
    """The default chunk size follows the device count (whole groups per device), so a store made on one device
    was refused on two ("chunk_size: 8 in the store, 16 now"), though the docs say a store moves between machines.
    A run that does not set chunk_size takes the store's, where its chunks split on the devices it has."""
    from rattlejax._ensembles.ensemble import plan_ensemble

    kw = dict(grid={"eta": [4.0, 8.0, 16.0]}, realisations=8, pitch=KW["pitch"], transient=0.5, duration=1,
              progress=False)
    store = tmp_path / "s"
    first = plan_ensemble(MODEL, devices=1, store=store, **kw)
    assert plan_ensemble(MODEL, devices=2, **kw).chunk_size != first.chunk_size  # the defaults differ
    rj.run_ensemble(MODEL, devices=1, store=store, **kw)
    again = plan_ensemble(MODEL, devices=2, store=store, **kw)
    assert again.chunk_size == first.chunk_size and again.key == first.key
