"""What each ``rattlejax`` subcommand does with a validated study: compute, then write a dataset, PNG figures and
``summary.json`` into the output folder. Each ``run_*`` returns the summary dict."""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from .study import (StudyError, build_sampler, check_command_keys, check_grid_against_parameters,
                    check_param_against_parameters, quick_subset, values_of)


#: exit code of a run whose members (or solves) failed: results are written, but they are not all results
EXIT_FAILED = 3


@contextlib.contextmanager
def _config():
    """Inside: any ``ValueError`` is a configuration error (the CLI's exit code 2); outside, after the checks, a
    ``ValueError`` is a failure of the run itself."""
    try:
        yield
    except StudyError:
        raise
    except ValueError as exc:
        raise StudyError(str(exc)) from None


def _check_out(out) -> Path:
    """The output folder must be a folder we can create and write into (checked before compute)."""
    from .._validation import check_writable_folder

    try:
        check_writable_folder("--out", out)
    except ValueError as exc:
        raise StudyError(str(exc)) from None
    return Path(out)


def _store_path(out, store, key: str, quick: bool) -> Path | None:
    """The store folder a study names (``key``, under ``--out``), normalised (``--out`` may not exist yet, and
    ``a/../b`` must be checked as ``b``); a ``--quick`` run stores apart (``NAME-quick``), so that the full run
    into the same ``--out`` afterwards is not refused as another run's store."""
    if store is None:
        return None
    if not store.strip():
        raise StudyError(f"{key} = {store!r} is out of range: allowed a folder name (under --out), e.g. \"chunks\"")
    path = Path(os.path.normpath(Path(out) / store))
    root = Path(os.path.normpath(out))
    if path == root or root not in path.parents:  # "." or "..": the store would be --out itself, or lie outside it
        raise StudyError(f"{key} = {store!r} is out of range: allowed a folder name under --out (not --out itself "
                         f"or outside it), e.g. \"chunks\"")
    return path.with_name(path.name + "-quick") if quick else path


def _setup(out) -> Path:
    out = _check_out(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StudyError(f"--out = {str(out)!r} cannot be created: {exc.strerror or exc}") from None
    return out


def _liouville_zeta(model) -> float | None:
    """``zeta`` where the Jacobian's trace is ``-2 zeta`` everywhere (Eq. 7 with damping acting always, one
    scalar ``zeta``), so exponent sums and ``det M`` have a closed form; else None. The dimensional models carry
    a ``zeta`` too, but integrate in seconds (trace ``-2 zeta omega_n``), hence the type test."""
    from .._models.gear_model import GearRattle1DOF

    if isinstance(model, GearRattle1DOF) and model.damping_mode == "always" and np.ndim(model.zeta) == 0:
        return float(model.zeta)
    return None


def _check_memory(what: str, n_bytes: float) -> None:
    from .._validation import host_memory_bytes

    limit = 0.5 * host_memory_bytes()
    if n_bytes > limit:
        raise StudyError(f"{what} needs about {n_bytes / 2**30:.3g} GiB; allowed at most {limit / 2**30:.3g} GiB "
                         f"(half this host's memory)")


def _clean(v):
    """JSON-ready: numpy to Python, non-finite floats to ``None`` (``null``)."""
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, np.ndarray):
        return _clean(v.tolist())
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        v = v.item()
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if v is None or isinstance(v, (bool, int, str)):
        return v
    if hasattr(v, "tolist"):
        return _clean(np.asarray(v).tolist())
    return str(v)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _finish(out: Path, summary: dict, data: dict, label: str, started: float, solver=None, *,
            quick: bool = False) -> dict:
    import jax

    import rattlejax

    # settings is the study as written; quick says that a small version of it ran (fewer values, members and
    # periods: the dataset's coordinates and attributes hold what ran)
    summary = {"study": label, "command": summary.pop("command"), "quick": bool(quick), **summary,
               "wall_s": time.perf_counter() - started,
               "versions": {"rattlejax": rattlejax.__version__, "jax": jax.__version__},
               "machine": platform.platform(), "settings": data}
    if solver is not None:
        summary["solver"] = solver.asdict()
    summary = _clean(summary)
    _write_atomic(out / "summary.json", json.dumps(summary, indent=1, allow_nan=False))
    return summary


def _failures(failed: int, total: int, reasons) -> dict | None:
    """The ``failures`` entry of a summary (``None`` when every member succeeded)."""
    if not failed:
        return None
    return {"failed": int(failed), "total": int(total), "reasons": list(reasons)[:3]}


def _warn_if_no_rattle(summary: dict, without: int | None, total: int) -> None:
    """One stderr line (and ``summary["rattle_warning"]``) when successful members had no impact in their steady
    window: their force numbers measure the mesh damper, not rattle. ``without``: how many such members (None:
    the command does not count impacts)."""
    from .._analysis.metrics import NO_RATTLE_MESSAGE

    if not without:
        return
    text = NO_RATTLE_MESSAGE if total == 1 else f"{without} of {total} members do not rattle: " + NO_RATTLE_MESSAGE.split(": ", 1)[1]
    summary["rattle_warning"] = text
    print(f"rattlejax: warning: {text}", file=sys.stderr)


def _members_without_impacts(ds) -> int:
    """Successful ensemble members with no drive- or back-flank impact in the statistics window."""
    impacts = np.asarray(ds.drive_impacts) + np.asarray(ds.back_impacts)
    return int(np.sum(np.asarray(ds.success, bool) & (impacts == 0)))


def _save_dataset(ds, out: Path, data: dict, name: str = "results") -> str:
    """Write ``ds`` under a temporary name and rename it into place (never a partial file at the final name)."""
    import shutil

    fmt = data.get("output", {}).get("format", "netcdf")
    path = out / (f"{name}.zarr" if fmt == "zarr" else f"{name}.nc")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        if fmt == "zarr":
            # fixed-width strings (state names) have no Zarr v3 specification (zarr warns that other readers may
            # not read them); variable-length strings do
            fixed = [k for k, v in ds.variables.items() if v.dtype.kind == "U"]
            ds = ds.assign_coords({k: ds[k].astype(object) for k in fixed if k in ds.coords})
            ds = ds.assign({k: ds[k].astype(object) for k in fixed if k not in ds.coords})
            ds.to_zarr(tmp, mode="w", consolidated=False)
            if path.exists():
                shutil.rmtree(path)
            os.replace(tmp, path)
        else:
            ds.to_netcdf(tmp, engine="scipy")
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp) if tmp.is_dir() else tmp.unlink()
    return path.name


#: the longest transient and duration of a --quick run (in the study's time unit)
QUICK_SPAN = 2.0


def _time(data, quick, transient=10.0, duration=10.0):
    t = data.get("time", {})
    tr, du = float(t.get("transient", transient)), float(t.get("duration", duration))
    if quick:
        tr, du = min(tr, QUICK_SPAN), min(du, QUICK_SPAN)
    return tr, du, t.get("unit", "excitation")


def _solver(data):
    """The study's :class:`rattlejax.SolverSettings` (``[solver] name, rtol, atol, max_steps, engine``; library defaults
    for what it leaves out)."""
    from .._solver.solve import ENGINES, SOLVERS, SolverSettings
    from .._validation import check_choice

    s = data.get("solver", {})
    with _config():
        # named by their study keys (SolverSettings calls them solver and engine)
        if s.get("name") is not None:
            check_choice("solver.name", s["name"], SOLVERS)
        if s.get("engine") is not None:
            check_choice("solver.engine", s["engine"], ENGINES)
        return SolverSettings().replace(method=s.get("name"), rtol=s.get("rtol"), atol=s.get("atol"),
                                        max_steps=s.get("max_steps"), engine=s.get("engine"))


def run_simulate(data, model, label, out, quick=False, progress=True) -> dict:
    """One solve: time history of the mesh force and deflection, spectrum, metrics."""
    import xarray as xr

    from .._analysis.metrics import solution_metrics
    from .._solver.solve import solve
    from .._analysis.spectrum import amplitude_spectrum, find_peaks, reference_lines

    started = time.perf_counter()
    check_command_keys(data, "simulate")
    tr, du, unit = _time(data, quick, 20.0, 20.0)
    settings = _solver(data)
    spp = int(data.get("time", {}).get("samples_per_period", 512))
    spp = min(spp, 128) if quick else spp
    n = max(16, int(du * spp))
    _check_memory(f"simulate with time.duration = {du:g} and time.samples_per_period = {spp}",
                  8.0 * n * (len(model.state_names) + 4) * 4)
    out = _setup(out)
    sol = solve(model, tr + du, unit=unit, save=n, save_from=tr, solver=settings, on_failure="ignore")
    ts, ys = np.asarray(sol.ts), np.asarray(sol.ys)
    force, defl = np.asarray(sol.mesh_force()), np.asarray(sol.mesh_deflection())
    ok = bool(sol.success)
    ds = xr.Dataset({"state": (("time", "state_name"), ys), "mesh_force": ("time", force),
                     "mesh_deflection": ("time", defl)},
                    coords={"time": ts, "state_name": list(model.state_names)},
                    attrs={"study": label, "solver": json.dumps(settings.asdict()), "success": int(ok)})
    files = [_save_dataset(ds, out, data)]
    peaks = []
    eq7 = model.is_dimensionless
    signal, signal_name = _spectrum_signal(model, ys, defl)
    length = "x_st" if eq7 else "m"
    if ok:  # metrics and spectrum of a failed solve would be computed over NaN samples: left out (null)
        from .._analysis.impacts import IMPACT_CLASSES

        f, a = amplitude_spectrum(signal, ts[1] - ts[0], window="hann")
        # engine orders to E12: with light damping E7, E9 and E11 are among the largest lines (Eq. 7, zeta = 0.01)
        peaks = find_peaks(f, a, lines=reference_lines(model, n_orders=12), n=6)
        metrics = {k: float(v) for k, v in solution_metrics(sol, warn=False).items()}
        metrics["impact_class"] = IMPACT_CLASSES[int(metrics["impact_class"])]
        files.append(_plot_simulate(sol, f, a, peaks, model, out, f"amplitude of {signal_name} [{length}]"))
    else:
        metrics = None
    rate, force = ("1/t*", "P_N") if eq7 else ("1/s", "N")
    # impact_energy_rate: sum of v^2 / 2 over the impacts per unit time (per unit mass)
    units = {"impact_rate": rate, "back_impact_rate": rate, "impact_energy_rate": "x_st^2/t*^3" if eq7 else "m^2/s^3",
             "rms_dynamic_force": force, "rms_elastic_force": force, "rms_damping_force": force,
             "peak_frequency": "f* (cycles per t*)" if eq7 else "Hz", "peak_amplitude": length,
             "dynamic_load_factor": "1 (max |F| / nominal load)" if eq7 else "N (max |F|: no nominal load)"}
    summary = {"command": "simulate", "success": ok, "num_steps": int(sol.num_steps), "metrics": metrics,
               "units": units, "spectrum_of": signal_name,
               "notes": {"impact_rate": "re-contacts on either flank (drive + back) per unit time",
                         "back_impact_rate": "back-flank re-contacts per unit time",
                         "fraction_contact": "fraction of the window's samples with a flank in contact"},
               "peaks": [dict(frequency=p.frequency, amplitude=p.amplitude, label=p.label) for p in peaks],
               "files": files, "failures": _failures(0 if ok else 1, 1, [m.split(": ", 1)[-1] for m in sol.messages()])}
    _warn_if_no_rattle(summary, None if metrics is None else int(not metrics["rattles"]), 1)
    return _finish(out, summary, data, label, started, settings, quick=quick)


def _spectrum_signal(model, ys, deflection) -> tuple[np.ndarray, str]:
    """The signal whose spectrum ``simulate`` shows, and its name: the relative coordinate of the single-DOF gear
    (Eq. 6/7, state 0, the paper's spectra), the mesh deflection of a driveline (whose state 0 is the clutch
    angle)."""
    from .._models.gear_base import _AbstractGear

    if isinstance(model, _AbstractGear):
        return ys[:, 0], model.state_names[0]
    return deflection, "mesh deflection"


def _plot_simulate(sol, f, a, peaks, model, out, ylabel: str) -> str:
    from .._analysis.plots import _figure

    from .._analysis.plots import plot_spectrum, plot_time_history

    fig, axes = _figure(3, 1, figsize=(10, 9))
    plot_time_history(sol, ax=axes[0], quantity="deflection")
    plot_time_history(sol, ax=axes[1], quantity="force")
    plot_spectrum(f, a, peaks, ax=axes[2], model=model, fmax=3.0 / float(model.mesh_period),  # up to 3x mesh
                  ylabel=ylabel)
    fig.savefig(out / "simulate.png", dpi=100)
    return "simulate.png"


def _check_values(model, path: str, values, key: str, param_key: str) -> None:
    """``model`` with ``path = v`` must be valid for every ``v`` in ``values`` (raises a :class:`StudyError`
    naming the study key: ``param_key`` for a path the model does not have, ``key`` for a value out of range)."""
    from .._paths import check_points, get_path

    try:
        get_path(model, path)  # an unknown path is the parameter's fault, not its values'
    except (ValueError, TypeError) as exc:
        raise StudyError(f"{param_key} = {path!r}: {exc}") from None
    try:
        check_points(model, [path], np.reshape(np.asarray(values, dtype=float), (-1, 1)))
    except ValueError as exc:
        raise StudyError(f"{key}: {exc}") from None


def _engine(ds) -> dict:
    """The ensemble engine that ran ``ds``, where auto fell back to diffrax why, the totals of the engine's
    counters over all members (crossings, grazing, redone steps) and what it used of ``[solver]`` (the dataset's
    ``engine_settings``; issue 16)."""
    from .._ensembles.ensemble import ENGINE_COUNTERS

    engine = ds.attrs["engine"]
    totals = {name: int(ds[name].sum()) for name in ENGINE_COUNTERS.get(engine, {}) if name in ds}
    out = {"engine": engine, "engine_reason": ds.attrs.get("engine_reason", ""), "engine_counters": totals}
    settings = json.loads(ds.attrs.get("engine_settings", "{}"))
    if settings:
        out["engine_settings"] = settings
    return out


def _ensemble_failures(ds) -> dict | None:
    from .._ensembles.ensemble import failure_reasons

    return _failures(int(ds.attrs["failed_members"]), int(ds.success.size), failure_reasons(ds))


def run_sweep(data, model, label, out, quick=False, progress=True) -> dict:
    """An ensemble: the cartesian grid of ``[sweep] grid`` times ``realisations`` pitch realisations."""
    from .._analysis.plots import _cells, _figure

    from .._ensembles.ensemble import execute_ensemble, plan_ensemble

    started = time.perf_counter()
    check_command_keys(data, "sweep")
    sw = data.get("sweep", {})
    grid = {k: values_of(v, f"sweep.grid.{k}") for k, v in sw.get("grid", {}).items()}
    check_grid_against_parameters(data, grid, "sweep.grid")
    with _config():  # each path's values under its own key (the ensemble's own check names the parameter only)
        for k, v in grid.items():
            _check_values(model, k, v, f"sweep.grid.{k}", f"sweep.grid.{k}")
    log_axis = lambda v: len(v) > 2 and np.all(v > 0) and np.allclose(np.diff(np.log(v)), np.log(v[1] / v[0]))  # noqa: E731
    logs = {k: log_axis(v) for k, v in grid.items()}  # of the study's values: --quick's share is not evenly spaced
    if quick:
        grid = {k: quick_subset(v, 3) for k, v in grid.items()}
    realisations = int(sw.get("realisations", 0))
    realisations = min(realisations, 2) if quick else realisations
    with _config():
        sampler = build_sampler(data, model)
    if realisations and sampler is None:
        raise StudyError("sweep.realisations > 0 needs [pitch] with kind = uniform, gaussian or iso")
    if not realisations and sampler is not None:
        # as run_ensemble does: a [pitch] section with no realisations would be dropped without a word
        raise StudyError(f"sweep.realisations = 0 but [pitch] has kind = {data['pitch']['kind']!r}: ask for "
                         f"sweep.realisations >= 1, or set pitch.kind = \"none\" for a sweep without pitch deviations")
    tr, du, unit = _time(data, quick)
    settings = _solver(data)
    store = _store_path(out, sw.get("store"), "sweep.store", quick)
    _check_out(out)
    with _config():
        plan = plan_ensemble(model, grid=grid, realisations=realisations, pitch=sampler,
                             seed=int(data.get("pitch", {}).get("seed", 0)), transient=tr, duration=du, unit=unit,
                             solver=settings, chunk_size=sw.get("chunk_size"), progress=progress,
                             store=store,
                             cycles_per_segment=int(sw.get("cycles_per_segment", 12)),
                             n_poincare=int(sw.get("n_poincare", 0)),
                             memory_budget_mb=float(sw.get("memory_budget_mb", 512.0)),
                             batch_width=sw.get("batch_width"))
    out = _setup(out)
    ds = execute_ensemble(plan)
    files = [_save_dataset(ds, out, data)]
    names = list(grid)
    stat = ds.force_rms.mean("realisation") if realisations else ds.force_rms
    fig, ax = _figure(figsize=(7, 4.5))
    force_label = "RMS mesh force " + ("[P_N]" if ds.attrs.get("time_unit_of_model") == "t*" else "[N]")
    # the axes the figure averages over, said in its title (a third grid path is not drawn)
    averaged = [f"{n} ({len(grid[n])} values)" for n in names[2:]]
    averaged += [f"{realisations} pitch realisations"] if realisations else []
    title = "Sweep" + (f": mean over {', '.join(averaged)}" if averaged else "")
    if len(names) == 1:
        ax.plot(stat[names[0]], stat, "o-")
        ax.set(xlabel=names[0], ylabel=force_label, title=title)
        if logs[names[0]]:
            ax.set_xscale("log")
    elif len(names) >= 2:
        s2 = stat
        for extra in names[2:]:
            s2 = s2.mean(extra)
        # cells centred on their grid values in any order, geometric midpoints on a log axis (matplotlib's "auto"
        # shading takes arithmetic midpoints, which squeezes the first cell of a log axis)
        im = _cells(ax, np.asarray(s2[names[1]]), np.asarray(s2[names[0]]), np.asarray(s2), col_log=logs[names[1]],
                    row_log=logs[names[0]])
        fig.colorbar(im, ax=ax, label=force_label)
        ax.set(xlabel=names[1], ylabel=names[0], title=title)
        if logs[names[1]]:
            ax.set_xscale("log")
        if logs[names[0]]:
            ax.set_yscale("log")
    fig.savefig(out / "sweep.png", dpi=100)
    files.append("sweep.png")
    valid = np.asarray(ds.force_rms)[np.isfinite(np.asarray(ds.force_rms))]
    summary = {"command": "sweep", "members": int(ds.success.size), "failed_members": int(ds.attrs["failed_members"]),
               "dims": {k: int(v) for k, v in ds.sizes.items()}, "files": files,
               "force_rms_range": [float(valid.min()), float(valid.max())] if valid.size else None,
               **_engine(ds), "failures": _ensemble_failures(ds)}
    _warn_if_no_rattle(summary, _members_without_impacts(ds), int(ds.success.size))
    return _finish(out, summary, data, label, started, settings, quick=quick)


def run_bifurcation(data, model, label, out, quick=False, progress=True) -> dict:
    """A bifurcation diagram (Poincare samples once per mesh period) against one parameter."""
    from .._analysis.plots import _figure
    import xarray as xr

    from .._analysis.bifurcation import SAMPLES_PER_CYCLE, bifurcation_diagram
    from .._analysis.plots import plot_bifurcation

    started = time.perf_counter()
    check_command_keys(data, "bifurcation")
    b = data.get("bifurcation", {})
    if "param" not in b or "values" not in b:
        raise StudyError("bifurcation needs [bifurcation] param = \"eta\" and values = [...] or {start, stop, num}")
    check_param_against_parameters(data, b["param"], "bifurcation.param")
    values = values_of(b["values"], "bifurcation.values")
    if quick:
        values = quick_subset(values, 4)
    settings = _solver(data)
    mode = b.get("mode", "independent")
    transient_cycles = int(b.get("transient_cycles", 240))
    n_samples = int(b.get("samples", 96))
    if quick:  # a study's own counts are cut too (the built-in one sets both); 48 samples see periods up to 23
        transient_cycles, n_samples = min(transient_cycles, 48), min(n_samples, 48)
    with _config():
        # on the host, before compiling
        _check_values(model, b["param"], values, "bifurcation.values", "bifurcation.param")
    _check_memory(f"bifurcation with {values.size} values and {n_samples} samples",
                  8.0 * values.size * (n_samples * SAMPLES_PER_CYCLE + 1) * len(model.state_names) * 4)
    out = _setup(out)
    res = bifurcation_diagram(model, b["param"], values, mode=mode, transient_cycles=transient_cycles,
                              n_samples=n_samples, solver=settings)
    diagrams = res if isinstance(res, tuple) else (res,)
    fig, ax = _figure(figsize=(8, 5))
    plot_bifurcation(*diagrams, ax=ax, model=model)
    fig.savefig(out / "bifurcation.png", dpi=100)
    p = b["param"]
    attrs = {"solver": json.dumps(settings.asdict()), "bifurcation_mode": mode, "engine": diagrams[0].engine}  # not "mode": scipy's netCDF writer keeps attributes on the file object
    if len(diagrams) == 1:
        d0 = diagrams[0]
        ds = xr.Dataset({"poincare": ((p, "sample", "state_name"), d0.samples), "period": (p, d0.period),
                         "success": (p, d0.success)},
                        coords={p: d0.values, "state_name": list(model.state_names)}, attrs=attrs)
    else:  # continuation: both sweeps, each on the common ascending value axis
        order = [np.argsort(d.values) for d in diagrams]
        ds = xr.Dataset({"poincare": (("direction", p, "sample", "state_name"),
                                      np.stack([d.samples[o] for d, o in zip(diagrams, order)])),
                         "period": (("direction", p), np.stack([d.period[o] for d, o in zip(diagrams, order)])),
                         "success": (("direction", p), np.stack([d.success[o] for d, o in zip(diagrams, order)]))},
                        coords={"direction": ["up", "down"], p: np.sort(values), "state_name": list(model.state_names)},
                        attrs=attrs)
    files = [_save_dataset(ds, out, data), "bifurcation.png"]
    success = np.concatenate([np.asarray(d.success) for d in diagrams])
    d0 = diagrams[0]
    summary = {"command": "bifurcation", "param": p, "mode": mode, "engine": d0.engine, "values": d0.values,
               "period": d0.period, "units": {"period": "mesh periods (0: no period found, -1: the solve failed)"},
               # what ran (settings holds the study as written; --quick keeps 4 values and cuts the counts)
               "ran": {"n_values": int(values.size), "transient_cycles": transient_cycles, "samples": n_samples},
               "success": bool(np.all(success)), "files": files,
               "failures": _failures(int((~success).sum()), success.size, ["solver failed (step limit or non-finite)"])}
    if len(diagrams) == 2:
        summary["values_down"], summary["period_down"] = diagrams[1].values, diagrams[1].period
    _warn_if_no_rattle(summary, None, 0)  # Poincare samples once per mesh period cannot see impacts
    return _finish(out, summary, data, label, started, settings, quick=quick)


def run_lyapunov(data, model, label, out, quick=False, progress=True) -> dict:
    """Lyapunov exponents by tangent-linear propagation (QR), with the running estimate plotted; with ``[lyapunov]
    grid``, a map over one or two parameters (:func:`rattlejax._cli.dynamics_commands.run_lyapunov_map`)."""
    from .._analysis.plots import _figure
    import xarray as xr

    from .._dynamics.lyapunov import lyapunov_spectrum

    started = time.perf_counter()
    check_command_keys(data, "lyapunov")
    ly = data.get("lyapunov", {})
    if "grid" in ly:  # the map form: exponents over one or two parameters
        from .dynamics_commands import run_lyapunov_map

        return run_lyapunov_map(data, model, label, out, quick=quick, progress=progress)
    for key in ("store", "chunk_size"):
        if key in ly:
            raise StudyError(f"lyapunov.{key} is used with lyapunov.grid (a map stored in chunks); one spectrum is "
                             f"one solve: remove lyapunov.{key} or give lyapunov.grid")
    settings = _solver(data)
    duration = float(ly.get("duration", 200))
    transient = float(ly.get("transient", 20))
    if quick:
        duration, transient = min(duration, 2.0), min(transient, 0.5)
    with _config():
        from .._dynamics.lyapunov import _check_smooth_clutch

        _check_smooth_clutch(model)
    n_state = len(model.state_names)
    if ly.get("k", 1) > n_state:
        raise StudyError(f"lyapunov.k = {ly['k']} is out of range: allowed 1 <= lyapunov.k <= {n_state} (the state size)")
    interval = float(ly["interval"]) if "interval" in ly else float(model.mesh_period / model.excitation_period)
    if round(duration / interval) < 10:
        raise StudyError(f"lyapunov.duration = {duration:g} is out of range: allowed lyapunov.duration >= "
                         f"{10 * interval:.4g} excitation periods (10 blocks of re-orthonormalisation intervals)")
    out = _setup(out)
    res = lyapunov_spectrum(model, duration=duration, transient=transient, unit="excitation",
                            k=ly.get("k"), solver=settings,
                            interval=float(ly["interval"]) if "interval" in ly else None)
    running, times = np.asarray(res.running), np.asarray(res.times)
    fig, ax = _figure(figsize=(7, 4))
    final = np.asarray(res.exponents)
    for j in range(running.shape[1]):  # numbered by the final values: early running estimates may cross
        ax.plot(times, running[:, j], label=f"lambda_{j + 1} -> {final[j]:.4g}")
    ax.set(xlabel=f"time after transient [{model.time_unit}]", ylabel=f"running exponent [1/{model.time_unit}]",
           title="Lyapunov exponents (running estimates)")
    ax.legend()
    fig.savefig(out / "lyapunov.png", dpi=100)
    exps = np.asarray(res.exponents)
    k = exps.size
    ds = xr.Dataset({"exponents": ("exponent", exps), "stderr": ("exponent", np.asarray(res.stderr)),
                     "running": (("time", "exponent"), running),
                     "block_exponents": (("block", "exponent"), np.asarray(res.block_exponents))},
                    coords={"exponent": np.arange(1, k + 1), "time": times},
                    attrs={"solver": json.dumps(settings.asdict()), "success": int(bool(res.success)),
                           "time_unit_of_model": model.time_unit, "engine": res.engine})
    files = [_save_dataset(ds, out, data), "lyapunov.png"]
    ok = bool(res.success)
    summary = {"command": "lyapunov", "exponents": exps, "stderr": np.asarray(res.stderr), "sum": float(exps.sum()),
               "engine": res.engine,  # the engine that ran (the study's solver.engine may say "auto")
               "units": {name: f"1/{model.time_unit}" for name in ("exponents", "stderr", "sum")},
               # what ran (settings holds the study as written; --quick shortens the transient and the average)
               "ran": {"transient_excitation_periods": transient, "duration_excitation_periods": duration,
                       "interval_excitation_periods": interval},
               "success": ok, "files": files,
               "failures": _failures(0 if ok else 1, 1, ["an interval's solve failed or gave non-finite values"])}
    zeta = _liouville_zeta(model)
    if zeta is not None and exps.size == 2:
        summary["identity_sum_minus_2zeta"] = float(exps.sum() + 2 * zeta)
    return _finish(out, summary, data, label, started, settings, quick=quick)


def _iso_tolerance(data) -> dict | None:
    """The ISO 1328 class of an ``kind = "iso"`` study in micrometres (the sampler holds model units only): the
    class, each gear's single pitch tolerance ``f_pT`` and the standard deviation on the line of action."""
    import math

    from .._kernels.iso1328 import DEFAULT_SIGMAS_PER_TOLERANCE, single_pitch_tolerance
    from .._models.gear_model import default_gear_pair

    p = data.get("pitch", {})
    if p.get("kind") != "iso":
        return None
    gear, grade = default_gear_pair(), int(p["grade"])
    per = float(p.get("sigmas_per_tolerance", DEFAULT_SIGMAS_PER_TOLERANCE))
    f = {name: single_pitch_tolerance(grade, gear.module * 1e3, 2e3 * r)
         for name, r in (("pinion", gear.reference_radius1), ("wheel", gear.reference_radius2))}
    cos = math.cos(gear.pressure_angle)
    return {"iso1328_class": grade, "f_pT_um": f, "sigmas_per_tolerance": per,
            "pressure_angle_deg": math.degrees(gear.pressure_angle),
            "sigma_um": {name: v / per * cos for name, v in f.items()}}


def run_montecarlo(data, model, label, out, quick=False, progress=True) -> dict:
    """Monte Carlo over pitch deviations (default: ISO class 6, Gaussian) with confidence intervals."""
    from .._ensembles.ensemble import plan_ensemble
    from .._ensembles.montecarlo import monte_carlo

    started = time.perf_counter()
    check_command_keys(data, "montecarlo")
    mc = data.get("montecarlo", {})
    with _config():
        sampler = build_sampler(data, model)
    if sampler is None:
        raise StudyError("montecarlo needs [pitch] with kind = \"iso\", \"gaussian\" or \"uniform\"")
    n = int(mc.get("n", 256))
    n = min(n, 8) if quick else n
    tr, du, unit = _time(data, quick)
    settings = _solver(data)
    seed = int(data.get("pitch", {}).get("seed", 0))
    level = float(mc.get("level", 0.95))
    _check_out(out)
    # finished chunks land in the store as they are done: an interrupted run keeps them and a rerun resumes
    chunks = dict(store=_store_path(out, mc.get("store"), "montecarlo.store", quick), chunk_size=mc.get("chunk_size"),
                  batch_width=mc.get("batch_width"))
    with _config():
        from .._paths import tooth_counts

        z2 = tooth_counts(model)[1]
        if z2 is not None and sampler.z2 != z2:
            raise StudyError(f"the pitch sampler's wheel has {sampler.z2} teeth but the model's has {z2}")
        plan_ensemble(model, realisations=n + (n % 2 if sampler.antithetic else 0), pitch=sampler, seed=seed,
                      transient=tr, duration=du, unit=unit, solver=settings, progress=False, **chunks)
    out = _setup(out)
    report = monte_carlo(model, sampler, n, seed=seed, level=level, transient=tr, duration=du, unit=unit,
                         solver=settings, progress=progress, **chunks)
    files = [_save_dataset(report.dataset, out, data)]
    report.plot(out / "montecarlo.png")  # drawn on a bare Figure (no pyplot)
    files.append("montecarlo.png")
    tolerance = _iso_tolerance(data)
    print(report)
    if tolerance:
        t = tolerance
        print(f"  pitch: ISO 1328-1:2013 class {t['iso1328_class']}, f_pT pinion {t['f_pT_um']['pinion']:.3g} um, "
              f"wheel {t['f_pT_um']['wheel']:.3g} um; sigma on the line of action {t['sigma_um']['pinion']:.3g}, "
              f"{t['sigma_um']['wheel']:.3g} um (f_pT / {t['sigmas_per_tolerance']:g}, cos {t['pressure_angle_deg']:g} deg)")
    summary = {"command": "montecarlo", **report.summary(), **_engine(report.dataset), "files": files,
               "failures": _ensemble_failures(report.dataset)}
    if tolerance:
        summary["pitch_tolerance"] = tolerance
    _warn_if_no_rattle(summary, _members_without_impacts(report.dataset), int(report.dataset.success.size))
    return _finish(out, summary, data, label, started, settings, quick=quick)


def run_sensitivity(data, model, label, out, quick=False, progress=True) -> dict:
    """Gradient with its finite-difference check; optional sweep (plotted) and design (optimiser vs grid)."""
    from .._analysis.plots import _figure

    from .._design.design import grid_search, minimise_rattle
    from .._design.objective import RattleObjective
    from .._paths import get_path
    from .._design.sensitivity import AGREEMENT, plot_sensitivity_sweep, sensitivity, sensitivity_sweep

    started = time.perf_counter()
    check_command_keys(data, "sensitivity")
    se = data.get("sensitivity", {})
    tr, du, _ = _time(data, quick, 20.0, 10.0)
    if quick:
        tr, du = min(tr, 1.0), min(du, 1.0)
    settings = _solver(data)
    if quick:  # plumbing only: tolerances no tighter than the library default (the full study's are for agreement)
        settings = settings.replace(rtol=max(settings.rtol, 1e-8), atol=max(settings.atol, 1e-8))
    params = tuple(se.get("params", ["clutch.k1"]))
    params = params[:1] if quick else params
    with _config():
        objective = RattleObjective(transient=tr, duration=du, rtol=settings.rtol, atol=settings.atol,
                                    solver=settings.method, max_steps=settings.max_steps)
        for p in params + ((se["sweep_param"],) if "sweep_param" in se else ()):
            if not isinstance(p, str):
                raise StudyError(f"sensitivity parameter {p!r} must be a path string, e.g. \"clutch.k1\"")
            get_path(model, p)
    vals = None
    if "sweep_param" in se:
        vals = values_of(se.get("sweep_values", [5.0, 7.5, 10.0]), "sensitivity.sweep_values")
        if quick:
            vals = vals[[0, -1]] if len(vals) > 1 else vals
        with _config():
            _check_values(model, se["sweep_param"], vals, "sensitivity.sweep_values", "sensitivity.sweep_param")
    dparams, bounds = (), []
    if "design_params" in se:
        dparams = tuple(se["design_params"])
        raw = se.get("design_bounds", [])
        if len(raw) != len(dparams) or not all(
                isinstance(b, list) and len(b) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                           and math.isfinite(x) for x in b) and b[0] < b[1] for b in raw):
            raise StudyError(f"sensitivity.design_bounds = {raw!r} is out of range: allowed one [low, high] pair with "
                             f"finite low < high per design parameter ({len(dparams)}: {', '.join(map(str, dparams))})")
        bounds = [tuple(float(x) for x in b) for b in raw]
        with _config():
            for p, (lo, hi) in zip(dparams, bounds):
                _check_values(model, p, [lo, hi], "sensitivity.design_bounds", "sensitivity.design_params")
    out = _setup(out)
    mode = se.get("mode", "auto")
    s = sensitivity(model, params, objective=objective, mode=mode, fd_step=float(se.get("fd_step", 1e-4)))
    # ok: the solves succeeded and the gradient agrees with the central differences within fd_tolerance (--quick
    # runs at the library's default tolerances, which leave a few per cent: its check is plumbing only)
    tol = float(se.get("fd_tolerance", 0.1 if quick else AGREEMENT))
    force = "P_N" if model.is_dimensionless else "N"
    print(s.text(tolerance=tol, unit=force))
    rel = None if s.relative_error is None else float(np.max(np.abs(np.asarray(s.relative_error))))
    agrees = rel is not None and math.isfinite(rel) and rel <= tol
    summary = {"command": "sensitivity", "params": list(params), "mode": s.mode, "value": float(s.value),
               "gradient": s.gradient,
               "finite_difference": s.finite_difference, "relative_error": s.relative_error,
               "fd_tolerance": tol, "solver_ok": bool(s.ok), "ok": bool(s.ok) and agrees,
               "units": {"value": force, "gradient": f"{force} per unit of each parameter (the model's units)"},
               # what ran (settings holds the study as written; --quick shortens the window and loosens the solver)
               "ran": {"transient_excitation_periods": tr, "duration_excitation_periods": du,
                       "rtol": settings.rtol, "atol": settings.atol}}
    if not summary["ok"]:
        summary["check"] = ("a solve failed" if not s.ok else
                            f"the gradient disagrees with the central differences: relative error {rel:.3g} > "
                            f"sensitivity.fd_tolerance = {tol:g}")
    files = []
    if vals is not None:
        sw = sensitivity_sweep(model, se["sweep_param"], vals, objective=objective)
        fig, ax = _figure(figsize=(7, 4.2))
        from .._models.path_units import unit_of

        plot_sensitivity_sweep(sw, ax=ax, force_unit=force, unit=unit_of(sw.param, model.is_dimensionless))
        fig.savefig(out / "sensitivity_sweep.png", dpi=100)
        ds = sw.to_dataset()
        # what ran (the study's settings are in summary.json): the window, the solver, the units
        ds.attrs.update(transient_excitation_periods=tr, duration_excitation_periods=du, rtol=settings.rtol,
                        atol=settings.atol, quick=int(bool(quick)), intensity_units=force)
        files += [_save_dataset(ds, out, data, "sensitivity_sweep"), "sensitivity_sweep.png"]
        slope = sw.slope_check()
        summary["sweep"] = {"param": sw.param, "values": sw.values, "intensity": sw.intensity, "gradient": sw.gradient,
                            "ok": sw.ok, "slope_agrees": slope["point_agrees"]}
        if np.any(sw.ok & ~slope["point_agrees"]):
            bad = sw.values[sw.ok & ~slope["point_agrees"]]
            summary["sweep"]["check"] = (
                f"at {sw.param} = {', '.join(f'{b:.6g}' for b in bad)} the gradient disagrees with the intensity "
                f"curve (trapezoid of the gradient against the intensity difference, SensitivitySweep.slope_check): "
                f"an ill-conditioned gradient (chaos) or a curve the sweep does not resolve; refine the sweep there")
            print(f"rattlejax: sensitivity sweep: {summary['sweep']['check']}", file=sys.stderr)
    if dparams:
        opt = minimise_rattle(model, dparams, bounds, objective=objective, mode=mode,
                              max_iterations=2 if quick else int(se.get("max_iterations", 30)))
        n_grid = 2 if quick else int(se.get("design_grid", 11))
        grid = grid_search(model, dparams, [np.linspace(lo, hi, n_grid) for lo, hi in bounds], objective=objective)
        print("optimiser:", opt)
        print("grid     :", grid)
        summary["design"] = {"params": list(dparams), "bounds": bounds,
                             "optimiser": {"x": opt.x, "value": opt.value, "evaluations": opt.evaluations,
                                           "message": opt.message},
                             "grid": {"x": grid.x, "value": grid.value, "evaluations": grid.evaluations}}
    summary["files"] = files
    # the objective integrates the force without sampling it: one solve of the same window says whether it rattles
    from .._analysis.metrics import solution_metrics
    from .._solver.solve import solve

    check = solve(model, tr + du, unit="excitation", save=max(64, int(du * 1024)), save_from=tr, solver=settings,
                  on_failure="ignore")
    if bool(check.success):
        met = solution_metrics(check, warn=False)
        summary["rattles"] = bool(met["rattles"])
        _warn_if_no_rattle(summary, int(not met["rattles"]), 1)
    finite = math.isfinite(float(s.value))
    summary["failures"] = _failures(0 if finite else 1, 1, ["the rattle intensity is not finite (a solve failed)"])
    return _finish(out, summary, data, label, started, settings, quick=quick)


def run_reproduce(data, model, label, out, quick=False, progress=True) -> dict:
    """The paper's figures (see :func:`rattlejax._analysis.reproduce.reproduce`)."""
    from .._analysis.reproduce import reproduce

    started = time.perf_counter()
    out = _setup(out)
    result = reproduce(out, quick=quick)
    summary = {"command": "reproduce", **_class_names(result)}
    return _finish(out, summary, {}, label, started, quick=quick)


def _class_names(tree):
    """``tree`` with every metrics' ``impact_class`` (a number in the Python results) as its name, as the other
    commands' summaries give it."""
    from .._analysis.impacts import IMPACT_CLASSES

    if isinstance(tree, dict):
        return {k: (IMPACT_CLASSES[int(v)] if k == "impact_class" and isinstance(v, (int, float)) and v == v
                    else _class_names(v)) for k, v in tree.items()}
    if isinstance(tree, list):
        return [_class_names(v) for v in tree]
    return tree


def run_orbits(data, model, label, out, quick=False, progress=True) -> dict:
    """Periodic orbits with Floquet multipliers (:func:`rattlejax._cli.dynamics_commands.run_orbits`)."""
    from .dynamics_commands import run_orbits as run

    return run(data, model, label, out, quick=quick, progress=progress)


def run_basins(data, model, label, out, quick=False, progress=True) -> dict:
    """Basins of attraction and exponents per attractor (:func:`rattlejax._cli.dynamics_commands.run_basins`)."""
    from .dynamics_commands import run_basins as run

    return run(data, model, label, out, quick=quick, progress=progress)


COMMANDS = {
    "simulate": (run_simulate, "paper_fig4"),
    "sweep": (run_sweep, "backlash_damping_sweep"),
    "bifurcation": (run_bifurcation, "fig5_bifurcation"),
    "lyapunov": (run_lyapunov, "lyapunov_paper"),
    "montecarlo": (run_montecarlo, "iso_montecarlo"),
    "sensitivity": (run_sensitivity, "clutch_sensitivity"),
    "reproduce": (run_reproduce, "paper_fig4"),
    "orbits": (run_orbits, "zeta1e-2_orbits"),
    "basins": (run_basins, "zeta1e-2_basins"),
}
