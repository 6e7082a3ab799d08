"""Write the notebooks from the cell sources below and execute them in place (nbclient).

    python notebooks/build.py            # full size, as committed (minutes)
    RATTLEJAX_NOTEBOOK_SIZE=ci python notebooks/build.py --check   # what CI runs: small size, not saved

Every notebook reads ``RATTLEJAX_NOTEBOOK_SIZE`` ("full" default, "ci" small) so CI executes each one and
they cannot go stale.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import nbformat
from nbclient import NotebookClient

HERE = Path(__file__).resolve().parent

SETUP = """import os, json, time
import numpy as np
import matplotlib.pyplot as plt
import rattlejax as rj
CI = os.environ.get("RATTLEJAX_NOTEBOOK_SIZE", "full") == "ci"
size = lambda full, ci: ci if CI else full
print("size:", "ci (small)" if CI else "full")"""

NOTEBOOKS = {
    "01_paper_reproduced": [
        ("md", """# The paper, reproduced

Each section puts our result beside the paper's statement (see `shared/notes/model.md` for our reading of the
paper) and says where they differ and why. Model data: `rattlejax.default_driveline()` (sources and
derivations in `rattlejax/_models/driveline_defaults.py`) and `GearRattle1DOF.paper_fig4()`."""),
        ("code", SETUP),
        ("md", """## Fig. 2: the Eq. 3 driveline without tooth errors

*Paper:* Fig. 2a shows the relative displacement between the gears, a rattle response; the spectrum (Fig. 2b)
shows the engine harmonics and the first (about 10 Hz) and second (about 470 Hz) natural frequencies; no line at
the 360 Hz mesh frequency.

Before quoting anything we look at the time history: does the wheel leave the drive flank, cross the 0.1 mm
backlash and hit a flank, every excitation period, after the transient?"""),
        ("code", """m3 = rj.default_driveline()
print(rj.modes_table(m3.params))
transient, periods = 10, size(40, 14)
sol = rj.solve(m3, periods, unit="excitation", save=(periods - transient) * 2048, save_from=transient)
ts, d = np.asarray(sol.ts), np.asarray(sol.mesh_deflection())
gap, T = float(m3.backlash_gap), float(m3.excitation_period)
met = rj.solution_metrics(sol)
counts = rj.impacts_per_cycle(ts, d, gap, T)
print("impact class:", rj.IMPACT_CLASSES[int(met["impact_class"])], "| impacts per excitation period (drive, back):",
      counts["drive_impacts"].tolist(), counts["back_impacts"].tolist())
print(f"contact fraction {float(met['fraction_contact']):.4f}; elastic share of the alternating force "
      f"{float(met['elastic_share']):.4f}; RMS force {float(met['rms_dynamic_force']):.2f} N")
f, a = rj.amplitude_spectrum(d, ts[1] - ts[0], window="hann")
fig, ax = plt.subplots(2, 1, figsize=(12, 7), constrained_layout=True)
show = ts < ts[0] + 4 * T
ax[0].plot((ts[show] - ts[0]) * 1e3, d[show] * 1e6, lw=0.6)
for level, name in ((0.0, "drive flank"), (-gap * 1e6, "back flank")):
    ax[0].axhline(level, color="k", lw=0.8); ax[0].text(0, level + 2, name, fontsize=8)
ax[0].set(xlabel=f"t after {transient} excitation periods [ms]", ylabel="mesh deflection [um]")
sel = f < 1000
ax[1].semilogy(f[sel], a[sel] * 1e6, lw=0.8)
ax[1].set_ylim(a[sel].max() * 1e6 * 1e-4, a[sel].max() * 1e6 * 3)
ax[1].set(xlabel="f [Hz]", ylabel="amplitude of the mesh deflection [um]")
for x, lab in ((10, "10 Hz"), (30, "30 Hz firing"), (470, "470 Hz"), (360, "mesh 360 Hz")):
    ax[1].axvline(x, ls=":", color="r", lw=0.8); ax[1].text(x, a.max() * 1e6, lab, fontsize=8)
plt.show()
at = lambda fr: a[np.argmin(np.abs(f - fr))]
print("amplitude at 330 / 360 / 390 Hz (engine orders 11, 12 = mesh, 13):", at(330) * 1e6, at(360) * 1e6, at(390) * 1e6, "um")"""),
        ("md", """The default driveline (mesh damping at zeta = 5e-3 on the Eq. 7 scale, the paper's forcing `B1`
after the reduction, see `_models/driveline_defaults.py`) rattles double-sided: each excitation period the wheel
leaves the drive flank, crosses the backlash, bounces on the back flank several times and comes back. The
alternating mesh force is almost all tooth (elastic) force. The linearised modes are at 10 Hz and 470 Hz by
construction; the firing order (30 Hz) dominates the spectrum, and the mesh frequency (360 Hz, which with
z1 = 24 is also engine order 12) does not stand out of the broadband impact spectrum, as in the paper. The
response is aperiodic: the impacts keep the lightly damped 10 Hz clutch mode (a third of the firing frequency)
oscillating. The paper's model data are not printed, so this matches the paper in kind (rattle, lines, no
mesh line), not curve for curve."""),
        ("md", """## Fig. 3: the three inertia versions reduced to Eq. 7, zeta = 1e-3

*Paper:* the versions of the reduction (which inertias are lumped with the gear) give different dimensionless
parameters and visibly different rattle; the isolated gear gives "unrealistic values".

Each version uses the reduction's own forcing `B1 = (T1 / r3) / P_N * M_z / m1` (the torque drives through the
pinion mass). The default's `T1 = 94.9 N m` is derived so that version 2 gives exactly the paper's
`B1 = 0.25932` (its `T1/T_N`), the value Fig. 4 uses: the paper's Eq. 7 example is the version-2 reduction of
this driveline (apart from `nu`, which the unprinted mesh stiffness and masses set)."""),
        ("code", """import equinox as eqx, jax.numpy as jnp
params = rj.default_driveline_parameters()
fig, axes = plt.subplots(3, 1, figsize=(12, 8), constrained_layout=True)
for row, version in enumerate((1, 2, 3)):
    red = rj.reduce_to_single_dof(params, version, nominal_load=rj.DEFAULT_NOMINAL_LOAD, bare_gear_inertia=3.0e-4)
    m = eqx.tree_at(lambda q: q.zeta, red.to_dimensionless(), jnp.asarray(1e-3))
    n = size(20, 4)
    s = rj.solve(m, n, unit="excitation", save=n * 300, save_from=n // 2, max_steps=5_000_000)
    rj.plot_time_history(s, ax=axes[row], quantity="force")
    met = rj.solution_metrics(s)
    axes[row].set_title(f"version ({version}): nu = {float(m.nu):.3f}, eta = {float(m.eta):.2f}, "
                        f"B1 = {float(m.amplitudes[0]):.4f}; impact class {rj.IMPACT_CLASSES[int(met['impact_class'])]}")
    print(f"version {version}: B1 = {float(m.amplitudes[0]):.5f}, impact class {rj.IMPACT_CLASSES[int(met['impact_class'])]}, "
          f"peak force {float(met['dynamic_load_factor']):.3g} P_N")
plt.show()"""),
        ("md", """## Fig. 4: dynamic force and spectrum with random pitch deviations (Eq. 7, zeta = 1e-3)

*Paper:* chaotic rattle; the strongest line at f* = 0.00155 (first engine order) plus harmonics; no mesh line."""),
        ("code", """m4 = rj.GearRattle1DOF.paper_fig4(seed=0)
n = size(60, 8)
s4 = rj.solve(m4, n, unit="excitation", save=int(n / 2 * 1024), save_from=n / 2)
t4, z4 = np.asarray(s4.ts), np.asarray(s4.ys[:, 0])
f4, a4 = rj.amplitude_spectrum(z4, t4[1] - t4[0], window="hann")
peaks = rj.find_peaks(f4, a4, lines=rj.reference_lines(m4), n=6)
fig, ax = plt.subplots(1, 2, figsize=(13, 4))
rj.plot_time_history(s4, ax=ax[0]); rj.plot_spectrum(f4, a4, peaks, ax=ax[1], model=m4, fmax=0.05)
ax[1].axvline(rj.PAPER_MESH_FREQUENCY, color="r", ls=":", lw=0.8)
plt.show()
print("strongest line f* =", peaks[0].frequency, "(paper: 0.00155)")
print("impact class:", rj.IMPACT_CLASSES[int(rj.solution_metrics(s4)["impact_class"])])"""),
        ("md", """## Fig. 5: bifurcation diagram against the backlash, zeta = 0.01

*Paper:* z sampled once per mesh period against eta; periodic windows and chaotic bands."""),
        ("code", """base = rj.GearRattle1DOF.paper_fig4(zeta=0.01, pitch_errors=False)
etas = np.linspace(1.0, 25.0, size(25, 4))
diag = rj.bifurcation_diagram(base, "eta", etas, transient_cycles=size(240, 48), n_samples=size(96, 16))
ax = rj.plot_bifurcation(diag); ax.set_xlabel("eta"); plt.show()
print("detected periods (mesh periods, 0 = none found):", dict(zip(np.round(etas, 2), diag.period)))"""),
        ("md", """## Lyapunov exponents (tangent-linear, QR)

*Paper:* largest exponent 0.0097319731 for the Fig. 4 data without pitch deviations (zeta = 1e-3); "negative,
practically near zero" for zeta = 1e-2. The exponents of Eq. 7 sum to exactly -2 zeta."""),
        ("code", """for zeta in (1e-3, 1e-2):
    m = rj.GearRattle1DOF.paper_fig4(zeta=zeta, pitch_errors=False)
    r = rj.lyapunov_spectrum(m, duration=size(200, 3), transient=size(20, 1), unit="excitation")
    e = np.asarray(r.exponents)
    print(f"zeta = {zeta:g}: exponents {e} +- {np.asarray(r.stderr)}, sum + 2 zeta = {e.sum() + 2 * zeta:.2e}")
print("benchmarks/results/lyapunov_paper.json holds the long runs: zeta = 1e-3: 0.01044 +- 0.00019 (paper 0.00973);"
      " zeta = 1e-2: +0.0058 +- 0.0004, a weakly chaotic attractor where the paper reports ~0")"""),
        ("md", """**Differences.** The paper does not print its driveline data; ours are chosen or derived (see
`_models/driveline_defaults.py`), so Figs. 2 and 3 match in structure (mode frequencies, no mesh line, version
differences), not curve for curve. Fig. 4: the strongest line is at f* = 0.00155 as in the paper. Lyapunov
exponents: this run gives 0.00965 +- 0.00046 at zeta = 1e-3 (paper 0.00973) and -0.0008 +- 0.0004 at zeta = 1e-2
(paper: negative, near zero); `benchmarks/results/lyapunov_paper.json`, the same settings run with an earlier
build whose arithmetic differs in the last bits, gave 0.01044 +- 0.00019 and +0.0058 +- 0.0004. The block
standard errors understate the spread between runs. At zeta = 1e-2 the sign is resolved by what the attractors
are (notebook 05): a stable double-sided orbit of one excitation period (Floquet multipliers -0.468 and -5.3e-6,
largest exponent -0.00118 per t*, the paper's "negative, practically near zero") coexists with chaotic
transients so long that almost every run from a grid of initial states is still on one after 100 excitation
periods, with positive finite-time exponents; a single run reports which of the two it is on. Quote the exponent
per attractor with its spread over initial conditions and tolerance (`rj.basins(...).lyapunov(...)`), not one
run's standard error."""),
    ],
    "02_montecarlo_iso": [
        ("md", """# Monte Carlo over Gaussian pitch deviations for an ISO 1328 class

Single pitch tolerance `f_pT = (0.001 d + 0.4 m + 5) sqrt(2)^(A-5)` um (ISO 1328-1:2013), sigma = f_pT / 3,
projected on the line of action; each gear's mean removed (the cumulative pitch closes over a revolution).
Model: the paper's Eq. 7 case (zeta = 1e-3, eta = 16.67), lengths in x_st = 6 um."""),
        ("code", SETUP),
        ("code", """gear = rj.default_gear_pair()
for grade in (4, 6, 8):
    print(f"class {grade}: f_pT pinion {rj.single_pitch_tolerance(grade, 2.0, 2e3 * gear.reference_radius1):.2f} um, "
          f"wheel {rj.single_pitch_tolerance(grade, 2.0, 2e3 * gear.reference_radius2):.2f} um")
model = rj.GearRattle1DOF.paper_fig4(pitch_errors=False)
sampler = rj.iso_pitch_sampler(6, gear, length_unit=rj.DEFAULT_NOMINAL_LOAD / 1e8)
print(sampler)
n = size(256, 16)
t = time.perf_counter()
report = rj.monte_carlo(model, sampler, n, seed=0, transient=size(10, 2), duration=size(10, 2), progress=False)
print(f"{n} realisations in {time.perf_counter() - t:.1f} s")
print(report)"""),
        ("code", """fig = report.plot(); plt.show()"""),
        ("md", """## Antithetic draws against plain sampling

Antithetic pairs (deviations and their negatives) cancel the part of a response that is odd in the errors.
The variance ratio below is measured, not assumed: the rattle metrics of a chaotic response are not odd."""),
        ("code", """anti = rj.iso_pitch_sampler(6, gear, length_unit=rj.DEFAULT_NOMINAL_LOAD / 1e8, antithetic=True)
ra = rj.monte_carlo(model, anti, n, seed=0, transient=size(10, 2), duration=size(10, 2), progress=False)
for q in ("peak_force", "rattle_intensity"):
    _, lo, hi = rj.mean_ci(report.quantities[q]); _, alo, ahi = rj.mean_ci(ra.quantities[q], antithetic=True)
    print(f"{q:17s} CI width plain {hi - lo:.4g}, antithetic {ahi - alo:.4g}: variance ratio {((hi - lo) / (ahi - alo)) ** 2:.2f}")"""),
        ("code", """summary = report.summary()
print(json.dumps({k: summary["estimates"][k] for k in ("rattle_intensity", "p_double_sided")}, indent=1))"""),
    ],
    "03_clutch_sensitivity": [
        ("md", """# Clutch sensitivity and gradient-based clutch design (Eq. 3 driveline), where the teeth hit

The rattle intensity `R` is the RMS of the alternating mesh force over a window after a transient, integrated
with the state (`RattleObjective`). Gradients come from AD through the diffrax solve and are checked against
central differences. Two things decide whether such a gradient means anything: the window must show rattle
(impacts, not damper drag), and the response must be periodic (in a chaotic one a single trajectory's gradient
of a time average grows like exp(lambda T))."""),
        ("code", SETUP),
        ("md", """## 1. Does it rattle? The default and its periodic impacting variant"""),
        ("code", """variants = {"default (aperiodic)": rj.default_driveline(), "periodic_rattle_driveline()": rj.periodic_rattle_driveline()}
tr, du = size(20, 4), size(4, 2)
for name, m in variants.items():
    sol = rj.solve(m, tr + du, unit="excitation", save=du * 4096, save_from=tr, rtol=1e-10, atol=1e-13)
    met = rj.solution_metrics(sol)
    c = rj.impacts_per_cycle(sol.ts, sol.mesh_deflection(), m.backlash_gap, float(m.excitation_period))
    print(f"{name:28s} class {rj.IMPACT_CLASSES[int(met['impact_class'])]:12s} drive {c['drive_impacts'].tolist()} "
          f"back {c['back_impacts'].tolist()} elastic share {float(met['elastic_share']):.3f} R {float(met['rms_dynamic_force']):.3f} N")"""),
        ("md", """The periodic variant (`rattlejax.periodic_rattle_driveline`) adds a small wheel drag (0.002 N m,
balanced by the engine), ten times the clutch's stage-1 viscous damping and backlash kinks smoothed over 0.2 um:
two drive-flank and one back-flank impact per excitation period, the same every period."""),
        ("md", """## 2. Gradients in the periodic impacting regime: AD against central differences"""),
        ("code", """model = rj.periodic_rattle_driveline()
obj = rj.RattleObjective(transient=size(20, 4), duration=size(4, 1), rtol=1e-10, atol=1e-13)
s = rj.sensitivity(model, ("clutch.k1", "clutch.hysteresis", "clutch.c1"), objective=obj, mode="forward")
print(s)
obj_e = rj.RattleObjective(transient=size(20, 4), duration=size(4, 1), rtol=1e-10, atol=1e-13, quantity="elastic_force")
print(rj.sensitivity(model, ("clutch.k1",), objective=obj_e, mode="forward"))"""),
        ("md", """`quantity="elastic_force"` takes the tooth (impact) force alone, zero while the teeth are apart: an
impact measure that differentiates as smoothly (with smoothed backlash kinks)."""),
        ("md", """## 3. Sweeps: clutch damping c_c1 and stiffness k_c1"""),
        ("code", """fig, axes = plt.subplots(1, 2, figsize=(13, 4.5), constrained_layout=True)
for ax, (path, values, unit) in zip(axes, (("clutch.c1", np.array(size([0.005, 0.01, 0.015, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3], [0.01, 0.1])), "[N m s/rad]"),
                                           ("clutch.k1", np.linspace(3.0, 15.0, size(9, 2)), "[N m/rad]"))):
    sw = rj.sensitivity_sweep(model, path, values, objective=obj)
    rj.plot_sensitivity_sweep(sw, ax=ax, unit=unit)
    print(path); print(np.c_[sw.values, sw.intensity, sw.gradient])
plt.show()"""),
        ("md", """What the curves mean. The clutch damping has an optimum. With too little (c_c1 = 0.01, the plain
default's value) the impacts keep the lightly damped 10 Hz clutch mode, a third of the 30 Hz firing frequency,
oscillating: violent, aperiodic double-sided rattle (R ~ 23 N; the AD gradient there is meaningless and huge).
From c_c1 ~ 0.02 that subharmonic response is gone and the rattle is mild (R ~ 1 N, single-sided with this small
drag); above ~0.05 R grows again, because the clutch isolates the gearbox from the firing order only above its
10 Hz resonance, and damping (like stiffness and friction) transmits more of the 30 Hz torque. The stiffer the
first stage, the closer the clutch mode moves to the firing order (they meet near k_c1 = J (2 pi 30 Hz)^2 ~
80 N m/rad for the hub, shaft and gear inertia J ~ 2.2e-3 kg m^2), and R grows: within the paper's 5-10 N m/rad
the softest stage rattles least. The gradients are meaningful only where the response is periodic, and even
there only where R is smooth at the scale of one trajectory's derivative: `sw.slope_check()` compares the
trapezoid of the gradients with the change of R over each interval, and the figure marks the gradients the
curve does not bear out as red crosses (clipped to the axis). Look at the curve before trusting a slope."""),
        ("md", """## 4. Design: minimise over c_c1 (L-BFGS-B with AD gradients) against a grid search"""),
        ("code", """opt = rj.minimise_rattle(model, "clutch.c1", (0.02, 0.1), objective=obj, max_iterations=size(30, 2))
grid = rj.grid_search(model, "clutch.c1", [np.linspace(0.02, 0.1, size(9, 2))], objective=obj)
print("optimiser:", opt); print("grid     :", grid)
h = grid.history
plt.plot(h[:, 0], h[:, 1], "o-", label="grid"); plt.plot(opt.history[:, 0], opt.history[:, 1], "x", label="optimiser evaluations")
plt.xlabel("c_c1 [N m s/rad]"); plt.ylabel("rattle intensity R [N]"); plt.legend(); plt.show()"""),
        ("md", """## 5. The aperiodic default: ensemble gradients

On the plain default the response is aperiodic, so one trajectory's AD gradient is meaningless. Over an
ensemble of Gaussian pitch deviations (sigma 1 um per tooth, common random numbers for the central
differences, with a 5 % step: a 1e-4 step measures only each member's chaotic noise) we report the
ensemble-mean AD gradient with its interval, the central difference of the ensemble mean with its interval, and
whether the AD gradients are ill-conditioned (spread > 100x the differences)."""),
        ("code", """sampler = rj.PitchSampler("gaussian", 1e-6, 1e-6, 50)
ens = rj.sensitivity(rj.default_driveline(), ("clutch.k1",), objective=rj.RattleObjective(transient=size(10, 2), duration=size(4, 1)),
                     mode="forward", realisations=size(12, 2), pitch=sampler, seed=0, fd_step=0.05)
summary = ens.ensemble_summary()
print({k: np.round(np.asarray(v, dtype=float), 5).tolist() for k, v in summary.items()})"""),
        ("md", """Read `fd_of_mean +- 1.96 fd_se` as the sensitivity of the ensemble's mean rattle intensity to k_c1
there; where `ill_conditioned` is true the member AD gradients have diverged and only the difference of the
mean (or a shadowing method, not built) is usable."""),
    ],
    "04_performance": [
        ("md", """# Performance against scipy and numba (from the benchmark results)

`python benchmarks/run_all.py` writes `benchmarks/results/*.json`; this notebook only reads and plots them, so
the numbers are the benchmark's, with its machine and versions."""),
        ("code", SETUP),
        ("code", """from pathlib import Path
res = Path("..") / "benchmarks" / "results"
files = sorted(p.name for p in res.glob("*.json"))
print(files)
perf = res / "peers.json"
if perf.exists():
    data = json.loads(perf.read_text())
    print(json.dumps(data["machine"], indent=1))
    for key in ("speedup_vs_numba", "speedup_vs_scipy_lsoda"):
        print(key, data.get(key))
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, rows in data["work_precision"].items():
        rows = np.array([[r["error"], r["wall_s"]] for r in rows])
        ax.loglog(rows[:, 0], rows[:, 1], "o-", label=name)
    ax.axvline(1e-6, color="k", ls=":", lw=0.8)
    ax.set(xlabel="achieved error", ylabel="wall time [s] (N = 1000 members)", title="work-precision"); ax.legend(fontsize=7)
    plt.show()"""),
        ("md", """## The exact affine engine against numba (issue 16)

`benchmarks/peers.py --methods affine,numba --all-members` runs the affine engine (`rj.solve_affine`, exact per
step) and the numba Dormand-Prince `prange` loop in one process. The worst error is over every member that has
an event-located reference. The runs below differ in their XLA settings (one device, or two host devices, one per
core) and in N. Ratio: numba's time at matched error 1e-6 (interpolated between its tolerances) over the engine's
time. At N >= 10^4 numba ran at 1e-11 only, so the ratio there is at that tolerance: about 1.4x the matched one
(at N = 1000 numba's time at 1e-6 was 0.72 of its time at 1e-11)."""),
        ("code", """runs = [("peers_affine_numba_1dev_v5.json", "N = 1000, one device, v5"),
        ("peers_affine_numba_2dev_v5.json", "N = 1000, two host devices, v5"),
        ("peers_affine_numba_1dev_v6.json", "N = 1000, one device, laid-out search"),
        ("peers_affine_numba_2dev_v6.json", "N = 1000, two host devices, laid-out search"),
        ("peers_affine_numba_2dev_v7.json", "N = 1000, two host devices, laid-out search, rerun"),
        ("peers_scaling_n10000_2dev_v5.json", "N = 10^4, two host devices"),
        ("peers_scaling_n100000_2dev_v5.json", "N = 10^5, two host devices")]
fig, ax = plt.subplots(figsize=(7, 4.5))
for fname, label in runs:
    f = res / fname
    if not f.exists():
        continue
    d = json.loads(f.read_text())
    wp = d["work_precision"]
    aff = min(r["wall_s"] for r in wp["rattlejax affine"])
    num = [(r["error"], r["wall_s"]) for r in wp["numba dopri5 prange"]]
    ratio = d.get("speedup_affine_vs_numba")
    print(f"{label:28s} affine {aff:.3g} s (worst error {max(r['error'] for r in wp['rattlejax affine']):.1e}); "
          f"numba {[f'err {e:.1e}: {w:.3g} s' for e, w in num]}; ratio {ratio and round(ratio, 1)}")
    n = d["n_members"]
    ax.loglog([n], [aff / n * 1e6], "o", label=f"affine, {label}")
    ax.loglog([n], [min(w for _, w in num) / n * 1e6], "s", label=f"numba (loosest run), {label}")
ax.set(xlabel="members N", ylabel="wall time per member [us] (one excitation period)",
       title="time per member: affine engine and numba")
ax.legend(fontsize=6)
plt.show()
thr = sorted(res.glob("ensemble_throughput_2dev*.json"))
for f in thr:
    d = json.loads(f.read_text())
    print(f.name, {k: round(d[k]["member_periods_per_s"]) for k in ("affine", "diffrax")},
          "ratio", round(d["speedup_affine_vs_diffrax"], 1))"""),
        ("code", """scal = res / "scaling.json"
if scal.exists():
    data = json.loads(scal.read_text())
    for dev, rows in data["runs"].items():
        rows = np.array([[r["n"], r["member_periods_per_s"]] for r in rows])
        plt.loglog(rows[:, 0], rows[:, 1], "o-", label=f"{dev} device(s)")
    plt.xlabel("members N"); plt.ylabel("member-periods per second"); plt.legend(); plt.show()"""),
    ],
    "05_zeta_1e-2_story": [
        ("md", """# The zeta = 1e-2 case: a stable orbit hidden among chaotic transients

*Paper:* for the Fig. 4 data without pitch deviations at zeta = 1e-2 the largest Lyapunov exponent is "negative,
practically near zero". Single trajectories gave us anything from -0.0012 to +0.0065 depending on the transient
and the tolerance. This notebook resolves the sign by what the attractors are: the periodic orbit and its Floquet
multipliers (shooting), the basins over initial states and phases, the branch through zeta (continuation), the
largest exponent per attractor with its spread over initial conditions and tolerance, and the paper's kind of
estimate (from a time history) beside the tangent method."""),
        ("code", SETUP),
        ("md", """## The periodic orbit and its Floquet multipliers

Newton shooting on the one-period (one excitation period = 12 mesh periods) stroboscopic map, the monodromy from
the variational equation. The guess is a state on the orbit at t = 0 (found by `rj.basins`, below). For Eq. 7
with damping acting always, Liouville's formula gives prod(mu) = exp(-2 zeta T) exactly: a check on the orbit."""),
        ("code", """m = rj.GearRattle1DOF.paper_fig4(zeta=1e-2, pitch_errors=False)
guess = [-16.72817494, 0.05576209]
o = rj.periodic_orbit(m, 1.0, y0=guess, rtol=1e-10, atol=1e-10)
T = float(o.period)
print("converged:", bool(o.converged), "| multipliers:", o.multipliers.real, "| stable:", bool(o.stable))
print(f"largest Floquet exponent {o.floquet_exponents.real.max():.6f} per t*;"
      f" prod(mu) = {np.prod(o.multipliers).real:.6e} vs exp(-2 zeta T) = {np.exp(-2e-2 * T):.6e}")
ts = np.linspace(0.0, T, 4001)
sol = rj.solve(m, T, unit="time", y0=o.y0, save=ts, solver="dopri8", rtol=1e-12, atol=1e-12)
d = np.asarray(sol.mesh_deflection())
fig, ax = plt.subplots(1, 2, figsize=(12, 4), constrained_layout=True)
ax[0].plot(ts, d); ax[0].axhline(0, color="k", lw=0.8); ax[0].axhline(-float(m.eta), color="k", lw=0.8)
ax[0].set(xlabel="t* over one period", ylabel="mesh deflection z", title="the orbit touches both flanks")
ax[1].plot(np.asarray(sol.ys[:, 0]), np.asarray(sol.ys[:, 1]), lw=0.8)
ax[1].set(xlabel="z", ylabel="z'", title="phase portrait")
plt.show()
# the orbit is stable, but its Newton (and attraction) neighbourhood is small: the map from 2e-3 away
y = np.array(guess) + [-2e-3, 0.0]
for k in range(4):
    y = np.asarray(rj.solve(m, T, unit="time", y0=y, save="final", rtol=1e-10, atol=1e-10).ys[-1])
    print(f"period {k + 1}: distance from the orbit {np.abs(y - o.y0).max():.3g}")"""),
        ("md", """A multiplier of -0.47 makes the orbit attracting, and its largest Floquet exponent log|mu_1| / T is the
orbit's largest Lyapunov exponent: negative and close to zero, the paper's statement. Yet a state 2e-3 away
(in units of the static deflection) leaves it: within one period the tangent is stretched by the impacts
(monodromy entries ~7 whose product has eigenvalues -0.47 and 5e-6) and the map is strongly nonlinear close to
the orbit. A run from rest does not find this orbit in any reasonable time."""),
        ("md", """## Basins over initial states and initial phases

A grid of initial (z, z') at two phases of the excitation (start times 0 and T/2), each member integrated and
classified by period and impact class after the transient (`rj.basins`)."""),
        ("code", """b = rj.basins(m, np.linspace(-19.0, 2.0, size(10, 2)), np.linspace(-2.0, 2.0, size(10, 2)), phases=[0.0, 0.5],
             transient=size(100, 2), window=6)
print(b.summary())
print("fractions per initial phase (rows: phase 0, 1/2):", np.round(b.phase_fractions(), 3).tolist())
fig, ax = plt.subplots(1, 2, figsize=(13, 4.5), constrained_layout=True)
for k in range(2):
    b.plot(ax=ax[k], phase=k)
plt.show()"""),
        ("md", """"Aperiodic" is what has not settled within the transient: at zeta = 1e-2 about four in five initial conditions
are still on a long chaotic transient after 100 excitation periods, and about one in five has been captured by
the stable orbit, scattered over the grid (21 % of this 10 x 10 grid at two phases, on the exact affine engine
that `rj.basins` runs for Eq. 7). The capture is sensitive to the integration: diffrax at the basins' default
tolerance (rtol 1e-8) saw only 4-5 %, diffrax Dopri8 at 1e-10 agrees with the exact engine
(`benchmarks/basins_engines.py`). The grid counts the transient as a second attractor, so
the map says "multistable" (`rj.multistability` does this per parameter value)."""),
        ("md", """## The largest exponent per attractor, with its spread

Up to four members per attractor continued with the tangent method (`BasinMap.lyapunov`), on the exact affine
engine for Eq. 7: each member from its end state and from that state shifted by 1e-9 (the engine has no
tolerance; on diffrax, `engine="diffrax"`, the two runs are the two tolerances). The spread over initial
conditions and over the two runs is the uncertainty that a single run's block standard error does not show."""),
        ("code", """r = b.lyapunov(m, members=size(4, 1), duration=size(100, 2), rtols=(1e-8, 1e-10), n_blocks=size(10, 4))
print(r.summary())
print("the period-1 orbit by shooting: largest Floquet exponent", round(float(o.floquet_exponents.real.max()), 6))"""),
        ("md", """## The branch through zeta

Natural-parameter continuation of the orbit by multiple shooting (one segment per mesh period, `rj.continue_orbit`).
The orbit moves fast with zeta (steps of 1e-6 in zeta), so the branch is drawn over a narrow window; the
brute-force diagram over the same window (from rest) does not see the orbit at all. Measured at full size: going
up, the branch ends at a fold at zeta = 0.0100011 (the multiplier runs from -0.47 to +0.96 within 1e-7 in zeta,
where the contact pattern changes, then Newton fails with a multiplier near +1); going down, a multiplier passes
-1 at zeta = 0.0099996 (period doubling; the one "period 24" member of 512 on the finer grid of `rattlejax basins
zeta1e-2_basins` has the transient's positive exponent: it shadows the doubled orbit, unstable here, and is not on an
attractor). The
stable period-1 orbit exists only in a window about 1.5e-6 wide around the paper's zeta = 1e-2."""),
        ("code", """up = rj.continue_orbit(m, "zeta", 0.01, size(0.01001, 0.0100002), o.y0, step=size(1e-6, 1e-7), rtol=1e-10, atol=1e-10)
down = rj.continue_orbit(m, "zeta", 0.01, size(0.00999, 0.0099998), o.y0, step=size(1e-6, 1e-7), rtol=1e-10, atol=1e-10)
print(up.summary()); print(down.summary())
zs = np.concatenate([down.values[::-1], up.values[1:]])
rad = np.concatenate([down.spectral_radius[::-1], up.spectral_radius[1:]])
lio = np.concatenate([down.liouville[::-1], up.liouville[1:]]) + 2 * zs
print("Liouville along the branch, max |sum log|mu| / T + 2 zeta| =", float(np.abs(lio).max()))
diag = rj.bifurcation_diagram(m, "zeta", np.linspace(zs.min(), zs.max(), size(9, 2)), transient_cycles=size(240, 24),
                              n_samples=size(96, 12))
fig, ax = plt.subplots(1, 2, figsize=(13, 4.5), constrained_layout=True)
up.plot(ax=ax[0], diagram=diag); down.plot(ax=ax[0])
ax[1].plot(zs, rad, "o-"); ax[1].axhline(1, color="k", lw=0.8)
ax[1].set(xlabel="zeta", ylabel="max |mu|", title="spectral radius along the branch")
plt.show()"""),
        ("md", """## The paper's kind of estimate: from a time history

The paper estimated its exponent "on the basis of a time history". The delay-embedding (Rosenstein) estimate of
a run from rest, beside the tangent method on the same run and on the orbit. The divergence curve shows the fit
range; on a chaotic transient the time-series estimate depends on the embedding (see the README)."""),
        ("code", """dt = 2.0
n = size(20000, 1500)
tsr = np.arange(0.0, n * dt, dt)
run = rj.solve(m, float(tsr[-1]), unit="time", save=tsr)
est = rj.largest_lyapunov_timeseries(np.asarray(run.ys[:, 0]), dt, dimension=8, delay=5)
tan = rj.lyapunov_spectrum(m, duration=n * dt / float(m.excitation_period), transient=0.5, unit="excitation", k=1)
print(f"from rest: time-series {est.exponent:.5f} (fit range {est.fit_range}), tangent {float(tan.exponents[0]):.5f}"
      f" +- {float(tan.stderr[0]):.5f}; on the orbit: {float(o.floquet_exponents.real.max()):.5f}")
ax = rj.plot_divergence(est); plt.show()"""),
        ("md", """**What the zeta = 1e-2 sign is.** The paper's case has a stable double-sided orbit of one excitation
period whose largest exponent, -0.00118 per t* (multipliers -0.468 and -5.3e-6), is the paper's "negative,
practically near zero". It lives in a narrow periodic window (a period doubling at zeta = 0.0099996 below, a fold
at zeta = 0.0100011 above) and coexists with chaotic transients so long that they behave like an attractor for
any run of practical length: at full size 79 % of the 10 x 10 x 2 grid is still aperiodic after 100 excitation
periods. Continued for 100 more (4 members, two runs each on the exact engine), 5 of the 8 runs stay on the
transient, with finite-time exponents +0.0050 to +0.0059, and 3 are captured by the orbit during the averaging
(+0.0030, -0.0006, -0.0008; each capture in one of a member's two runs only, so a 1e-9 shift of the start decides
it): the group's mean, 0.0037, is nobody's exponent, and one run's block error (0.0005) shows none of this. The 21 %
on the orbit give -0.00113 (spread 8e-15 over members, 8e-9 between the runs; the Floquet value -0.00118 is its
limit for long averaging). A single-trajectory exponent therefore reports which of the two the run is on, not an
uncertainty around one value; quote the exponent per attractor, from runs that stay on it, with its spread over
initial conditions and runs (`python benchmarks/lyapunov_paper.py --part attractors`). The time-series estimate of a
run from rest (0.0051) agrees with the tangent method on the same run (0.0051 +- 0.0004): both measure the
transient, not the orbit."""),
    ],
}


def build(name: str, cells) -> nbformat.NotebookNode:
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_markdown_cell(src) if kind == "md" else nbformat.v4.new_code_cell(src) for kind, src in cells]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    return nb


def execute(nb, timeout: int = 3600):
    NotebookClient(nb, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": str(HERE)}}).execute()
    return nb


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--check", action="store_true", help="execute without saving (CI)")
    ap.add_argument("names", nargs="*", help="notebooks to build (default all)")
    args = ap.parse_args(argv)
    for name in args.names or NOTEBOOKS:
        nb = execute(build(name, NOTEBOOKS[name]))
        if not args.check:
            nbformat.write(nb, HERE / f"{name}.ipynb")
        print("executed", name, file=sys.stderr)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    raise SystemExit(main())
