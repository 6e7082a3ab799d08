"""Matplotlib figures for solutions, spectra, bifurcation diagrams and regime maps (labelled axes and units)."""

from __future__ import annotations

import numpy as np


def _axes(ax, figsize=(8, 4), path=None):
    """``ax``, or new axes: on a pyplot figure, or, when the figure only goes to ``path``, on a bare
    ``matplotlib.figure.Figure`` (no pyplot state, and the library never switches the user's backend)."""
    if ax is not None:
        return ax
    if path is not None:
        from matplotlib.figure import Figure

        return Figure(figsize=figsize, constrained_layout=True).subplots()
    import matplotlib.pyplot as plt

    _, ax = plt.subplots(figsize=figsize, constrained_layout=True)
    return ax


def _units(model):
    return ("t*", "f*") if hasattr(model, "nu") else ("t [s]", "f [Hz]")


def _is_dimensionless(model) -> bool:
    return hasattr(model, "nu")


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
    dimensionless = _is_dimensionless(sol.model)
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
        ylabel = "amplitude [x_st]" if model is not None and _is_dimensionless(model) else "amplitude"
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


def plot_bifurcation(*diagrams, ax=None, component: int = 0, label: str = "z (Poincare, once per mesh period)"):
    """Poincare samples against the parameter; several diagrams (e.g. continuation up and down) overlay."""
    ax = _axes(ax, (8, 5))
    markers = {"independent": ("k", "."), "continuation-up": ("C0", "."), "continuation-down": ("C3", "x")}
    for d in diagrams:
        color, mk = markers.get(d.mode, ("k", "."))
        x = np.repeat(d.values, d.samples.shape[1])
        ax.plot(x, d.samples[..., component].ravel(), mk, color=color, ms=1.5, label=d.mode)
    ax.set(xlabel=diagrams[0].param, ylabel=label, title="Bifurcation diagram")
    ax.legend(markerscale=6)
    return ax


def _log_spaced(values) -> bool:
    v = np.asarray(values, dtype=float)
    if v.size < 3 or np.any(v <= 0):
        return False
    r = v[1:] / v[:-1]
    return bool(np.allclose(r, r[0], rtol=1e-6) and abs(r[0] - 1) > 1e-6 and not np.allclose(np.diff(v), v[1] - v[0]))


def plot_regime_map(rm, path=None):
    """Three panels over the grid: impact class, period (mesh periods; 0 = aperiodic), RMS dynamic force
    (model units: ``P_N`` for Eq. 7, N for the drivelines). Log-spaced parameters get log axes. With ``path``
    the figure is drawn without pyplot (no backend is switched) and saved."""
    if path is None:
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 3, figsize=(15, 4.2), constrained_layout=True)
    else:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(15, 4.2), constrained_layout=True)
        axes = fig.subplots(1, 3)
    for ax, data, title, cmap in (
        (axes[0], rm.impact_class, "impact class (0 none, 1 single, 2 double)", "viridis"),
        (axes[1], rm.period, "period [mesh periods] (0 = aperiodic)", "tab20"),
        (axes[2], rm.rms_force, "RMS dynamic force", "magma"),
    ):
        m = ax.pcolormesh(rm.y_values, rm.x_values, np.where(rm.success, data, np.nan), shading="nearest", cmap=cmap)
        if _log_spaced(rm.y_values):
            ax.set_xscale("log")
        if _log_spaced(rm.x_values):
            ax.set_yscale("log")
        ax.set(xlabel=rm.y_param, ylabel=rm.x_param, title=title)
        fig.colorbar(m, ax=ax)
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig
