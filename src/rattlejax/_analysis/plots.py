"""Matplotlib figures for solutions, spectra, bifurcation diagrams and regime maps (labelled axes and units)."""

from __future__ import annotations

import re

import numpy as np


def _figure(*grid, figsize, **kwargs):
    """``(fig, axes)`` on a bare ``matplotlib.figure.Figure`` (``grid`` and ``kwargs`` as for
    ``Figure.subplots``): for figures that only go to a file (no pyplot state; the backend is never switched)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, constrained_layout=True)
    return fig, fig.subplots(*grid, **kwargs)


def _axes(ax, figsize=(8, 4), path=None):
    """``ax``, or new axes: on a pyplot figure, or, when the figure only goes to ``path``, on a bare
    ``matplotlib.figure.Figure`` (no pyplot state, and the library never switches the user's backend)."""
    if ax is not None:
        return ax
    if path is not None:
        return _figure(figsize=figsize)[1]
    import matplotlib.pyplot as plt

    _, ax = plt.subplots(figsize=figsize, constrained_layout=True)
    return ax


def _units(model):
    return ("t*", "f*") if model.is_dimensionless else ("t [s]", "f [Hz]")


def plot_time_history(sol, ax=None, quantity: str = "force", *, t_range=None, mark_impacts: bool = True):
    """Mesh force (``quantity="force"``) or mesh deflection (``"deflection"``) against time, with units on both
    axes (Eq. 7: ``t*``, ``x_st``, ``P_N``; SI models: s, um, N).

    For the deflection the drive flank (0) and the back flank (``-backlash``) are drawn and, with
    ``mark_impacts``, every impact (re-contact of the drive flank, arrival on the back flank, located between
    samples) is marked, so a reader sees whether the window rattles. ``t_range = (t0, t1)`` limits the plot.
    """
    ax = _axes(ax)
    tl, _ = _units(sol.model)
    ts = np.asarray(sol.ts)
    dimensionless = sol.model.is_dimensionless
    keep = np.ones(ts.shape, bool) if t_range is None else (ts >= t_range[0]) & (ts <= t_range[1])
    if quantity == "force":
        ax.plot(ts[keep], np.asarray(sol.mesh_force())[keep], lw=0.6)
        ax.set(xlabel=tl, ylabel="mesh force F / P_N" if dimensionless else "mesh force F [N]", title="Dynamic mesh force")
        return ax
    scale, unit = (1.0, "x_st") if dimensionless else (1e6, "um")
    d = np.asarray(sol.mesh_deflection())
    gap = float(np.asarray(sol.model.backlash_gap))
    ax.plot(ts[keep], d[keep] * scale, lw=0.6)
    for level, name in ((0.0, "drive flank"), (-gap * scale, "back flank")):
        ax.axhline(level, color="k", lw=0.6)
        ax.annotate(name, (0.005, level), xycoords=("axes fraction", "data"), fontsize=7, va="bottom")
    if mark_impacts:
        drive = np.flatnonzero((d[:-1] <= 0) & (d[1:] > 0)) + 1
        back = np.flatnonzero((d[:-1] >= -gap) & (d[1:] < -gap)) + 1
        for idx, marker, label in ((drive, "^", "drive-flank impact"), (back, "v", "back-flank impact")):
            idx = idx[keep[idx]]
            ax.plot(ts[idx], d[idx] * scale, marker, ms=4, ls="none", label=f"{label} ({idx.size})")
        ax.legend(fontsize=7, loc="lower right")
    ax.set(xlabel=tl, ylabel=f"mesh deflection x + e [{unit}]", title="Mesh deflection")
    return ax


def plot_spectrum(f, amplitude, peaks=(), ax=None, model=None, fmax=None, ylabel=None):
    """Log-amplitude spectrum with labelled peaks (from :func:`rattlejax.find_peaks`). ``ylabel`` should name
    the signal and its unit (default: "amplitude", with ``[x_st]`` for an Eq. 7 ``model``)."""
    if ylabel is None:
        ylabel = "amplitude [x_st]" if model is not None and model.is_dimensionless else "amplitude"
    ax = _axes(ax)
    f = np.asarray(f)
    a = np.asarray(amplitude)
    sel = slice(None) if fmax is None else f <= fmax
    ax.semilogy(f[sel], a[sel] + 1e-300, lw=0.8)
    for p in peaks:
        if fmax is None or p.frequency <= fmax:
            ax.annotate(p.label or f"{p.frequency:.4g}", (p.frequency, p.amplitude), fontsize=8,
                        textcoords="offset points", xytext=(0, 4), ha="center")
    ax.set(xlabel=_units(model)[1] if model is not None else "frequency", ylabel=ylabel, title="Amplitude spectrum")
    return ax


def plot_bifurcation(*diagrams, ax=None, component: int | None = None, label: str | None = None, model=None):
    """Poincare samples against the parameter; several diagrams (e.g. continuation up and down) overlay.

    ``model`` (the diagrams' model), given: the axes name the state component and the parameter with its unit, and
    the default component is the mesh coordinate (``psi3`` of a driveline, ``z`` of Eq. 7); without it component 0,
    named ``z``/``dz`` on a two-state (Eq. 7) diagram and by index otherwise (``label`` overrides either)."""
    if component is None:
        component = 2 if model is not None and "psi3" in model.state_names else 0
    if label is None:
        if model is not None:
            name = model.state_names[component]
        else:
            name = ("z", "dz")[component] if diagrams[0].samples.shape[-1] == 2 else f"state {component}"
        if model is not None and name.startswith(("psi", "dpsi")):
            name += " [rad/s]" if name.startswith("d") else " [rad]"
        label = f"{name} (Poincare, once per mesh period)"
    ax = _axes(ax, (8, 5))
    # points one size, marker shapes apart, drawn in order with falling opacity so that a later diagram (e.g. the
    # downward sweep) does not hide an earlier one where they coincide; the legend shows the markers enlarged
    markers = {"independent": ("k", "o"), "continuation-up": ("C0", "o"), "continuation-down": ("C3", "x")}
    for n, d in enumerate(diagrams):
        color, mk = markers.get(d.mode, ("k", "o"))
        x = np.repeat(d.values, d.samples.shape[1])
        ax.plot(x, d.samples[..., component].ravel(), mk, color=color, ms=2.0 if mk == "x" else 1.2,
                alpha=1.0 if n == 0 else 0.6, label=d.mode, linestyle="none")
    xlabel = diagrams[0].param
    if model is not None:
        from .._models.path_units import axis_label

        xlabel = axis_label(xlabel, model.is_dimensionless)
    ax.set(xlabel=xlabel, ylabel=label, title="Bifurcation diagram")
    ax.legend(markerscale=6)
    return ax


def _log_spaced(values) -> bool:
    """Whether sorted grid ``values`` read better on a log axis: positive, at least three, and more evenly spaced
    in ``log v`` than in ``v`` (a geometric grid; or one like 1e-3, 1e-2, 3e-2, 1e-1, which a linear axis squeezes
    into its first cells) over more than a factor of 10 unless exactly geometric."""
    v = np.asarray(values, dtype=float)
    if v.size < 3 or np.any(v <= 0) or np.any(np.diff(v) <= 0):
        return False
    cv = lambda d: float(np.std(d) / np.mean(d))  # noqa: E731  (spread of the spacings)
    lin, log = cv(np.diff(v)), cv(np.diff(np.log(v)))
    return bool(log < lin and (v[-1] / v[0] > 10.0 or log < 1e-6))


def _grid_logs(rm) -> dict:
    """Which axes of a regime map are log-spaced: ``col_log`` (horizontal ``y_param``), ``row_log`` (vertical
    ``x_param``), as :func:`_cells` takes them."""
    return dict(col_log=_log_spaced(np.sort(rm.y_values)), row_log=_log_spaced(np.sort(rm.x_values)))


def _grid_axes(ax, logs: dict) -> None:
    """Log axes where :func:`_grid_logs` found log-spaced values."""
    if logs["col_log"]:
        ax.set_xscale("log")
    if logs["row_log"]:
        ax.set_yscale("log")


def plot_impact_class(rm, ax=None, *, path=None, title: str = "impact class", xlabel: str | None = None,
                      ylabel: str | None = None):
    """The impact class of a :class:`rattlejax.RegimeMap` over its grid: one colour per class of
    ``rattlejax.IMPACT_CLASSES`` (none, single-sided, double-sided; the colour bar names them), failed members
    blank. Horizontal ``rm.y_values``, vertical ``rm.x_values`` (as :func:`plot_regime_map`), each cell centred
    on its grid value (uneven spacing allowed), log axes for log-spaced values.

    Args:
        rm: a :class:`rattlejax.RegimeMap`, arrays of shape ``(len(x_values), len(y_values))``.
        ax: existing axes (default: new axes; with ``path`` on a figure without pyplot, saved there).
        title, xlabel, ylabel: labels (default: the parameters' names).

    Returns:
        The axes.
    """
    import matplotlib

    from .impacts import IMPACT_CLASSES

    ax = _axes(ax, (6, 4.5), path)
    cmap = matplotlib.colormaps["viridis"].resampled(len(IMPACT_CLASSES))
    _category_cells(ax, rm, np.asarray(rm.impact_class), cmap, IMPACT_CLASSES, title,
                    rm.y_param if xlabel is None else xlabel, rm.x_param if ylabel is None else ylabel)
    if path is not None:
        ax.figure.savefig(path, dpi=110)
    return ax


def plot_regime_map(rm, path=None, axes=None, force_unit: str = ""):
    """Three panels over the grid: impact class (:func:`plot_impact_class`), period (mesh periods, one named colour
    per period that occurs; 0 = aperiodic), RMS dynamic force (model units: ``P_N`` for Eq. 7, N for the drivelines). Log-spaced parameters get log axes. With ``path``
    the figure is drawn without pyplot (no backend is switched) and saved; ``axes``: three existing axes;
    ``force_unit`` names the force's unit on its colour bar. Returns the figure."""
    if axes is not None:
        axes = np.asarray(axes).reshape(3)
        fig = axes[0].figure
    elif path is None:
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 3, figsize=(15, 4.2), constrained_layout=True)
    else:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(15, 4.2), constrained_layout=True)
        axes = fig.subplots(1, 3)
    plot_impact_class(rm, ax=axes[0])
    _period_panel(rm, axes[1])
    logs = _grid_logs(rm)
    m = _cells(axes[2], rm.y_values, rm.x_values, np.where(rm.success, rm.rms_force, np.nan), **logs, cmap="magma")
    _grid_axes(axes[2], logs)
    axes[2].set(xlabel=rm.y_param, ylabel=rm.x_param, title="RMS dynamic force")
    fig.colorbar(m, ax=axes[2], label=f"RMS dynamic force [{force_unit}]" if force_unit else None)
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def _period_panel(rm, ax):
    """The period panel of :func:`plot_regime_map`: one colour per period that occurs among the members that
    succeeded, the colour bar naming each (0 as "aperiodic", light grey), failed members blank. A period is a whole number of
    mesh periods, so a continuous colour scale would invent values between them, and a map on which every member
    is aperiodic (all 0) would have a colour bar with no range."""
    import matplotlib

    period = np.asarray(rm.period)
    ok = np.asarray(rm.success, dtype=bool)
    values = np.unique(period[ok]).astype(int) if ok.any() else np.zeros(1, int)
    index = np.where(ok, np.searchsorted(values, np.where(ok, period, values[0])), 0)
    n = values.size
    palette = matplotlib.colormaps["tab10" if n <= 10 else "tab20"]
    colours = palette(np.arange(n) % palette.N)
    colours[values == 0] = matplotlib.colors.to_rgba("lightgrey")  # no period: no hue
    _category_cells(ax, rm, index, matplotlib.colors.ListedColormap(colours),
                    ["aperiodic" if v == 0 else str(v) for v in values], "period [mesh periods] (0 = aperiodic)",
                    rm.y_param, rm.x_param)
    return ax


def _category_cells(ax, rm, index, cmap, names, title: str, xlabel: str, ylabel: str) -> None:
    """Cells of the category ``index`` (ints into ``names``, the grid's shape) of a regime map, one colour of
    ``cmap`` per category, failed members blank, and a colour bar naming the categories."""
    n = len(names)
    logs = _grid_logs(rm)
    data = np.where(rm.success, np.asarray(index, dtype=float), np.nan)
    m = _cells(ax, rm.y_values, rm.x_values, data, **logs, cmap=cmap, vmin=-0.5, vmax=n - 0.5)
    _grid_axes(ax, logs)
    ax.set(xlabel=xlabel, ylabel=ylabel, title=title)
    bar = ax.figure.colorbar(m, ax=ax, ticks=np.arange(n))
    bar.ax.set_yticklabels(list(names))


def cell_edges(values, log: bool) -> np.ndarray:
    """Edges ``(n + 1,)`` of the cells centred on the sorted grid ``values`` ``(n,)``: midpoints between neighbours
    (geometric where ``log``), the outer ones mirrored; a single value gets a cell of +-10 % (+-0.5 at zero). On a
    linear axis a grid of non-negative values (backlash, damping) keeps its first cell at or above 0, so that no
    cell is drawn at negative values the grid does not hold."""
    values = np.asarray(values, dtype=float)
    v = np.log(values) if log else values
    if v.size == 1:
        return values * np.array([0.9, 1.1]) if log or values[0] != 0 else np.array([-0.5, 0.5])
    mid = 0.5 * (v[1:] + v[:-1])
    edges = np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])
    if not log and values[0] >= 0:
        edges[0] = max(edges[0], 0.0)
    return np.exp(edges) if log else edges


def _cells(ax, cols, rows, data, *, col_log: bool = False, row_log: bool = False, **kwargs):
    """``pcolormesh`` of ``data`` ``(len(rows), len(cols))`` with every cell centred on its own column and row value,
    whatever their order (matplotlib's ``"nearest"`` shading misplaces cells of unsorted values and draws nothing
    for a single one) and with geometric midpoints on a log axis."""
    cols, rows = np.asarray(cols, dtype=float), np.asarray(rows, dtype=float)
    ic, ir = np.argsort(cols, kind="stable"), np.argsort(rows, kind="stable")
    return ax.pcolormesh(cell_edges(cols[ic], col_log), cell_edges(rows[ir], row_log),
                         np.asarray(data, dtype=float)[np.ix_(ir, ic)], shading="flat", **kwargs)


def plot_exponent_map(largest, success, eta, zeta, path=None, ax=None, *, row_label: str = "backlash eta [x_st]",
                      col_label: str = "damping ratio zeta", col_log: bool = True, unit: str = "per unit t*",
                      marked=None):
    """Heat map of the largest Lyapunov exponent ``largest`` (shape ``(len(eta), len(zeta))``, per unit ``t*``)
    over backlash ``eta`` (rows) and damping ``zeta`` (columns, log-scaled axis), diverging around 0 (> 0:
    chaotic); members with ``success`` False are left blank. ``row_label``, ``col_label``, ``col_log`` and
    ``unit`` name other axes (a driveline's parameters, exponents in 1/s); ``marked`` (bool, the shape of
    ``largest``) puts a dot on cells, e.g. those chaotic beyond their standard errors. Grid values in any order:
    each cell is drawn centred on its own value (midpoints between neighbours, geometric on a log axis). Returns
    the axes (saved to ``path`` when given, without pyplot)."""
    lam = np.asarray(largest, dtype=float)
    ok = np.asarray(success, dtype=bool)
    rows, cols = np.asarray(eta, dtype=float), np.asarray(zeta, dtype=float)
    col_log = bool(col_log and np.all(cols > 0))
    ax = _axes(ax, (7, 5), path)
    lim = np.nanmax(np.abs(lam[ok])) if ok.any() else 1.0
    lim = lim if lim > 0 else 1.0
    mesh = _cells(ax, cols, rows, np.where(ok, lam, np.nan), col_log=col_log, cmap="RdBu_r", vmin=-lim, vmax=lim)
    label = "lambda_1 (> 0: chaotic)"
    if marked is not None:
        r, c = np.nonzero(np.asarray(marked, dtype=bool) & ok)
        ax.plot(cols[c], rows[r], "k.", ms=4)
        label = "lambda_1 (dots: > 0 by 2 standard errors)"
    if col_log:
        ax.set_xscale("log")
    ax.set(xlabel=col_label, ylabel=row_label, title=f"Largest Lyapunov exponent ({unit})")
    ax.figure.colorbar(mesh, ax=ax, label=label)
    if path is not None:
        ax.figure.savefig(path, dpi=110)
    return ax


def plot_sensitivity_curve(param: str, values, intensity, gradient, ok, ax=None, unit: str = "",
                           force_unit: str = "", trusted=None):
    """Rattle intensity (left axis) and its AD gradient (right axis) against the swept parameter ``param``
    (arrays of shape ``(n,)``; members with ``ok`` False are left out), with ``np.gradient`` of the intensity
    curve as a visual cross-check; ``unit``: the parameter's, ``force_unit``: the intensity's (``N``, ``P_N``).
    ``trusted`` (bool ``(n,)``, e.g. :meth:`rattlejax.SensitivitySweep.slope_check`'s ``point_agrees``): the
    gradients that the curve bears out; the others are drawn as red crosses, clipped to the gradient axis, whose
    range is set by the trusted ones and the curve's slope (an ill-conditioned gradient of 1e10 would otherwise
    flatten every other point to zero). Returns the left axes (the gradient's twin axes share its figure)."""
    ok = np.asarray(ok, dtype=bool)
    trust = ok if trusted is None else ok & np.asarray(trusted, dtype=bool)
    x, y, g, t = np.asarray(values)[ok], np.asarray(intensity)[ok], np.asarray(gradient)[ok], trust[ok]
    order = np.argsort(x, kind="stable")
    x, y, g, t = x[order], y[order], g[order], t[order]
    unit = unit.strip().removeprefix("[").removesuffix("]")  # "N m/rad" or "[N m/rad]"
    ax = _axes(ax, (6.4, 3.8))
    ax.plot(x, y, "o-", color="C0", label="rattle intensity")
    ax.set_xlabel(f"{param} [{unit}]" if unit else param)
    fu = f" [{force_unit}]" if force_unit else ""
    ax.set_ylabel(f"rattle intensity (RMS alternating mesh force){fu}", color="C0")
    ax2 = ax.twinx()
    if t.any():
        ax2.plot(x[t], g[t], "s--", color="C1", label="gradient (AD)")
    shown = [g[t], np.diff(y) / np.diff(x) if x.size > 1 else np.zeros(0)]  # the curve's chords set the scale too
    if ok.sum() > 2:
        slope = np.gradient(y, x)
        ax2.plot(x, slope, ":", color="C2", label="np.gradient of the curve")
        shown.append(slope)
    if not t.all():
        finite = np.concatenate(shown)
        finite = finite[np.isfinite(finite)]
        lo, hi = (finite.min(), finite.max()) if finite.size else (-1.0, 1.0)
        pad = 0.08 * (hi - lo) if hi > lo else 0.5 * max(abs(hi), 1.0)
        lo, hi = lo - pad, hi + pad
        ax2.set_ylim(lo, hi)
        ax2.plot(x[~t], np.clip(np.nan_to_num(g[~t], nan=hi), lo, hi), "x", color="C3", ms=8, mew=2,
                 label=f"gradient (AD) not borne out by the curve ({int((~t).sum())}; clipped)")
    per = f" [{force_unit} per {unit}]" if force_unit and unit else ""
    ax2.set_ylabel(f"d intensity / d {param}{per}", color="C1")
    # one legend for both axes (the intensity's line is on the left one)
    lines = ax.get_lines() + ax2.get_lines()
    ax2.legend(lines, [line.get_label() for line in lines], loc="upper left", fontsize=8)
    return ax


def plot_distributions(samples: dict, exceedance_curves: dict, sizes, convergence: dict, labels: dict,
                       level: float, path=None, axes=None, title: str | None = None):
    """One row per quantity (Monte Carlo members): histogram, exceedance ``P(X > x)`` with its confidence band,
    and the mean with its interval against the number of members.

    Args:
        samples: name -> finite member values, shape ``(n,)``.
        exceedance_curves: name -> ``(x, p, lo, hi)`` (:func:`rattlejax.exceedance`).
        sizes: member counts ``(m,)`` of the convergence column; convergence: name -> ``(m, 3)`` rows
            ``(mean, lo, hi)`` (:func:`rattlejax.mean_ci` of growing prefixes).
        labels: name -> axis label with its unit; level: confidence level of the bands.
        path: save the figure there (drawn without pyplot); axes: an existing ``(len(samples), 3)`` array.
        title: the figure's title (what was sampled, how many members).

    Returns:
        the figure.
    """
    from matplotlib.ticker import FuncFormatter, NullFormatter

    names = list(samples)
    if axes is None:
        size = (13, 3.5 * len(names))
        if path is None:
            import matplotlib.pyplot as plt

            fig, axes = plt.subplots(len(names), 3, figsize=size, squeeze=False, constrained_layout=True)
        else:
            from matplotlib.figure import Figure

            fig = Figure(figsize=size, constrained_layout=True)
            axes = fig.subplots(len(names), 3, squeeze=False)
    axes = np.asarray(axes).reshape(len(names), 3)
    fig = axes[0, 0].figure
    percent = f"{int(level * 100)} %"
    for row, name in enumerate(names):
        x = np.asarray(samples[name])
        hist, exc, conv = axes[row]
        hist.hist(x, bins=max(5, int(np.sqrt(x.size))), color="C0", alpha=0.8)
        hist.set(xlabel=labels[name], ylabel="members")
        v, p, lo, hi = exceedance_curves[name]
        exc.step(v, p, where="post", color="C1")
        exc.fill_between(v, lo, hi, step="post", color="C1", alpha=0.2, label="DKW band")
        exc.set_yscale("log")
        exc.set(xlabel=labels[name], ylabel="P(X > x)")
        exc.legend(fontsize=8)
        c = np.asarray(convergence[name])
        conv.plot(sizes, c[:, 0], "o-", color="C2")
        conv.fill_between(sizes, c[:, 1], c[:, 2], color="C2", alpha=0.25, label=f"{percent} CI")
        conv.set_xscale("log")
        # plain counts (8, 10, 100) instead of 8 x 10^0, and no crowded minor labels
        conv.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        conv.xaxis.set_minor_formatter(NullFormatter())
        # the row's histogram names the quantity in full; the mean's axis keeps the name and unit only (the full
        # label ran into the panel above)
        conv.set(xlabel="realisations N", ylabel="mean " + re.sub(r" \(.*?\)", "", labels[name]))
        conv.legend(fontsize=8)
    if title:
        fig.suptitle(title)
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig


def plot_basin_map(x_values, y_values, label, names, fractions, xlabel: str, ylabel: str, title: str,
                   path=None, ax=None):
    """A basin picture: the grid ``label`` (shape ``(len(x_values), len(y_values))``, attractor index or -1
    for a failed member, grey) coloured by attractor, with a legend of ``names`` and basin ``fractions`` (the
    drawing of :meth:`rattlejax.BasinMap.plot`). Returns the axes (saved to ``path`` without pyplot)."""
    import matplotlib
    from matplotlib.colors import ListedColormap

    ax = _axes(ax, (7, 5), path)
    n = max(len(names), 1)
    colours = matplotlib.colormaps["tab10"](np.arange(n) % 10)
    cmap = ListedColormap(np.vstack([[0.6, 0.6, 0.6, 1.0], colours]))
    _cells(ax, x_values, y_values, np.asarray(label).T + 1, cmap=cmap, vmin=-0.5, vmax=n + 0.5)
    for name, fraction, c in zip(names, fractions, colours):
        ax.plot([], [], "s", color=c, label=f"{name} ({100 * fraction:.1f} %)")
    ax.set(xlabel=xlabel, ylabel=ylabel, title=title)
    ax.legend(loc="upper right", fontsize=8)
    if path is not None:
        ax.figure.savefig(path, dpi=110)
    return ax


def plot_divergence_curve(times, divergence, fit_times, fit_line, exponent: float, stderr: float, title: str,
                          ax=None, path=None, time_label: str = "t"):
    """A mean log divergence ``S(t)`` with its fitted line over the fit range (shaded): the drawing of
    :func:`rattlejax.plot_divergence`. ``fit_times = (t0, t1)``, ``fit_line`` its two values. Returns the axes."""
    ax = _axes(ax, (7, 4), path)
    ax.plot(times, divergence, lw=1.0, label="<ln d(t)>")
    ax.axvspan(fit_times[0], fit_times[1], color="C1", alpha=0.15, label="fit range")
    ax.plot(fit_times, fit_line, "C1--", lw=1.5, label=f"slope {exponent:.4g} +- {stderr:.2g}")
    ax.set(xlabel=time_label, ylabel="mean log separation", title=title)
    ax.legend()
    if path is not None:
        ax.figure.savefig(path, dpi=110)
    return ax


def plot_attractor_counts(values, n_attractors, multistable, fractions, param: str, path=None, axes=None):
    """Two panels against the parameter ``values`` (shape ``(n,)``): the number of attractors (``multistable``
    values marked) and the basin fraction of each attractor kind, stacked (``fractions``: one ``{name:
    fraction}`` per value): the drawing of :meth:`rattlejax.MultistabilityMap.plot`. ``axes``: two existing
    axes; with ``path`` the figure is drawn without pyplot and saved. Returns the axes."""
    if axes is None:
        if path is None:
            import matplotlib.pyplot as plt

            _, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True, constrained_layout=True)
        else:
            axes = _figure(2, 1, figsize=(8, 6), sharex=True)[1]
    ax0, ax1 = axes
    x = np.arange(len(values))
    ax0.bar(x, n_attractors, color=np.where(multistable, "C3", "C0"))
    for k in np.nonzero(multistable)[0]:
        ax0.text(x[k], n_attractors[k], "multistable", ha="center", va="bottom", fontsize=7, rotation=90)
    ax0.set(ylabel="attractors", title=f"Coexisting attractors against {param}")
    names = sorted({n for d in fractions for n in d})
    bottom = np.zeros(len(values))
    for j, name in enumerate(names):
        h = np.array([d.get(name, 0.0) for d in fractions])
        ax1.bar(x, h, bottom=bottom, label=name, color=f"C{j % 10}")
        bottom += h
    ax1.set(ylabel="basin fraction", xlabel=param)
    ax1.set_xticks(x, [f"{v:.4g}" for v in values], rotation=45, fontsize=7)
    ax1.legend(fontsize=7, loc="upper right")
    if path is not None:
        ax0.figure.savefig(path, dpi=110)
    return axes
