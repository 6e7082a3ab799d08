"""The built-in default study: the paper's Fig. 4 case (Eq. 7, zeta = 1e-3, eta = 16.6666, uniform pitch
deviations), solved from rest, with a figure and a JSON summary."""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

import jax
import numpy as np

from .._models.gear_model import GearRattle1DOF, PAPER_MESH_FREQUENCY
from .._analysis.impacts import IMPACT_CLASSES, impact_statistics
from .._solver.solve import DEFAULT_SOLVER, solve
from .._analysis.spectrum import amplitude_spectrum


def run_demo(out: str | Path = "rattlejax-demo", *, quick: bool = False, periods: int | None = None) -> dict:
    """Run the default study and write ``fig4.png`` and ``summary.json`` into ``out``. Returns the summary."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    model = GearRattle1DOF.paper_fig4(seed=0)
    n_periods = periods if periods is not None else (6 if quick else 40)
    transient = n_periods // 2
    t_exc = float(model.excitation_period)
    n_save = int(n_periods - transient) * 640
    t_start = time.perf_counter()
    sol = solve(model, n_periods, unit="excitation", save=n_save, save_from=transient, on_failure="warn")
    jax.block_until_ready(sol.ys)
    wall = time.perf_counter() - t_start
    ts = np.asarray(sol.ts)
    z = np.asarray(sol.ys[:, 0])
    force = np.asarray(sol.mesh_force())
    defl = np.asarray(sol.mesh_deflection())
    stats = impact_statistics(ts, defl, np.asarray(sol.mesh_rate()), float(model.backlash_gap))
    f, amp = amplitude_spectrum(z, ts[1] - ts[0])
    peak = float(f[1:][np.argmax(amp[1:])])
    engine_f = 1.0 / t_exc
    summary = {
        "study": "paper Fig. 4: Eq. 7, zeta=1e-3, eta=16.6666, B1=0.25932, B2=B1/4, B0=0, uniform pitch deviations |x_p|<0.5, |x_w|<0.6 (seed 0)",
        "model": {
            "zeta": float(model.zeta), "eta": float(model.eta), "nu": float(model.nu), "z1": model.z1,
            "eps_alpha": float(model.stiffness.eps_alpha), "B": np.asarray(model.amplitudes).tolist(),
        },
        "quick": bool(quick),
        "span_excitation_periods": n_periods,
        "transient_excitation_periods": transient,
        "solver": DEFAULT_SOLVER,
        "rtol": 1e-8,
        "atol": 1e-8,
        "success": bool(sol.success),
        "num_steps": int(sol.num_steps),
        "num_rejected_steps": int(sol.num_rejected_steps),
        "wall_time_s_including_compile": wall,
        "impact_class": IMPACT_CLASSES[int(stats.impact_class)],
        "contact_fractions": {
            "drive_flank": float(1.0 - stats.fraction_gap - stats.fraction_back),
            "gap": float(stats.fraction_gap),
            "back_flank": float(stats.fraction_back),
        },
        "impact_rate_per_unit_t": float(stats.impact_rate),
        "back_impact_rate_per_unit_t": float(stats.back_impact_rate),
        "mesh_force": {"max": float(force.max()), "min": float(force.min()), "rms": float(np.sqrt(np.mean(force**2)))},
        "displacement": {"max": float(z.max()), "min": float(z.min())},
        "spectrum": {
            "peak_relative_frequency": peak,
            "engine_relative_frequency": engine_f,
            "mesh_relative_frequency": PAPER_MESH_FREQUENCY,
        },
        "versions": {"jax": jax.__version__, "python": platform.python_version()},
    }
    _plot(out / "fig4.png", ts, z, force, f, amp, engine_f, float(model.eta))
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    summary["outputs"] = [str(out / "fig4.png"), str(out / "summary.json")]
    return summary


def _plot(path, ts, z, force, f, amp, engine_f, eta):
    from .._analysis.plots import _figure

    fig, axes = _figure(3, 1, figsize=(9, 9))
    axes[0].plot(ts, z, lw=0.6)
    axes[0].axhline(0.0, color="k", lw=0.5)
    axes[0].axhline(-eta, color="r", lw=0.5, ls="--", label="back flank (z = -eta)")
    axes[0].set(xlabel="dimensionless time t*", ylabel="z = x / x_st", title="Relative displacement (Eq. 7)")
    axes[0].legend(loc="upper right")
    axes[1].plot(ts, force, lw=0.6, color="C1")
    axes[1].set(xlabel="dimensionless time t*", ylabel="F / P_N", title="Dynamic mesh force")
    sel = f < 0.05
    axes[2].semilogy(f[sel], amp[sel] + 1e-16, lw=0.8)
    axes[2].axvline(engine_f, color="g", ls=":", label=f"engine order f* = {engine_f:.5f}")
    axes[2].axvline(PAPER_MESH_FREQUENCY, color="r", ls=":", label=f"mesh f* = {PAPER_MESH_FREQUENCY}")
    axes[2].set(xlabel="relative frequency f*", ylabel="amplitude of z", title="Spectrum of z (Hann window)")
    axes[2].legend(loc="upper right")
    fig.savefig(path, dpi=110)
