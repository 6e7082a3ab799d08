"""A persistent XLA compilation cache, so that a second run of the same study does not compile again.

rattlejax's entry points compile large programs (an ensemble's diffrax solve, the affine engine's step loop, a
reverse-mode gradient through a driveline solve): 10-60 s each on a 2-core CPU, often longer than the run. JAX can
keep compiled executables on disk (``jax_compilation_cache_dir``); the key is the program and the compiler flags,
so a changed model structure, size, solver or jax version compiles afresh and never reuses a wrong executable.
Tracing (Python) is not cached: a warm start still traces.

The command line turns the cache on (:func:`enable_compilation_cache` in ``rattlejax._cli.cli.main``); the library
does not change jax's global configuration on import, so a script calls :func:`rattlejax.enable_compilation_cache`
itself. The folder is bounded (``max_size_gb``, least recently used entries evicted) and guarded by a file lock,
so parallel runs (several CLI processes, the test suite's workers, the hosts of a multi-host job sharing a home
folder) read and write it safely.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

#: environment variable: a folder for the cache, or "off" (also "0", "false", "no", "") to keep it off
ENV = "RATTLEJAX_COMPILATION_CACHE"
_OFF = ("off", "0", "false", "no", "")


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/rattlejax/xla`` (``~/.cache/rattlejax/xla`` when ``XDG_CACHE_HOME`` is unset)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "rattlejax" / "xla"


def enable_compilation_cache(path: str | os.PathLike | None = None, *, max_size_gb: float = 4.0,
                             min_compile_time_s: float = 1.0) -> Path | None:
    """Keep compiled XLA executables in ``path`` so later processes skip compiling the same programs.

    Args:
        path: the cache folder. Default: the ``RATTLEJAX_COMPILATION_CACHE`` environment variable when set (a
            folder, or ``off`` to leave the cache off), else :func:`default_cache_dir`. A folder that jax was
            already told to use (``JAX_COMPILATION_CACHE_DIR`` or ``jax.config``) is kept when ``path`` is None.
        max_size_gb: most disk the cache takes (GiB); the least recently used entries go first. Every process
            that writes to the folder should be bounded too (``JAX_COMPILATION_CACHE_MAX_SIZE`` in the
            environment of one that sets only ``JAX_COMPILATION_CACHE_DIR``): see
            :func:`adopt_foreign_entries`.
        min_compile_time_s: only programs that took at least this long to compile are kept.

    Returns:
        the folder in use, or None when the cache is off or the folder cannot be created (a warning says why; a
        run never fails because of its cache).

    Measured (``rattlejax sensitivity --quick``, 2-core CPU): 39 s cold, 20 s warm; the rest is tracing.
    """
    import jax

    if path is None:
        env = os.environ.get(ENV)
        if env is not None and env.strip().lower() in _OFF:
            return None
        current = jax.config.jax_compilation_cache_dir
        if env is None and current:
            return Path(current)
        path = env if env is not None else default_cache_dir()
    folder = Path(path).expanduser()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        warnings.warn(f"compilation cache {str(folder)!r} is not writable ({exc}); compiling without it",
                      stacklevel=2)
        return None
    try:  # the size bound switches on jax's file lock (concurrent processes); it needs the filelock package
        import filelock  # noqa: F401

        adopt_foreign_entries(folder)
        jax.config.update("jax_compilation_cache_max_size", int(max_size_gb * 2**30))
    except ImportError:
        warnings.warn("the filelock package is missing: the compilation cache runs unbounded and unlocked",
                      stacklevel=2)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_time_s))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    return folder


def adopt_foreign_entries(folder: Path) -> int:
    """Give every entry of ``folder`` that has no access-time record one (the oldest possible); returns how many.

    Why: a bounded cache keeps each entry's last access in a ``KEY-atime`` file beside ``KEY-cache``, and before
    every write it reads all of them (jax 0.10.2, ``LRUCache._evict_if_needed``). One entry without its record
    makes every later write of every bounded process fail (a warning each time, nothing more is stored; jax issue
    #39880). Such entries come from a process that uses the folder unbounded (jax's default: no records) and from
    one killed between the two files. Adopted entries are the first to be evicted."""
    adopted = 0
    for entry in folder.glob("*-cache"):
        record = entry.with_name(entry.name[: -len("-cache")] + "-atime")
        if not record.exists():
            try:
                record.write_bytes((0).to_bytes(8, "little"))
                adopted += 1
            except OSError:
                pass
    return adopted
