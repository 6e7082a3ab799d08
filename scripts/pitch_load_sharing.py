"""Load sharing of pitch errors: the paper's lumped double-contact model against per-pair sharing.

Runs the paper's Fig. 4 case (uniform deviations |x_p| < 0.5, |x_w| < 0.6 x_st, seeds 0 and 1; 10 + 50 excitation
periods at rtol = atol = 1e-8 and 1e-10, since one chaotic trajectory's peak depends on the tolerance) and two Monte Carlo
runs (ISO 1328 class 6 as in ``rattlejax montecarlo iso_montecarlo``, and the Fig. 4 uniform deviations), each
with ``pitch_sharing = "lumped"`` and ``"per_pair"`` on the *same* realisations (same seed), so the difference is
paired member by member. Writes ``docs/pitch_load_sharing.json`` and ``docs/pitch_load_sharing.png``.

Usage: ``python scripts/pitch_load_sharing.py [--n 128] [--quick] [--out DIR]`` (``--quick``: 8 members, a shorter
window, written to ``--out`` only when given).

The Fig. 4 peak is taken from 320 samples per mesh cycle (an impact lasts about ``pi`` in ``t*``, 6 % of a mesh
cycle); ``peak_force_32_per_mesh`` is the same run at the ensembles' 32 samples per mesh cycle alone (the ensembles
also take the extremes between their samples: ``benchmarks/peak_sampling.py``).
"""

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

import rattlejax as rj

DOCS = Path(__file__).resolve().parents[1] / "docs"
FORMS = rj.PITCH_SHARING  # ("lumped", "per_pair")


def fig4_case(seed, sharing, transient, duration, tol, samples_per_mesh=320):
    """One Fig. 4 trajectory (``seed = None``: without pitch deviations), metrics over the steady window."""
    model = rj.GearRattle1DOF.paper_fig4(seed=seed or 0, pitch_errors=seed is not None, pitch_sharing=sharing)
    te = float(model.excitation_period)
    n_mesh = int(round(duration * te / float(model.mesh_period)))
    save = transient + np.arange(1, n_mesh * samples_per_mesh + 1) * (duration / (n_mesh * samples_per_mesh))
    sol = rj.solve(model, transient + duration, unit="excitation", save=save, rtol=tol, atol=tol)
    force = np.asarray(sol.mesh_force())
    metrics = rj.solution_metrics(sol, warn=False)
    coarse = force[samples_per_mesh // 32 - 1 :: samples_per_mesh // 32]  # the ensembles' 32 samples per mesh cycle
    return model, sol, {
        "peak_force": float(np.max(np.abs(force))),
        "peak_force_32_per_mesh": float(np.max(np.abs(coarse))),
        "rms_force": float(np.sqrt(np.mean(force**2))),
        "rattle_intensity": float(np.sqrt(max(np.mean(force**2) - np.mean(force) ** 2, 0.0))),
        "impact_class": str(np.asarray(metrics["impact_class"])),
        "impact_rate": float(metrics["impact_rate"]),
    }


def paired(a, b, level=0.95):
    """Mean relative change ``b / a - 1`` over members with a t interval (members are independent)."""
    ok = np.isfinite(a) & np.isfinite(b)
    r = b[ok] / a[ok] - 1.0
    m, lo, hi = rj.mean_ci(r, level)
    return {"mean": float(m), "ci": [float(lo), float(hi)], "members": int(ok.sum()),
            "share_lower": float(np.mean(r < 0))}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=128, help="Monte Carlo realisations per sampler and form")
    ap.add_argument("--quick", action="store_true", help="8 members, 5 + 5 excitation periods")
    ap.add_argument("--out", type=Path, default=None, help="folder for the JSON and PNG (default docs/, not with --quick)")
    args = ap.parse_args()
    out_dir = args.out if args.out is not None else (None if args.quick else DOCS)
    n = 8 if args.quick else args.n
    transient, duration = (5.0, 5.0) if args.quick else (10.0, 10.0)
    fig4_duration = duration if args.quick else 50.0
    solver = rj.SolverSettings(engine="diffrax")  # the fast engines model the lumped form only
    out = {"settings": {"n": n, "transient_excitation_periods": transient, "duration_excitation_periods": duration,
                        "fig4_duration_excitation_periods": fig4_duration, "level": 0.95,
                        "solver": "tsit5, rtol = atol = 1e-8 (Monte Carlo), 1e-8 and 1e-10 (Fig. 4)"}}
    t_start = time.time()

    # --- the Fig. 4 case: one chaotic trajectory per seed, so at two tolerances (their spread is the noise) ---
    out["fig4"], sols = {}, {}
    keys = ("peak_force", "peak_force_32_per_mesh", "rms_force", "rattle_intensity")
    for seed in (0, 1):
        entry = {}
        for tol in (1e-8, 1e-10):
            row = {}
            for form in FORMS:
                model, sol, q = fig4_case(seed, form, transient, fig4_duration, tol)
                row[form] = q
                if tol == 1e-10:
                    sols[(seed, form)] = (model, sol)
            row["change"] = {k: row["per_pair"][k] / row["lumped"][k] - 1.0 for k in keys}
            entry[f"rtol{tol:g}"] = row
            print(f"Fig. 4 seed {seed}, rtol {tol:g}: " + ", ".join(
                f"{k} {row['lumped'][k]:.4g} -> {row['per_pair'][k]:.4g} ({100 * row['change'][k]:+.1f} %)"
                for k in keys), flush=True)
        out["fig4"][f"seed{seed}"] = entry
    out["fig4"]["no_pitch_errors"] = {f"rtol{tol:g}": fig4_case(None, "lumped", transient, fig4_duration, tol)[2]
                                      for tol in (1e-8, 1e-10)}
    print("Fig. 4 without pitch deviations: " + ", ".join(
        f"{tol}: peak {q['peak_force']:.4g}, rms {q['rms_force']:.4g}"
        for tol, q in out["fig4"]["no_pitch_errors"].items()), flush=True)

    # --- Monte Carlo on the same realisations ----------------------------------------------------------------
    gear = rj.default_gear_pair()
    samplers = {
        "iso_class6": rj.iso_pitch_sampler(6, gear, length_unit=rj.DEFAULT_NOMINAL_LOAD / 1e8),
        "fig4_uniform": rj.PitchSampler("uniform", 0.5, 0.6, gear.z2),
    }
    out["montecarlo"], mc_q = {}, {}
    # the error-free model through the same pipeline (zero-spread sampler: every member is the same trajectory)
    free = rj.monte_carlo(rj.GearRattle1DOF.paper_fig4(pitch_errors=False), rj.PitchSampler("uniform", 0.0, 0.0, gear.z2),
                          2, seed=0, transient=transient, duration=duration, solver=solver, progress=False)
    out["montecarlo"]["no_pitch_errors"] = {k: float(free.quantities[k][0]) for k in ("peak_force", "rattle_intensity")}
    print(f"MC pipeline without pitch deviations: {out['montecarlo']['no_pitch_errors']}", flush=True)
    for name, sampler in samplers.items():
        entry = {}
        for form in FORMS:
            model = rj.GearRattle1DOF.paper_fig4(pitch_errors=False, pitch_sharing=form)
            rep = rj.monte_carlo(model, sampler, n, seed=0, transient=transient, duration=duration,
                                 solver=solver, progress=False)
            est = rep.estimates()
            mc_q[(name, form)] = rep.quantities
            entry[form] = {"failed": rep.failed, **{k: {"mean": est[k]["mean"], "mean_ci": est[k]["mean_ci"],
                                                        "q0.95": est[k]["q0.95"]["estimate"]}
                                                    for k in ("peak_force", "rattle_intensity", "impact_rate")},
                           "p_double_sided": est["p_double_sided"]}
        entry["paired_change"] = {k: paired(mc_q[(name, "lumped")][k], mc_q[(name, "per_pair")][k])
                                  for k in ("peak_force", "rattle_intensity")}
        out["montecarlo"][name] = entry
        for k in ("peak_force", "rattle_intensity"):
            lu, pp, ch = entry["lumped"][k], entry["per_pair"][k], entry["paired_change"][k]
            print(f"MC {name} {k}: lumped {lu['mean']:.4g} [{lu['mean_ci'][0]:.4g}, {lu['mean_ci'][1]:.4g}], "
                  f"per_pair {pp['mean']:.4g} [{pp['mean_ci'][0]:.4g}, {pp['mean_ci'][1]:.4g}], paired change "
                  f"{100 * ch['mean']:+.1f} % [{100 * ch['ci'][0]:+.1f}, {100 * ch['ci'][1]:+.1f}] "
                  f"(lower in {100 * ch['share_lower']:.0f} % of members)", flush=True)
    out["wall_s"] = time.time() - t_start
    if out_dir is None:
        print(f"done in {out['wall_s']:.0f} s (nothing written: --quick without --out)")
        return
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "pitch_load_sharing.json").write_text(json.dumps(out, indent=1))
    plot(sols, mc_q, out, out_dir / "pitch_load_sharing.png")
    print(f"wrote {out_dir}/pitch_load_sharing.json and .png in {out['wall_s']:.0f} s")


def plot(sols, mc_q, out, path):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13, 8))
    ax_f, ax_e, ax_p, ax_r = fig.add_subplot(2, 2, 1), fig.add_subplot(2, 2, 3), fig.add_subplot(2, 2, 2), fig.add_subplot(2, 2, 4)
    colours = {"lumped": "C3", "per_pair": "C0"}
    # a few mesh cycles around the lumped model's peak (seed 0)
    model, sol = sols[(0, "lumped")]
    period = float(model.mesh_period)
    ts = np.asarray(sol.ts)
    t_peak = ts[np.argmax(np.abs(np.asarray(sol.mesh_force())))]
    n0 = math.floor(t_peak / period) - 2
    window = (n0 * period, (n0 + 5) * period)
    ax_f.set_xlim(n0, n0 + 5)
    ax_e.set_xlim(n0, n0 + 5)
    import jax

    for form in FORMS:
        model, sol = sols[(0, form)]
        ts = np.asarray(sol.ts)
        keep = (ts >= window[0]) & (ts <= window[1])
        f = np.asarray(sol.mesh_force())[keep]
        ax_f.plot(ts[keep] / period, f, color=colours[form], lw=1.0, label=f"{form}: peak {np.max(np.abs(f)):.2f}")
        dense = np.linspace(*window, 4000)
        e = np.asarray(jax.vmap(model.transmission_error)(dense))
        ax_e.plot(dense / period, e, color=colours[form], lw=1.2,
                  label={"lumped": "lumped: e_n over the whole cycle", "per_pair": "per pair: (k_out e_{n-1} + k_in e_n) / k"}[form])
    for n in range(n0, n0 + 6):
        for ax in (ax_f, ax_e):
            ax.axvspan(n, n + float(model.stiffness.eps_alpha) - 1.0, color="0.9", lw=0)
    ax_f.set_ylabel("mesh force [P_N]")
    ax_f.set_title("Fig. 4 case, seed 0 (grey: double-contact zone)")
    ax_f.legend(fontsize=8)
    ax_e.set_xlabel("t* / T_z (mesh cycles)")
    ax_e.set_ylabel("transmission error [x_st]")
    ax_e.legend(fontsize=8)
    for ax, key, label in ((ax_p, "peak_force", "peak mesh force [P_N]"), (ax_r, "rattle_intensity", "rattle intensity [P_N]")):
        ax.axvline(out["montecarlo"]["no_pitch_errors"][key], color="k", lw=1, ls="--", label="no pitch deviations")
        for name, style in (("iso_class6", "-"), ("fig4_uniform", ":")):
            for form in FORMS:
                x = np.sort(mc_q[(name, form)][key])
                x = x[np.isfinite(x)]
                est = out["montecarlo"][name][form][key]
                ax.step(x, np.arange(1, x.size + 1) / x.size, where="post", ls=style, color=colours[form],
                        label=f"{name}, {form}: mean {est['mean']:.3g} [{est['mean_ci'][0]:.3g}, {est['mean_ci'][1]:.3g}]")
                ax.axvspan(*est["mean_ci"], color=colours[form], alpha=0.15, lw=0)
        ax.set_xlabel(label)
        ax.set_ylabel("fraction of members <= x")
        ax.legend(fontsize=7)
    ax_p.set_title(f"Monte Carlo, {out['settings']['n']} realisations per sampler (same draws for both forms)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
