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
    fig, res = rj.driveline_rattle_figure(periods=20 if quick else 50)
    fig.savefig(out / "driveline_fig2.png", dpi=100)
    return res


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
    # B0 = (T_D0 / r4) (M_z / m2) / P_N = 0.034 T_D0 for the version-2 reduction, but the driveline moves the
    # pinion harder than that reduction (clutch and shaft modes): it takes ~1 N m of drag to hold the wheel
    drags = np.array([0.0, 0.2, 0.5, 1.0] if quick else [0.0, 0.1, 0.2, 0.4, 0.7, 1.0])
    ratio = float(p.base_radius3 / p.base_radius4)

    def drag(model, value):  # the engine's mean torque balances the drag (steady idle speed)
        return rj.set_path(rj.set_path(model, "drag_torque", value), "engine.mean", value * ratio)

    cgs = np.geomspace(1e-3, 1e-1, n) / zeta_of_cg
    for col, mode in enumerate(("always", "contact")):
        for row, (model, xp, xs, yp, ys, xl, yl) in enumerate((
            (rj.GearRattle1DOF(zeta=gear.zeta, eta=gear.eta, nu=gear.nu, amplitudes=gear.amplitudes, z1=gear.z1,
                               stiffness=gear.stiffness, damping_mode=mode),
             "mean_force", b0, "zeta", zetas, "mean load B0 [P_N]", "zeta"),
            (rj.default_driveline(damping_mode=mode), drag, drags, "mesh_damping", cgs,
             "wheel drag T_D0 [N m]", "mesh damping c_g [N s/m]"),
        )):
            t = time.perf_counter()
            rm = rj.regime_map(model, xp, xs, yp, ys, transient_cycles=120 if quick else 240, n_cycles=24 if quick else 48)
            key = f"{'eq7' if row == 0 else 'eq3'}_{mode}"
            res[key] = {"x": xs.tolist(), "y": ys.tolist(), "x_param": xp if isinstance(xp, str) else "drag_torque",
                        "y_param": yp,
                        "impact_class": rm.impact_class.tolist(), "period": rm.period.tolist(),
                        "impact_rate": rm.impact_rate.tolist(), "success": rm.success.tolist(),
                        "wall_s": time.perf_counter() - t}
            # the damping (log-spaced) across, the load or drag up, as every regime map is drawn
            rj.plot_impact_class(rm, ax=axes[row, col], xlabel=yl, ylabel=xl,
                                 title=f"{'Eq. 7 (Fig. 4 data, no pitch errors)' if row == 0 else 'Eq. 3 default'}: "
                                       f"damping {mode!r}")
    fig.savefig(out / "driveline_regimes.png", dpi=100)
    plt.close(fig)
    return res


UNITS = {"clutch.c1": "N m s/rad", "clutch.k1": "N m/rad", "clutch.hysteresis": "N m"}


def clutch_design(out: Path, quick: bool) -> dict:
    """R and dR/dp on the periodic impacting variant: clutch damping c_c1, stiffness k_c1 and friction H_c."""
    m = rj.periodic_rattle_driveline()
    obj = rj.RattleObjective(transient=20, duration=4, rtol=1e-10, atol=1e-13)
    res = {}
    c1 = [0.01, 0.03, 0.1, 0.3] if quick else [0.005, 0.01, 0.015, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3]
    for path, values in (("clutch.c1", np.array(c1)), ("clutch.k1", np.linspace(3.0, 15.0, 4 if quick else 9)),
                         ("clutch.hysteresis", np.linspace(0.0, 0.3, 4 if quick else 9))):
        t = time.perf_counter()
        sw = rj.sensitivity_sweep(m, path, values, objective=obj)
        res[path] = {"values": values.tolist(), "intensity": sw.intensity.tolist(), "gradient": sw.gradient.tolist(),
                     "ok": sw.ok.tolist(), "slope_agrees": sw.slope_check()["point_agrees"].tolist(),
                     "wall_s": time.perf_counter() - t}
    plot_clutch_design(res, out / "clutch_design.png")
    return res


def plot_clutch_design(res: dict, path: Path):
    """R against each clutch parameter, the AD gradient as a short tangent where the curve bears it out
    (``SensitivitySweep.slope_check``: the trapezoid of the gradients against the differences of R, within a
    factor of about 2); elsewhere a cross: an ill-conditioned gradient (aperiodic response, or a rough R at the
    sweep's scale) or a curve the sweep does not resolve."""
    fig, axes = plt.subplots(1, len(res), figsize=(16, 4.5), constrained_layout=True)
    for ax, (name, r) in zip(axes, res.items()):
        v, R, g = (np.asarray(r[k], dtype=float) for k in ("values", "intensity", "gradient"))
        agrees = rj.SensitivitySweep(name, v, R, g, np.asarray(r["ok"], bool)).slope_check()["point_agrees"]
        ax.plot(v, R, "o-", label="R (rattle intensity)")
        rejected = []
        for x, y, d, good in zip(v, R, g, agrees):
            step = 0.15 * (np.min(np.diff(v)) if name != "clutch.c1" else x)
            if good:
                ax.plot([x - step, x + step], [y - d * step, y + d * step], "r-", lw=1.5)
            else:
                ax.plot(x, y, "kx", ms=9)
                rejected.append(abs(d))
        ax.plot([], [], "r-", label="AD gradient dR/dp (tangent), borne out by the curve")
        if rejected:
            ax.plot([], [], "kx", label=f"AD gradient not borne out by the curve (|dR/dp| up to {max(rejected):.0e})")
        if name == "clutch.c1":
            ax.set_xscale("log")
        ax.set(xlabel=f"{name} [{UNITS[name]}]", ylabel="R = RMS alternating mesh force [N]",
               title=f"R against {name} (periodic_rattle_driveline)")
        ax.legend(fontsize=7)
    fig.savefig(path, dpi=100)
    plt.close(fig)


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
    ap.add_argument("--replot", action="store_true", help="redraw clutch_design.png from the saved JSON")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "driveline_rattle.json"
    res = json.loads(path.read_text()) if path.exists() else {}
    if args.replot:
        plot_clutch_design(res["clutch"], args.out / "clutch_design.png")
        return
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
