"""The persistent compilation cache: a second process reuses what the first compiled; off and unwritable folders
leave jax's configuration alone."""

import subprocess
import sys
import textwrap
import warnings

import jax

import rattlejax as rj

PROBE = textwrap.dedent("""
    import sys, jax, jax.numpy as jnp
    import rattlejax as rj
    events = []
    jax.monitoring.register_event_listener(lambda name, **kw: events.append(name))
    rj.enable_compilation_cache(sys.argv[1], min_compile_time_s=0.0)
    f = jax.jit(lambda x: jnp.sin(x) @ jnp.cos(x).T + 41.0)
    assert abs(float(f(jnp.ones((3, 3)))[0, 0]) - (41.0 + 3 * jnp.sin(1.0) * jnp.cos(1.0))) < 1e-12
    print("hit" if "/jax/compilation_cache/cache_hits" in events else "miss")
""")


def test_a_second_process_reuses_the_compiled_program(tmp_path):
    folder = tmp_path / "xla"
    run = lambda: subprocess.run([sys.executable, "-c", PROBE, str(folder)], capture_output=True, text=True,  # noqa: E731
                                 check=True).stdout.split()[-1]
    assert run() == "miss"  # an empty folder: compiled, then written
    assert any(p.name.endswith("-cache") for p in folder.iterdir())
    assert run() == "hit"  # the same program in a fresh process: read back, not compiled


def test_an_entry_without_its_access_record_does_not_stop_later_writes(tmp_path):
    """An entry left by an unbounded process (or one killed between its two files) has no ``-atime`` record; jax's
    bounded cache then failed every later write (jax issue #39880). enable_compilation_cache adopts it first."""
    folder = tmp_path / "xla"
    folder.mkdir()
    (folder / "jit_foreign-0123-cache").write_bytes(b"not ours")
    out = subprocess.run([sys.executable, "-c", PROBE, str(folder)], capture_output=True, text=True, check=True)
    assert out.stdout.split()[-1] == "miss"
    assert "Error writing persistent compilation cache" not in out.stderr
    written = [p for p in folder.iterdir() if p.name.endswith("-cache") and "foreign" not in p.name]
    assert written and all(p.with_name(p.name[: -len("-cache")] + "-atime").exists() for p in written)


def test_off_and_unwritable_folders_leave_jax_alone(tmp_path, monkeypatch):
    before = jax.config.jax_compilation_cache_dir
    monkeypatch.setenv("RATTLEJAX_COMPILATION_CACHE", "off")
    assert rj.enable_compilation_cache() is None
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert rj.enable_compilation_cache(blocker / "below") is None
    assert any("not writable" in str(w.message) for w in caught)
    assert jax.config.jax_compilation_cache_dir == before
