"""The driveline that rattles (issue 12): Fig. 2 type time history and spectrum, regimes over (mean load or drag,
mesh damping) for both damping models, clutch design on the periodic impacting variant, and the ensemble
sensitivity of the (aperiodic) default.

Writes into ``docs/`` (or ``--out``): ``driveline_fig2.png``, ``driveline_regimes.png``, ``clutch_design.png``,
``driveline_rattle.json``. Usage: ``python scripts/driveline_rattle.py [--quick] [--out docs]`` (about 10 min on
2 cores; ``--quick`` about 3 min).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import rattlejax as rj  # noqa: E402

OUT = Path(__file__).resolve().parent.parent / "docs"


def fig2(out: Path, quick: bool) -> dict:
    """Eq. 3 default: mesh deflection with the flanks and the impacts marked, and the spectrum (Fig. 2 type)."""
    m = rj.default_driveline()
    transient, periods = (10, 20) if quick else (10, 50)
    sol = rj.solve(m, periods, unit="excitation", save=(periods - transient) * 2048, save_from=transient,
                   rtol=1e-8, atol=1e-11)
    ts, d = np.asarray(sol.ts), np.asarray(sol.mesh_deflection())
    gap = float(m.backlash_gap)
    met = rj.solution_metrics(sol)
    T = float(m.excitation_period)
    counts = rj.impacts_per_cycle(ts, d, gap, T)
    fig, axes = plt.subplots(2, 1, figsize=(12, 8), constrained_layout=True)
    show = ts < ts[0] + 4 * T
    ax = axes[0]
    ax.plot((ts[show] - ts[0]) * 1e3, d[show] * 1e6, lw=0.7)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.axhline(-gap * 1e6, color="k", lw=0.8)
    ax.text(0.5, 2, "drive flank", fontsize=8)
    ax.text(0.5, -gap * 1e6 - 6, "back flank", fontsize=8)
    drive_hit = np.flatnonzero((d[:-1] <= 0) & (d[1:] > 0)) + 1
    back_hit = np.flatnonzero((d[:-1] >= -gap) & (d[1:] < -gap)) + 1
    for idx, mk, lab in ((drive_hit, "^", "drive-flank impact"), (back_hit, "v", "back-flank impact")):
        idx = idx[show[idx]]
        ax.plot((ts[idx] - ts[0]) * 1e3, d[idx] * 1e6, mk, ms=5, label=lab)
    ax.set(xlabel=f"time after {transient} excitation periods [ms]", ylabel="mesh deflection r3 psi3 + e [um]",
           title=f"Eq. 3 default driveline: {rj.IMPACT_CLASSES[int(met['impact_class'])]} rattle, "
                 f"{np.mean(counts['drive_impacts']):.1f} drive + {np.mean(counts['back_impacts']):.1f} back-flank "
                 "impacts per excitation period")
    ax.legend(loc="lower right", fontsize=8)
    f, a = rj.amplitude_spectrum(d, ts[1] - ts[0])
    lines = rj.reference_lines(m)
    peaks = rj.find_peaks(f, a, lines=lines, n=8)
    sel = f <= 1000.0
    axes[1].semilogy(f[sel], a[sel] * 1e6, lw=0.8)
    axes[1].set_ylim(a[sel].max() * 1e6 * 1e-4, a[sel].max() * 1e6 * 3)
    for name in ("E1", "E2", "mode1", "mode2", "mesh"):
        axes[1].axvline(lines[name], color="r" if name == "mesh" else "0.6", ls=":", lw=0.8)
        axes[1].text(lines[name], a[sel].max() * 1e6 * 1.5, name, fontsize=7, rotation=90, va="top")
    axes[1].set(xlabel="frequency [Hz]", ylabel="amplitude of the mesh deflection [um]",
                title=f"spectrum over {periods - transient} excitation periods (Hann window)")
    fig.savefig(out / "driveline_fig2.png", dpi=100)
    plt.close(fig)
    at = lambda fr: float(a[np.argmin(np.abs(f - fr))])  # noqa: E731
    return {
        "metrics": {k: float(v) for k, v in met.items()},
        "impacts_per_excitation_period": {k: v.tolist() for k, v in counts.items()},
        "peaks": [dict(frequency=p.frequency, amplitude=p.amplitude, label=p.label) for p in peaks],
        "amplitude_at_330_360_390_hz_um": [at(330) * 1e6, at(360) * 1e6, at(390) * 1e6],
        "window_excitation_periods": [transient, periods],
    }


def regimes(out: Path, quick: bool) -> dict:
    """Impact class over (mean load, damping) for Eq. 7 and (wheel drag, mesh damping) for Eq. 3, both damping
    models: the paper's "lack of contact ... single-sided impacts" needs a mean load."""
    n = 4 if quick else 6
    res = {}
    fig, axes = plt.subplots(2, 2, figsize=(12, 9), constrained_layout=True)
    gear = rj.GearRattle1DOF.paper_fig4(zeta=1e-2, pitch_errors=False)
    b0 = np.linspace(0.0, 0.4, n)
    zetas = np.geomspace(1e-3, 1e-1, n)
    p = rj.default_driveline_parameters()
    zeta_of_cg = float(rj.reduce_to_single_dof(p, 2, nominal_load=rj.DEFAULT_NOMINAL_LOAD).to_dimensionless().zeta) / float(p.mesh_damping)
    drags = np.linspace(0.0, 0.02, n)
    cgs = np.geomspace(1e-3, 1e-1, n) / zeta_of_cg
    for col, mode in enumerate(("always", "contact")):
        for row, (model, xp, xs, yp, ys, xl, yl) in enumerate((
            (rj.GearRattle1DOF(zeta=gear.zeta, eta=gear.eta, nu=gear.nu, amplitudes=gear.amplitudes, z1=gear.z1,
                               stiffness=gear.stiffness, damping_mode=mode),
             "mean_force", b0, "zeta", zetas, "mean load B0 [P_N]", "zeta"),
            (rj.default_driveline(damping_mode=mode), "drag_torque", drags, "mesh_damping", cgs,
             "wheel drag T_D0 [N m]", "mesh damping c_g [N s/m]"),
        )):
            t = time.perf_counter()
            rm = rj.regime_map(model, xp, xs, yp, ys, transient_cycles=120 if quick else 240, n_cycles=24 if quick else 48)
            key = f"{'eq7' if row == 0 else 'eq3'}_{mode}"
            res[key] = {"x": xs.tolist(), "y": ys.tolist(), "x_param": xp, "y_param": yp,
                        "impact_class": rm.impact_class.tolist(), "period": rm.period.tolist(),
                        "impact_rate": rm.impact_rate.tolist(), "success": rm.success.tolist(),
                        "wall_s": time.perf_counter() - t}
            ax = axes[row, col]
            im = ax.pcolormesh(np.arange(n + 1), np.arange(n + 1), rm.impact_class.T, vmin=-0.5, vmax=2.5,
                               cmap=plt.get_cmap("viridis", 3))
            ax.set_xticks(np.arange(n) + 0.5, [f"{v:.3g}" for v in xs], fontsize=7)
            ax.set_yticks(np.arange(n) + 0.5, [f"{v:.3g}" for v in ys], fontsize=7)
            ax.set(xlabel=xl, ylabel=yl + " (log-spaced)",
                   title=f"{'Eq. 7 (Fig. 4 data, no pitch errors)' if row == 0 else 'Eq. 3 default'}: damping {mode!r}")
            cb = fig.colorbar(im, ax=ax, ticks=[0, 1, 2])
            cb.ax.set_yticklabels(rj.IMPACT_CLASSES)
    fig.savefig(out / "driveline_regimes.png", dpi=100)
    plt.close(fig)
    return res


def clutch_design(out: Path, quick: bool) -> dict:
    """R and dR/dp on the periodic impacting variant: clutch damping c_c1 and stiffness k_c1."""
    m = rj.periodic_rattle_driveline()
    obj = rj.RattleObjective(transient=20, duration=4, rtol=1e-10, atol=1e-13)
    res = {}
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.5), constrained_layout=True)
    for ax, (path, values, unit) in zip(axes, (("clutch.c1", np.linspace(0.02, 0.3, 6 if quick else 12), "N m s/rad"),
                                               ("clutch.k1", np.linspace(3.0, 15.0, 4 if quick else 9), "N m/rad"),
                                               ("clutch.hysteresis", np.linspace(0.0, 0.3, 4 if quick else 9), "N m"))):
        t = time.perf_counter()
        sw = rj.sensitivity_sweep(m, path, values, objective=obj)
        res[path] = {"values": values.tolist(), "intensity": sw.intensity.tolist(), "gradient": sw.gradient.tolist(),
                     "ok": sw.ok.tolist(), "wall_s": time.perf_counter() - t}
        ax.plot(values, sw.intensity, "o-", label="R (rattle intensity)")
        step = 0.3 * (values[1] - values[0])
        for v, r, g in zip(values, sw.intensity, sw.gradient):
            ax.plot([v - step, v + step], [r - g * step, r + g * step], "r-", lw=1.5)
        ax.plot([], [], "r-", label="AD gradient dR/dp (tangent)")
        ax.set(xlabel=f"{path} [{unit}]", ylabel="R = RMS alternating mesh force [N]",
               title=f"periodic impacting driveline: R against {path}")
        ax.legend(fontsize=8)
    fig.savefig(out / "clutch_design.png", dpi=100)
    plt.close(fig)
    return res


def ensemble_sensitivity(quick: bool) -> dict:
    """The aperiodic default: per-member AD gradients against the central difference of the ensemble mean, over
    Gaussian pitch deviations (sigma 1 um per tooth, common random numbers); the central difference of the
    ensemble mean with a 5 % step (a 1e-4 step only measures the chaotic noise of each member)."""
    m = rj.default_driveline()
    obj = rj.RattleObjective(transient=10, duration=4, rtol=1e-9, atol=1e-12)
    sampler = rj.PitchSampler("gaussian", 1e-6, 1e-6, 50)
    t = time.perf_counter()
    s = rj.sensitivity(m, ("clutch.k1",), objective=obj, mode="forward", realisations=4 if quick else 12,
                       pitch=sampler, seed=0, fd_step=0.05)
    summ = s.ensemble_summary()
    return {"members": int(summ["members"]), "value_mean": float(np.mean(s.value[s.ok])),
            **{k: np.asarray(v).tolist() for k, v in summ.items() if k != "members"},
            "member_gradients": s.gradient[:, 0].tolist(), "member_fd": s.finite_difference[:, 0].tolist(),
            "wall_s": time.perf_counter() - t}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--only", nargs="*", default=None, help="fig2 regimes clutch ensemble")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "driveline_rattle.json"
    res = json.loads(path.read_text()) if path.exists() else {}
    steps = {"fig2": lambda: fig2(args.out, args.quick), "regimes": lambda: regimes(args.out, args.quick),
             "clutch": lambda: clutch_design(args.out, args.quick), "ensemble": lambda: ensemble_sensitivity(args.quick)}
    for name, fn in steps.items():
        if args.only and name not in args.only:
            continue
        res[name] = fn()
        path.write_text(json.dumps(res, indent=1))  # after every step: nothing computed is lost
        print(name, "done", flush=True)


if __name__ == "__main__":
    main()
