"""The paper's figures from documented calls (``rattlejax reproduce``; ``scripts/paper_analysis.py`` writes them
into ``docs/``):

- Fig. 4: Eq. 7, zeta = 1e-3, eta = 16.6666, uniform pitch deviations: dynamic force and the spectrum of the
  displacement with labelled lines (engine orders, rotational harmonics, mesh frequency);
- zeta = 1e-2: the same without pitch deviations (the paper: steady periodic, two dominant engine lines);
- Fig. 2: the default Eq. 3 driveline: mesh deflection with the flanks and impacts marked, and its spectrum;
- Fig. 3: the three inertia versions of the default driveline reduced to Eq. 7, at zeta = 1e-3, each with the
  reduction's own forcing ``B1 = (T1/r3)/P_N M_z/m1`` (version 2 gives the paper's 0.25932 by construction of
  the default ``T1``; Fig. 4 uses that value directly);
- Fig. 5: bifurcation diagram against eta at zeta = 0.01 (independent runs, and continuation up and down);
- a regime map over eta x zeta (impact class, period, RMS force).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .bifurcation import bifurcation_diagram, regime_map
from .._models.driveline_defaults import DEFAULT_NOMINAL_LOAD, default_driveline_parameters
from .._models.gear_model import PAPER_MESH_FREQUENCY, GearRattle1DOF
from .metrics import solution_metrics
from .plots import plot_bifurcation, plot_regime_map, plot_spectrum, plot_time_history
from .._models.reduction import reduce_to_single_dof
from .._solver.solve import solve
from .spectrum import amplitude_spectrum, find_peaks, reference_lines


def spectrum_case(zeta, pitch_errors, periods=60, transient=20):
    m = GearRattle1DOF.paper_fig4(zeta=zeta, pitch_errors=pitch_errors)
    n = int((periods - transient) * 1024)
    sol = solve(m, periods, unit="excitation", save=n, save_from=transient)
    ts, z = np.asarray(sol.ts), np.asarray(sol.ys[:, 0])
    f, a = amplitude_spectrum(z, ts[1] - ts[0], window="hann")
    lines = reference_lines(m)
    peaks = find_peaks(f, a, lines=lines, n=8)
    metrics = {k: float(v) for k, v in solution_metrics(sol).items()}
    return m, sol, f, a, peaks, metrics


def driveline_rattle_figure(model=None, *, transient: float = 10, periods: float = 50, shown: float = 4):
    """Fig. 2 type figure of a driveline (default: :func:`rattlejax.default_driveline`): the mesh deflection over
    ``shown`` excitation periods after ``transient`` with both flanks and every impact marked, and the spectrum of
    the deflection over ``transient .. periods`` (Hann window, log scale over four decades, engine orders, modes
    and the mesh frequency marked). Returns ``(figure, results)``; ``results`` holds the metrics of the window
    (:func:`rattlejax.solution_metrics`), the impacts per excitation period and the spectrum's peaks.

    ``transient`` and ``periods`` are times in excitation periods from rest: the solve ends at ``periods``, so the
    default window is 40 periods long (10 .. 50); ``shown`` must fit into it."""
    from matplotlib.figure import Figure

    from .._models.driveline_defaults import default_driveline
    from .._validation import check_nonnegative, check_range
    from .impacts import IMPACT_CLASSES, impacts_per_cycle

    check_nonnegative("transient", transient, "excitation periods")
    # the spectrum needs a window of at least one period, and shown must fit into it
    check_range("periods", periods, lower=float(transient) + 1.0, unit="excitation periods")
    check_range("shown", shown, lower=0.0, lower_inclusive=False, upper=float(periods) - float(transient),
                unit="excitation periods")

    m = default_driveline() if model is None else model
    n = int(round((periods - transient) * 2048))
    sol = solve(m, periods, unit="excitation", save=n, save_from=transient, rtol=1e-8, atol=1e-11)
    ts, d = np.asarray(sol.ts), np.asarray(sol.mesh_deflection())
    period = float(m.excitation_period)
    met = solution_metrics(sol)
    counts = impacts_per_cycle(ts, d, float(m.backlash_gap), period)
    fig = Figure(figsize=(12, 8), constrained_layout=True)
    axes = fig.subplots(2, 1)
    plot_time_history(sol, ax=axes[0], quantity="deflection", t_range=(ts[0], ts[0] + shown * period))
    axes[0].set_title(f"{type(m).__name__}: {IMPACT_CLASSES[int(met['impact_class'])]} rattle, "
                      f"{np.mean(counts['drive_impacts']):.1f} drive-flank + {np.mean(counts['back_impacts']):.1f} "
                      f"back-flank impacts per excitation period (after {transient:g} periods)")
    f, a = amplitude_spectrum(d * 1e6, ts[1] - ts[0], window="hann")
    lines = reference_lines(m)
    sel = f <= 1000.0
    top = a[sel].max()
    axes[1].semilogy(f[sel], a[sel], lw=0.8)
    axes[1].set_ylim(top * 1e-4, top * 3)
    for name in ("E1", "E2", "mode1", "mode2", "mesh"):
        axes[1].axvline(lines[name], color="r" if name == "mesh" else "0.6", ls=":", lw=0.8)
        axes[1].text(lines[name], top * 1.5, name, fontsize=7, rotation=90, va="top")
    axes[1].set(xlabel="frequency [Hz]", ylabel="amplitude of the mesh deflection [um]",
                title=f"spectrum over {periods - transient:g} excitation periods (Hann window)")
    at = lambda fr: float(a[np.argmin(np.abs(f - fr))])  # noqa: E731
    results = {
        "metrics": {k: float(v) for k, v in met.items()},
        "impacts_per_excitation_period": {k: v.tolist() for k, v in counts.items()},
        "peaks": [dict(frequency=p.frequency, amplitude_um=p.amplitude, label=p.label)
                  for p in find_peaks(f, a, lines=lines, n=8)],
        "amplitude_at_330_360_390_hz_um": [at(330.0), at(360.0), at(390.0)],
        "window_excitation_periods": [transient, periods],
    }
    return fig, results


def reproduce(folder, quick: bool = False) -> dict:
    """Write the paper-figure PNGs and ``paper_analysis.json`` into ``folder``; return the results dict."""
    from matplotlib.figure import Figure

    DOCS = Path(folder)
    DOCS.mkdir(parents=True, exist_ok=True)
    out = {}
    periods, transient = (12, 4) if quick else (60, 20)
    fig, out["fig2_driveline"] = driveline_rattle_figure(periods=12 if quick else 50, shown=2 if quick else 4)
    fig.savefig(DOCS / "driveline_fig2.png", dpi=100)

    fig = Figure(figsize=(13, 8), constrained_layout=True)
    axes = fig.subplots(2, 2)
    for col, (zeta, pitch) in enumerate(((1e-3, True), (1e-2, False))):
        m, sol, f, a, peaks, metrics = spectrum_case(zeta, pitch, periods, transient)
        plot_time_history(sol, ax=axes[0, col])
        axes[0, col].set_title(f"Dynamic mesh force, zeta = {zeta:g}" + (", pitch deviations" if pitch else ""))
        plot_spectrum(f, a, peaks, ax=axes[1, col], model=m, fmax=0.05, ylabel="amplitude of z")
        axes[1, col].axvline(PAPER_MESH_FREQUENCY, color="r", ls=":", lw=0.8)
        out[f"zeta={zeta:g}"] = {
            "peaks": [dict(frequency=p.frequency, amplitude=p.amplitude, label=p.label) for p in peaks],
            "metrics": metrics,
            "strongest_line": peaks[0].frequency,
            "mesh_line_amplitude_over_strongest": float(a[np.argmin(np.abs(f - PAPER_MESH_FREQUENCY))] / peaks[0].amplitude),
        }
    fig.savefig(DOCS / "paper_fig4_spectra.png", dpi=100)

    # Fig. 3: the three inertia versions of the default driveline reduced to Eq. 7, at zeta = 1e-3
    import equinox as eqx
    import jax.numpy as jnp

    params = default_driveline_parameters()
    fig = Figure(figsize=(13, 9), constrained_layout=True)
    axes = fig.subplots(3, 2)
    out["fig3_versions"] = {}
    for row, version in enumerate((1, 2, 3)):
        red = reduce_to_single_dof(params, version, nominal_load=DEFAULT_NOMINAL_LOAD, bare_gear_inertia=3.0e-4)
        m = eqx.tree_at(lambda q: q.zeta, red.to_dimensionless(), jnp.asarray(1e-3))
        n_per = 6 if quick else 20
        sol = solve(m, n_per, unit="excitation", save=n_per * 400, save_from=n_per // 2, max_steps=5_000_000)
        plot_time_history(sol, ax=axes[row, 0], quantity="deflection")
        plot_time_history(sol, ax=axes[row, 1], quantity="force")
        axes[row, 0].set_title(f"version ({version}): relative displacement, zeta = 1e-3")
        axes[row, 1].set_title(f"version ({version}): dynamic force")
        met = {k: float(v) for k, v in solution_metrics(sol).items()}
        out["fig3_versions"][str(version)] = {"nu": float(m.nu), "eta": float(m.eta), "B1": float(m.amplitudes[0]),
                                              "metrics": met}
    fig.savefig(DOCS / "paper_fig3_versions.png", dpi=100)

    etas = np.linspace(1.0, 25.0, 7 if quick else 17)
    base = GearRattle1DOF.paper_fig4(zeta=0.01, pitch_errors=False)
    t = time.perf_counter()
    ind = bifurcation_diagram(base, "eta", etas, transient_cycles=120 if quick else 240, n_samples=48 if quick else 96)
    up, down = bifurcation_diagram(base, "eta", etas, mode="continuation", transient_cycles=48 if quick else 96,
                                      n_samples=48)
    wall = time.perf_counter() - t
    fig = Figure(figsize=(13, 5), constrained_layout=True)
    axes = fig.subplots(1, 2)
    plot_bifurcation(ind, ax=axes[0])
    axes[0].set_title("Fig. 5 type: independent runs from rest, zeta = 0.01")
    plot_bifurcation(up, down, ax=axes[1])
    axes[1].set_title("continuation up and down, zeta = 0.01")
    fig.savefig(DOCS / "paper_fig5_bifurcation.png", dpi=100)
    out["bifurcation"] = {"eta": etas.tolist(), "period_independent": ind.period.tolist(),
                          "period_up": up.period.tolist(), "period_down": down.period[::-1].tolist(), "wall_s": wall}

    t = time.perf_counter()
    rm = regime_map(base, "eta", np.array([2.0, 8.0, 16.6666, 24.0]), "zeta",
                       np.array([1e-3, 1e-2, 3e-2, 1e-1]), transient_cycles=120 if quick else 240,
                       n_cycles=48)
    out["regime_map"] = {"eta": rm.x_values.tolist(), "zeta": rm.y_values.tolist(), "impact_class": rm.impact_class.tolist(),
                         "period": rm.period.tolist(), "rms_force": rm.rms_force.tolist(), "wall_s": time.perf_counter() - t}
    plot_regime_map(rm, path=DOCS / "paper_regime_map.png", force_unit="P_N")
    (DOCS / "paper_analysis.json").write_text(json.dumps(out, indent=1))
    out["files"] = ["driveline_fig2.png", "paper_fig4_spectra.png", "paper_fig3_versions.png", "paper_fig5_bifurcation.png",
                    "paper_regime_map.png", "paper_analysis.json"]
    return out

