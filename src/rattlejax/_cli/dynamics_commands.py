"""The ``rattlejax orbits`` and ``rattlejax basins`` subcommands and the map form of ``rattlejax lyapunov``: periodic
orbits with their Floquet multipliers (a parameter list, or a continued branch), basins of attraction with the
attractors' exponents, and Lyapunov exponents over a grid of one or two parameters. Same
conventions as :mod:`rattlejax._cli.commands`: the study is checked before anything is compiled or written,
then a dataset, PNG figures and ``summary.json`` go into the output folder."""

from __future__ import annotations

import json
import math
import time

import numpy as np

from .commands import (_check_memory, _check_out, _check_values, _config, _store_path, _failures, _finish, _liouville_zeta, _save_dataset, _setup,
                       _solver, _warn_if_no_rattle)
from .study import (StudyError, check_command_keys, check_grid_against_parameters, check_param_against_parameters,
                    quick_indices, quick_subset, values_of)


def _state_guess(spec, model, key: str, n_values: int | None = None) -> np.ndarray:
    """A state (``[z, dz]``) or, with ``n_values``, one state per value (``[[..], [..]]``)."""
    n = len(model.state_names)
    arr = np.asarray(spec, dtype=float) if isinstance(spec, list) else None
    shapes = [(n,)] + ([(n_values, n)] if n_values else [])
    if arr is None or arr.shape not in shapes or not np.all(np.isfinite(arr)):
        want = " or ".join(str(list(s)) for s in shapes)
        raise StudyError(f"{key} = {spec!r} is out of range: allowed a list of finite numbers of shape {want} "
                         f"(states {', '.join(model.state_names)})")
    return arr


def _no_rattle_count(impact_class, ok) -> int:
    return int(np.sum(np.asarray(ok, bool) & (np.asarray(impact_class) == 0)))


def _liouville_identity(model, liouville):
    """``liouville + 2 zeta`` for Eq. 7 with damping acting always (zero by Liouville's formula), else None."""
    zeta = _liouville_zeta(model)
    return None if zeta is None else np.asarray(liouville) + 2 * zeta


def run_orbits(data, model, label, out, quick=False, progress=True) -> dict:
    """Periodic orbits by shooting with Floquet multipliers: one orbit, a vmapped parameter list
    (``mode = "independent"``), or a continued branch with its bifurcation points (``mode = "continuation"``)."""
    check_command_keys(data, "orbits")
    o = data.get("orbits", {})
    mode = o.get("mode", "independent")
    if mode == "continuation":
        return _run_branch(data, model, label, out, quick)
    started = time.perf_counter()
    for key in ("start", "stop", "step", "diagram"):
        if key in o:
            raise StudyError(f"orbits.{key} is read by orbits.mode = \"continuation\" only; allowed with "
                             f"\"independent\": param, values, period, unit, guess, t0, transient, tol, max_iter, "
                             f"monodromy")
    settings = _solver(data)
    period = float(o.get("period", 1))
    unit = o.get("unit", "excitation")
    param = o.get("param")
    if (param is None) != ("values" not in o):
        raise StudyError("orbits.param and orbits.values go together: give both (a parameter list) or neither")
    values = None
    if param is not None:
        check_param_against_parameters(data, param, "orbits.param")
        values = values_of(o["values"], "orbits.values")
        with _config():
            _check_values(model, param, values, "orbits.values", "orbits.param")
    guess = None
    if "guess" in o:
        # checked against the study's own values, before --quick keeps two of them (and the guesses that go with them)
        guess = _state_guess(o["guess"], model, "orbits.guess", None if values is None else len(values))
    if quick and values is not None:
        keep = quick_indices(values.size, 2)
        values = values[keep]
        guess = guess[keep] if guess is not None and guess.ndim == 2 else guess
    transient = float(o.get("transient", 2 if quick else 20))
    from .._dynamics.orbit_flanks import orbit_flanks
    from .._dynamics.periodic_orbit import periodic_orbit

    kwargs = dict(unit=unit, t0=float(o.get("t0", 0.0)), transient=transient, solver=settings,
                  tol=float(o.get("tol", 1e-8)), max_iter=int(o.get("max_iter", 20)),
                  monodromy=o.get("monodromy", "variational"))
    with _config():  # argument checks of periodic_orbit, before anything is compiled: a dry run on the host
        from .._dynamics.lyapunov import _check_smooth_clutch
        from .._dynamics.periodic_orbit import _check_periodic, _unit_period

        _check_smooth_clutch(model)
        _check_periodic(model, period * float(_unit_period(model, unit)), unit, period)
    out = _setup(out)
    orbit = periodic_orbit(model, period, guess, param=param, values=values, **kwargs)
    flanks = orbit_flanks(model, orbit, solver=settings)
    files = [_save_dataset(_orbits_dataset(model, orbit, flanks, settings, param), out, data)]
    files.append(_plot_orbits(model, orbit, flanks, param, out))
    conv = np.atleast_1d(orbit.converged)
    summary = {"command": "orbits", "mode": mode, "param": param,
               "values": None if values is None else values, "period": np.atleast_1d(orbit.period),
               **_orbit_numbers(model, orbit, flanks), "files": files,
               "failures": _failures(int((~conv).sum()), conv.size,
                                     ["Newton did not converge (no periodic orbit near the guess, or a solve failed)"])}
    summary.update(_orbit_labels(model, kwargs["tol"], summary))
    _warn_if_no_rattle(summary, _no_rattle_count(np.atleast_1d(flanks.impact_class), conv), conv.size)
    return _finish(out, summary, data, label, started, settings, quick=quick)


def _orbit_labels(model, tol: float, summary: dict) -> dict:
    """The ``units`` and ``notes`` entries of an orbits summary: what its numbers are measured in and how the
    less obvious ones are defined (only for the entries ``summary`` has)."""
    time = model.time_unit
    rate, length = f"1/{time}", "x_st" if model.is_dimensionless else "m"
    units = {"period": f"{time} (model time)", "largest_floquet_exponent": rate, "liouville": rate,
             "identity_liouville_plus_2zeta": rate, "drive_margin": length, "back_margin": length,
             "residual": "the state's units (max over its components)", "spectral_radius": "1"}
    notes = {"liouville": "sum of ln |mu| over the multipliers, divided by the period: the flow's mean divergence "
                          "(Liouville's formula); -2 zeta for Eq. 7, where the damping always acts",
             "largest_floquet_exponent": "max ln |mu| / period: > 0 unstable",
             "converged": f"Newton's residual max |P(y0) - y0| <= tol (1 + max |y0|), tol = {tol:g}, and every "
                          "solve succeeded",
             "drive_margin": "max of the backlash coordinate d over the orbit: > 0, the drive flank is hit",
             "back_margin": "max of (-eta - d) over the orbit (-backlash - d for the drivelines): > 0, the back "
                            "flank is hit"}
    return {"units": {k: v for k, v in units.items() if k in summary},
            "notes": {k: v for k, v in notes.items() if k in summary}}


def _orbit_numbers(model, orbit, flanks) -> dict:
    from .._analysis.impacts import IMPACT_CLASSES

    mu = np.atleast_2d(orbit.multipliers)
    conv = np.atleast_1d(orbit.converged)
    lam = np.atleast_2d(orbit.floquet_exponents.real).max(axis=-1)
    nums = {"converged": conv, "stable": np.atleast_1d(orbit.stable),
            "multipliers_real": mu.real, "multipliers_imag": mu.imag,
            "largest_floquet_exponent": np.where(conv, lam, np.nan),
            "liouville": np.atleast_1d(orbit.liouville), "residual": np.atleast_1d(orbit.residual),
            "iterations": np.atleast_1d(orbit.iterations),
            "impact_class": [IMPACT_CLASSES[int(c)] for c in np.atleast_1d(flanks.impact_class)],
            "drive_margin": np.atleast_1d(flanks.drive_margin), "back_margin": np.atleast_1d(flanks.back_margin),
            "y0": np.atleast_2d(orbit.y0)}
    ident = _liouville_identity(model, nums["liouville"])
    if ident is not None:
        nums["identity_liouville_plus_2zeta"] = ident
    return nums


def _orbits_dataset(model, orbit, flanks, settings, param):
    import xarray as xr

    dim = param or "orbit"
    coord = np.atleast_1d(orbit.values) if orbit.values is not None else np.arange(1)
    mu = np.atleast_2d(orbit.multipliers)
    one = lambda a: (dim, np.atleast_1d(np.asarray(a)))
    return xr.Dataset(
        {"y0": ((dim, "state_name"), np.atleast_2d(orbit.y0)),
         "multipliers_real": ((dim, "multiplier"), mu.real), "multipliers_imag": ((dim, "multiplier"), mu.imag),
         "period": one(orbit.period), "residual": one(orbit.residual), "converged": one(orbit.converged.astype(int)),
         "stable": one(np.asarray(orbit.stable).astype(int)), "liouville": one(orbit.liouville),
         "impact_class": one(flanks.impact_class), "drive_margin": one(flanks.drive_margin),
         "back_margin": one(flanks.back_margin),
         "trajectory": ((dim, "sample", "state_name"), np.reshape(flanks.ys, (coord.size,) + flanks.ys.shape[-2:]))},
        coords={dim: coord, "state_name": list(model.state_names), "multiplier": np.arange(1, mu.shape[-1] + 1)},
        attrs={"solver": json.dumps(settings.asdict()), "t0": float(np.atleast_1d(orbit.t0)[0])})


def _plot_orbits(model, orbit, flanks, param, out) -> str:
    from .._analysis.plots import _figure

    mu = np.atleast_2d(orbit.multipliers)
    ys = np.reshape(flanks.ys, (mu.shape[0],) + flanks.ys.shape[-2:])
    conv = np.atleast_1d(orbit.converged)
    vals = np.atleast_1d(orbit.values) if orbit.values is not None else np.zeros(1)
    fig, axes = _figure(1, 3, figsize=(15, 4.5))
    ax = axes[0]
    th = np.linspace(0, 2 * np.pi, 200)
    ax.plot(np.cos(th), np.sin(th), "k-", lw=0.8)
    for k in range(mu.shape[0]):
        if conv[k]:
            ax.plot(mu[k].real, mu[k].imag, "o", label=f"{param} = {vals[k]:.4g}" if param else None)
    ax.set(xlabel="Re mu", ylabel="Im mu", title="Floquet multipliers", aspect="equal")
    if param and conv.any():
        ax.legend(fontsize=7)
    ax = axes[1]
    if param:
        for j in range(mu.shape[1]):
            ax.semilogy(vals[conv], np.abs(mu[conv, j]), "o-", label=f"|mu_{j + 1}|")
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set(xlabel=param, ylabel="|mu|", title="Multiplier moduli")
        ax.legend(fontsize=8)
    else:
        ax.bar(np.arange(1, mu.shape[1] + 1), np.abs(mu[0]), log=True)
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set(xlabel="multiplier", ylabel="|mu|", title="Multiplier moduli", xticks=np.arange(1, mu.shape[1] + 1))
    ax = axes[2]
    for k in range(mu.shape[0]):
        if conv[k]:
            ax.plot(ys[k, :, 0], ys[k, :, 1], lw=0.8)
    gap = np.atleast_1d(np.asarray(model.backlash_gap, dtype=float))
    ax.axvline(0.0, color="k", ls=":", lw=0.8)
    ax.axvline(-float(gap[0]), color="k", ls=":", lw=0.8)
    names = model.state_names
    ax.set(xlabel=names[0], ylabel=names[1], title="Orbits over one period (flanks dotted)")
    fig.savefig(out / "orbits.png", dpi=100)
    return "orbits.png"


def _run_branch(data, model, label, out, quick) -> dict:
    """``mode = "continuation"``: :func:`rattlejax.continue_orbit` from ``start`` to ``stop``, drawn over a
    brute-force bifurcation diagram (``diagram = true``)."""
    from .._analysis.plots import _figure
    import xarray as xr

    from .._dynamics.continuation import continue_orbit, parameter_setter

    started = time.perf_counter()
    o = data["orbits"]
    for key in ("param", "start", "stop", "guess"):
        if key not in o:
            raise StudyError(f"orbits.mode = \"continuation\" needs orbits.{key} (param, start, stop, guess)")
    for key in ("values", "transient", "monodromy"):
        if key in o:
            raise StudyError(f"orbits.{key} is not read by orbits.mode = \"continuation\"; allowed: param, start, "
                             f"stop, step, guess, period, unit, t0, tol, max_iter, diagram, mode")
    settings = _solver(data)
    param, start, stop = o["param"], float(o["start"]), float(o["stop"])
    check_param_against_parameters(data, param, "orbits.param", start=start)
    if start == stop:
        raise StudyError(f"orbits.start = orbits.stop = {start!r}: allowed start != stop")
    step = float(o.get("step", abs(stop - start) / 40))
    if not step > 0:
        raise StudyError(f"orbits.step = {step!r} is out of range: allowed orbits.step > 0")
    if quick:
        stop = start + math.copysign(min(abs(stop - start), 2 * step), stop - start)
    guess = _state_guess(o["guess"], model, "orbits.guess")
    with _config():
        setter = parameter_setter(param)
        from .._paths import check_points

        try:
            check_points(model, [setter], [[start], [stop]])
        except ValueError as exc:
            raise StudyError(f"orbits.start/stop: {exc}") from None
    diagram_on = bool(o.get("diagram", False))
    out = _setup(out)
    branch = continue_orbit(model, param, start, stop, guess, step=step, period=float(o.get("period", 1)),
                            unit=o.get("unit", "excitation"), t0=float(o.get("t0", 0.0)), solver=settings,
                            tol=float(o.get("tol", 1e-8)), max_iter=int(o.get("max_iter", 12)),
                            max_points=8 if quick else 400)
    diagram = None
    if diagram_on:
        from .._analysis.bifurcation import bifurcation_diagram

        grid = np.linspace(min(start, stop), max(start, stop), 3 if quick else 41)
        diagram = bifurcation_diagram(model, setter, grid, transient_cycles=24 if quick else 240,
                                      n_samples=24 if quick else 96, solver=settings)
    fig, ax = _figure(figsize=(8, 5))
    branch.plot(ax=ax, diagram=diagram)
    fig.savefig(out / "branch.png", dpi=100)
    mu = branch.multipliers
    ds = xr.Dataset({"y0": ((param, "state_name"), branch.y0), "multipliers_real": ((param, "multiplier"), mu.real),
                     "multipliers_imag": ((param, "multiplier"), mu.imag), "period": (param, branch.period),
                     "stable": (param, branch.stable.astype(int)), "impact_class": (param, branch.impact_class),
                     "drive_margin": (param, branch.drive_margin), "back_margin": (param, branch.back_margin),
                     "section": ((param, "sample", "state_name"), branch.section)},
                    coords={param: branch.values, "state_name": list(model.state_names),
                            "multiplier": np.arange(1, mu.shape[1] + 1)},
                    attrs={"solver": json.dumps(settings.asdict()), "end": branch.end})
    files = [_save_dataset(ds, out, data), "branch.png"]
    summary = {"command": "orbits", "mode": "continuation", "param": param, "values": branch.values,
               "stable": branch.stable, "spectral_radius": branch.spectral_radius, "liouville": branch.liouville,
               "end": branch.end,
               "bifurcations": [{"kind": b.kind, "value": b.value, "bracket": list(b.bracket),
                                 "multiplier": None if not np.isfinite(b.multiplier) else [b.multiplier.real,
                                                                                           b.multiplier.imag]}
                                for b in branch.bifurcations],
               "files": files, "failures": None}
    ident = _liouville_identity(model, branch.liouville) if param != "zeta" else None
    if ident is not None:
        summary["identity_liouville_plus_2zeta"] = ident
    if param == "zeta":
        summary["identity_liouville_plus_2zeta"] = branch.liouville + 2 * branch.values
    summary.update(_orbit_labels(model, float(o.get("tol", 1e-8)), summary))
    print(branch.summary())
    _warn_if_no_rattle(summary, _no_rattle_count(branch.impact_class, np.ones(len(branch.values), bool)),
                       len(branch.values))
    return _finish(out, summary, data, label, started, settings, quick=quick)


def run_basins(data, model, label, out, quick=False, progress=True) -> dict:
    """Basins of attraction over a grid of initial states (and initial phases), the attractors' periods, impact
    classes and largest Lyapunov exponents with their spread over members and tolerances (on the affine engine:
    over a start shift, :func:`rattlejax.attractor_lyapunov`)."""
    from .._analysis.plots import _figure
    import xarray as xr

    from .._analysis.impacts import IMPACT_CLASSES
    from .._dynamics.attractor_lyapunov import attractor_lyapunov
    from .._dynamics.basins import basins, state_index

    started = time.perf_counter()
    check_command_keys(data, "basins")
    b = data.get("basins", {})
    for key in ("x", "y"):
        if key not in b:
            raise StudyError("basins needs basins.x and basins.y (initial values: a list or {start, stop, num})")
    xs, ys = values_of(b["x"], "basins.x"), values_of(b["y"], "basins.y")
    phases = values_of(b["phases"], "basins.phases") if "phases" in b else None
    names = tuple(model.state_names)
    comps = b.get("components", list(names[:2]))
    if len(comps) != 2 or not all(isinstance(c, (str, int)) and not isinstance(c, bool) for c in comps):
        raise StudyError(f"basins.components = {comps!r}: allowed two state names or indices ({', '.join(names)})")
    try:  # by name or index, as rattlejax.basins takes them
        idx = [state_index(model, f"basins.components[{n}]", c) for n, c in enumerate(comps)]
    except ValueError as exc:
        raise StudyError(str(exc)) from None
    base = _state_guess(b["base_state"], model, "basins.base_state") if "base_state" in b else None
    transient, window = float(b.get("transient", 100)), float(b.get("window", 6))
    n_lyap = int(b.get("lyapunov_members", 4))
    l_dur = float(b.get("lyapunov_duration", 20))
    rtols = tuple(float(r) for r in b.get("lyapunov_rtols", [1e-8, 1e-10]))
    if not rtols or not all(0 < r < 1 for r in rtols):
        raise StudyError(f"basins.lyapunov_rtols = {rtols!r} is out of range: allowed a non-empty list with "
                         f"0 < rtol < 1")
    if quick:
        xs, ys = quick_subset(xs, 3), quick_subset(ys, 3)
        phases = None if phases is None else phases[:2]
        transient, window = min(transient, 10.0), min(window, 3.0)
        n_lyap, l_dur, rtols = min(n_lyap, 1), min(l_dur, 1.0), rtols[:1]
    settings = _solver(data)
    n_members = xs.size * ys.size * (1 if phases is None else phases.size)
    _check_memory(f"basins with {n_members} members", 8.0 * n_members * 64 * 12 * window * len(names) * 4)
    kwargs = dict(components=tuple(idx), base_state=base, phases=phases, transient=transient, window=window,
                  max_period=b.get("max_period"), rtol=settings.rtol, atol=settings.atol,
                  period_rtol=float(b.get("period_rtol", 1e-4)), chunk=int(b.get("chunk", 256)),
                  samples_per_cycle=int(b.get("samples_per_cycle", 32)), max_steps=settings.max_steps,
                  engine=settings.engine)
    with _config():  # the cheap checks of basins() on the host: one member, no solve
        _precheck_basins(model, xs, ys, kwargs)
        if n_lyap:
            from .._dynamics.lyapunov import _check_smooth_clutch

            _check_smooth_clutch(model)
    out = _setup(out)
    bm = basins(model, xs, ys, **kwargs)
    lyap = None
    if n_lyap:
        n_intervals = int(math.ceil(l_dur * float(model.excitation_period) / float(model.mesh_period) - 1e-9))
        lyap = attractor_lyapunov(model, bm, members=n_lyap, duration=l_dur, rtols=rtols,
                                  n_blocks=min(10, max(2, n_intervals // 2)))
    n_att = len(bm.attractors)
    fig, axes = _figure(1, 1 if phases is None else min(len(phases), 4), squeeze=False,
                        figsize=(7 * (1 if phases is None else min(len(phases), 4)), 5))
    for k, ax in enumerate(axes[0]):
        bm.plot(ax=ax, phase=k)
    fig.savefig(out / "basins.png", dpi=100)
    label_dims = ("x", "y") if phases is None else ("phase", "x", "y")
    coords = {"x": xs, "y": ys, "state_name": list(names), "attractor": np.arange(n_att)}
    if phases is not None:
        coords["phase"] = phases
    att = {"attractor_period": ("attractor", [a.period for a in bm.attractors]),
           "attractor_impact_class": ("attractor", [a.impact_class for a in bm.attractors]),
           "attractor_fraction": ("attractor", bm.fractions), "attractor_state": (("attractor", "state_name"),
                                                                                  np.array([a.state for a in bm.attractors]).reshape(n_att, len(names)))}
    if lyap is not None:
        att["lyapunov_mean"] = ("attractor", lyap.mean)
        att["lyapunov_spread_members"] = ("attractor", lyap.spread_members)
        att["lyapunov_spread_tolerance"] = ("attractor", lyap.spread_tolerance)
    ds = xr.Dataset({"label": (label_dims, bm.label), "period": (label_dims, bm.period),
                     "impact_class": (label_dims, bm.impact_class), "success": (label_dims, bm.success.astype(int)),
                     "final": (label_dims + ("state_name",), bm.final),
                     "phase_fraction": (("phase_index", "attractor"), bm.phase_fractions()), **att},
                    coords=coords, attrs={"solver": json.dumps(settings.asdict()), "t_end": bm.t_end,
                                          "components": json.dumps([names[i] for i in idx]), "engine": bm.engine})
    files = [_save_dataset(ds, out, data), "basins.png"]
    attractors = []
    for k, a in enumerate(bm.attractors):
        entry = {"name": a.name, "period_mesh": a.period, "impact_class": IMPACT_CLASSES[a.impact_class],
                 "fraction": a.fraction, "members": a.count, "state": a.state}
        if lyap is not None:
            entry["lyapunov"] = {"mean": lyap.mean[k], "spread_members": lyap.spread_members[k],
                                 "spread_tolerance": lyap.spread_tolerance[k],
                                 "block_stderr": float(np.nanmean(lyap.block_stderr[k])),
                                 "exponents": lyap.exponents[k], "runs": list(lyap.runs), "engine": lyap.engine,
                                 "duration": lyap.duration}
            if lyap.engine == "diffrax":
                entry["lyapunov"]["rtols"] = lyap.rtols
        attractors.append(entry)
    failed = int((bm.label < 0).sum())
    print(bm.summary())
    if lyap is not None:
        print(lyap.summary())
    summary = {"command": "basins", "engine": bm.engine, "grid": [int(xs.size), int(ys.size)],
               "phases": None if phases is None else phases, "components": [names[i] for i in idx],
               "multistable": bm.multistable, "n_attractors": n_att, "fractions": bm.fractions,
               "fractions_sum": float(bm.fractions.sum()) + failed / n_members,
               "phase_fractions": bm.phase_fractions(), "attractors": attractors, "t_end": bm.t_end,
               "files": files, "failures": _failures(failed, n_members, ["solver failed (step limit or non-finite)"])}
    _warn_if_no_rattle(summary, _no_rattle_count(bm.impact_class, bm.success), n_members)
    return _finish(out, summary, data, label, started, settings, quick=quick)


def _precheck_basins(model, xs, ys, kwargs) -> None:
    """The argument checks of :func:`rattlejax.basins` that need no solve, on a copy of the arguments."""
    from .._validation import check_int, check_positive

    n = len(model.state_names)
    i, j = kwargs["components"]
    if i == j:
        raise ValueError(f"basins.components = {[model.state_names[i]] * 2} must name two different state components")
    for key in ("transient", "window", "period_rtol"):
        check_positive(f"basins.{key}", kwargs[key])
    check_int("basins.chunk", kwargs["chunk"], lower=1)
    check_int("basins.samples_per_cycle", kwargs["samples_per_cycle"], lower=2)
    if kwargs["phases"] is not None:
        ph = kwargs["phases"]
        if not np.all((ph >= 0) & (ph < 1)):
            raise ValueError(f"basins.phases = {ph.tolist()} is out of range: allowed 0 <= phase < 1 (excitation "
                             "periods)")
        if kwargs["transient"] < 1:
            raise ValueError(f"basins.transient = {kwargs['transient']!r} is out of range: allowed basins.transient "
                             ">= 1 with basins.phases")
    cycles = float(model.excitation_period) / float(model.mesh_period)
    from .._dynamics.basins import basins_engine

    basins_engine([model], kwargs["engine"], np.zeros(1) if kwargs["phases"] is None else kwargs["phases"], cycles)
    n_cycles = max(4, int(math.ceil(kwargs["window"] * cycles - 1e-9)))
    mp = kwargs["max_period"]
    if mp is not None and 2 * (int(mp) + 1) > n_cycles:
        raise ValueError(f"basins.max_period = {mp} is out of range: allowed basins.max_period <= {n_cycles // 2 - 1} "
                         f"for basins.window = {kwargs['window']:g} excitation periods ({n_cycles} mesh periods)")
    if kwargs["base_state"] is not None and np.shape(kwargs["base_state"]) != (n,):
        raise ValueError(f"basins.base_state must have {n} entries")


#: the largest Lyapunov map a study may ask for (every grid point is validated on the host before compiling)
MAX_MAP_MEMBERS = 100_000


def run_lyapunov_map(data, model, label, out, quick=False, progress=True) -> dict:
    """``rattlejax lyapunov`` with ``[lyapunov] grid``: the exponents over a grid of one or two parameters
    (:func:`rattlejax.lyapunov_map`, on the model's fast engine where it applies), a heat map (two parameters) or a
    curve (one) of the largest exponent, and per member the Liouville check of Eq. 7 when ``k = 2``."""
    from .._analysis.plots import _figure
    import xarray as xr

    from .._dynamics.lyapunov import _map_plan, _run_map, plot_lyapunov_map

    started = time.perf_counter()
    ly = data["lyapunov"]
    if "interval" in ly:
        raise StudyError("lyapunov.interval is not used with lyapunov.grid: a map re-orthonormalises once per mesh "
                         "period; remove one of them")
    spec = ly["grid"]
    if not 1 <= len(spec) <= 2:
        raise StudyError(f"lyapunov.grid = {spec!r}: allowed one or two parameter paths, each with its values")
    grid = {k: values_of(v, f"lyapunov.grid.{k}") for k, v in spec.items()}
    check_grid_against_parameters(data, grid, "lyapunov.grid")
    settings = _solver(data)
    duration, transient = float(ly.get("duration", 50)), float(ly.get("transient", 20))
    if quick:  # three values per path, its first, middle and last
        grid = {k: quick_subset(v, 3) for k, v in grid.items()}
        duration, transient = min(duration, 2.0), min(transient, 0.5)
    k = int(ly.get("k", 1))
    names = tuple(grid)
    n_members = int(np.prod([float(v.size) for v in grid.values()]))
    if n_members > MAX_MAP_MEMBERS:
        raise StudyError(f"lyapunov.grid has {n_members:.4g} members: allowed at most {MAX_MAP_MEMBERS} (every grid "
                         f"point is checked on the host before compiling); split the map into several studies")
    _check_memory(f"a Lyapunov map of {n_members} members", 8.0 * n_members * (k + 1) * len(model.state_names) * 64)
    with _config():  # every grid point, the exponent count, the window and the engine: on the host
        if k > len(model.state_names):
            raise StudyError(f"lyapunov.k = {k} is out of range: allowed 1 <= lyapunov.k <= "
                             f"{len(model.state_names)} (the state size)")
        blocks = round(duration * float(model.excitation_period) / float(model.mesh_period))
        if blocks < 10:
            raise StudyError(f"lyapunov.duration = {duration:g} is out of range: allowed lyapunov.duration >= "
                             f"{10 * float(model.mesh_period / model.excitation_period):.4g} excitation periods "
                             f"(10 blocks of one mesh period)")
        # the library's own checks (grid points, clutch smoothness of every grid value, engine), run once
        _check_out(out)
        plan = _map_plan(model, grid=grid, duration=duration, transient=transient, unit="excitation", k=k,
                         solver=settings, store=_store_path(out, ly.get("store"), "lyapunov.store", quick),
                         chunk_size=ly.get("chunk_size"), progress=progress)
    out = _setup(out)
    res = _run_map(model, plan)
    exps, ok = np.asarray(res.exponents), np.asarray(res.success, bool)
    largest = exps[..., 0]
    dims = names + ("exponent",)
    coords = {**grid, "exponent": np.arange(1, exps.shape[-1] + 1)}
    rate = f"1/{model.time_unit}"
    ds = xr.Dataset({"exponents": (dims, exps, {"units": rate, "long_name": "Lyapunov exponents (largest first)"}),
                     "stderr": (dims, np.asarray(res.stderr), {"units": rate,
                                                               "long_name": "standard error of the block means"}),
                     "success": (names, ok, {"long_name": "the member's solve succeeded"})},
                    coords=coords,
                    attrs={"solver": json.dumps(settings.asdict()), "engine": res.engine,
                           "engine_reason": res.engine_reason or "", "time_unit_of_model": model.time_unit,
                           "duration_excitation_periods": duration, "transient_excitation_periods": transient})
    summary = {"command": "lyapunov", "map": True, "grid": {n: grid[n] for n in names}, "members": n_members,
               "engine": res.engine, "success": bool(ok.all())}
    # chaotic: the largest exponent above zero by more than two standard errors of its block estimate
    se = np.asarray(res.stderr)[..., 0]
    chaotic = ok & (largest - 2 * se > 0)
    summary["largest_exponent"] = {"min": float(np.min(largest[ok])) if ok.any() else None,
                                   "max": float(np.max(largest[ok])) if ok.any() else None}
    summary["chaotic_members"] = int(chaotic.sum())
    ds["chaotic"] = (names, chaotic, {"long_name": "largest exponent > 0 by more than 2 standard errors"})
    zeta = _liouville_zeta(model)
    if zeta is not None and exps.shape[-1] == 2:
        # Liouville's formula: the two exponents of Eq. 7 (damping acting always) sum to -2 zeta, per member
        z = np.broadcast_to(np.meshgrid(*grid.values(), indexing="ij")[names.index("zeta")] if "zeta" in names
                            else zeta, largest.shape)
        identity = np.where(ok, exps.sum(-1) + 2 * z, np.nan)
        ds["identity_sum_minus_2zeta"] = (names, identity, {"units": rate, "long_name": "sum of the exponents + 2 "
                                                            "zeta (Liouville: zero)"})
        summary["identity_sum_minus_2zeta_max_abs"] = float(np.nanmax(np.abs(identity))) if ok.any() else None
    fig, ax = _figure(figsize=(7, 5 if len(names) == 2 else 4))
    if len(names) == 2:
        plot_lyapunov_map(res, ax=ax, grid=grid, unit=rate)
    else:
        values = grid[names[0]]
        ax.errorbar(values, np.where(ok, largest, np.nan), yerr=np.where(ok, 2 * se, np.nan), fmt="o-", capsize=3)
        ax.axhline(0.0, color="0.5", lw=0.8)
        ax.set(xlabel=names[0], ylabel=f"largest exponent [{rate}]",
               title="Largest Lyapunov exponent (> 0: chaotic; bars: 2 standard errors)")
        if values.size > 2 and np.all(values > 0) and values.max() > 10 * values.min():
            ax.set_xscale("log")
    fig.savefig(out / "lyapunov_map.png", dpi=100)
    summary["files"] = [_save_dataset(ds, out, data), "lyapunov_map.png"]
    summary["failures"] = _failures(int((~ok).sum()), n_members,
                                    ["a member's solve failed or gave non-finite values"])
    return _finish(out, summary, data, label, started, settings, quick=quick)


__all__ = ["run_basins", "run_lyapunov_map", "run_orbits"]
