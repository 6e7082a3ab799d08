"""Eq. 3 driveline ensemble: rattlejax's driveline engine against a numba Dormand-Prince loop of the same model.

Problem: N members of the rattling default (``rj.periodic_rattle_driveline()``: double-sided rattle, smoothed
backlash and friction sign) with per-member backlash (80-120 um), clutch stage-1 stiffness (+-10 %),
hysteresis and stage-1 damping (+-20 %) and stage angle ``Psi_lim`` (16-50 mrad: the members with a small one
enter clutch stage 2, where the hysteresis torque switches off), all from one state on the default's periodic
orbit, over a fixed horizon (default one excitation period = 12 mesh periods). Error: the worst over **all**
members and components of ``|y(T) - y_ref(T)| / max_members |y_ref(T)|`` against a tight diffrax solve of the
same model (``rj.solve_traced``, dopri8, rtol 1e-12, atol 1e-16, breakpoints as ``rj.solve``; cached in
``results/``; its own error estimated against rtol 1e-11 on a subset).

Methods, each at several settings, the loosest whose worst error <= 1e-6 quoted:

- rattlejax ``solve_driveline_ensemble`` (fixed-grid DP5 on a grid through every stiffness kink and mesh-cycle
  start, member-steps that change a smooth piece or fail the error test redone adaptively, compacted),
  settings ``(steps_per_mesh, rtol[, redo_rtol])`` (``redo_rtol`` default ``rtol / 100``, the engine's);
- numba adaptive DP5, ``prange`` over members, restarts at every breakpoint (``_numba_driveline.py``), rtol
  (atol per component = rtol x the same state scales).

Timing: median of ``--repeats`` calls after a warm-up call (compile); both in this process, one after the other;
the load (``os.getloadavg``) is recorded. Writes ``results/driveline_peers.json``.
Usage: ``python benchmarks/driveline_peers.py [--n 1000] [--periods 1] [--repeats 3] [--quick] [--settings
32:1e-11,32:1e-10:1e-10,...]`` (``spm:rtol[:redo_rtol]``).
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import rattlejax as rj  # noqa: E402
from _common import RESULTS, save  # noqa: E402

TARGET = 1e-6
#: a state on the periodic orbit of rj.periodic_rattle_driveline() (20.1 excitation periods from rest)
Y_ORBIT = np.array([-0.01702879076163853, -4.7423439090340344e-05, -0.0035986637616356675, -2.1254958923572698,
                    -0.01272528419728565, -0.5503906366165284])
ENGINE_SETTINGS = [(32, 1e-9), (32, 1e-10), (32, 1e-10, 1e-10), (32, 1e-11)]
NUMBA_RTOLS = [1e-11, 1e-12]
#: the vmapped diffrax path as run_ensemble runs it (method, rtol, atol): the library default first
DIFFRAX_SETTINGS = [("tsit5", 1e-8, 1e-8), ("tsit5", 1e-10, 1e-12), ("dopri8", 1e-10, 1e-13), ("dopri8", 1e-11, 1e-14)]


def ensemble(n: int, seed: int = 0):
    """The stacked model of ``n`` members (see the module doc)."""
    base = rj.periodic_rattle_driveline()
    rng = np.random.default_rng(seed)
    stacked = rj.stack_models([base] * n)
    c = stacked.params.clutch
    u = lambda lo, hi: jnp.asarray(rng.uniform(lo, hi, n))  # noqa: E731
    return eqx.tree_at(
        lambda m: (m.params.backlash, m.params.clutch.k1, m.params.clutch.hysteresis, m.params.clutch.c1,
                   m.params.clutch.psi_lim),
        stacked,
        (u(0.8e-4, 1.2e-4), c.k1 * u(0.9, 1.1), c.hysteresis * u(0.8, 1.2), c.c1 * u(0.8, 1.2), u(0.016, 0.05)),
    )


def member(stacked, i):
    return jax.tree_util.tree_map(lambda a: a[i] if jnp.ndim(a) else a, stacked)


def reference(stacked, t1, rtol=1e-12, chunk=50, subset=None):
    """Tight diffrax final states ``(N, 6)`` (vmapped ``rj.solve_traced`` in chunks), cached in ``results/``."""
    n = int(stacked.params.backlash.shape[0])
    idx = np.arange(n) if subset is None else np.asarray(subset)
    h = hashlib.sha256(f"driveline reference v1 {rtol} {t1} {idx.tolist()}".encode())
    for leaf in jax.tree_util.tree_leaves(stacked):
        h.update(np.asarray(leaf, dtype=float).tobytes())
    path = RESULTS / f"driveline_peers_reference_{len(idx)}_{h.hexdigest()[:12]}.npz"
    if path.exists():
        return np.load(path)["ys"]
    cycles = int(np.ceil(t1 / float(member(stacked, 0).mesh_period))) + 2
    config = rj.SolveConfig(solver="dopri8", n_cycles=cycles, save_final=True, max_steps=2_000_000)
    y0 = jnp.asarray(Y_ORBIT)

    @jax.jit
    def one_chunk(models):
        return jax.vmap(lambda m: rj.solve_traced(m, y0, 0.0, t1, rtol, 1e-16, None, None, config).ys[-1])(models)

    out = []
    for s in range(0, len(idx), chunk):
        part = idx[s:s + chunk]
        part = np.concatenate([part, np.repeat(part[-1:], chunk - len(part))])
        models = jax.tree_util.tree_map(lambda a: a[part] if jnp.ndim(a) else a, stacked)
        out.append(np.asarray(one_chunk(models))[: min(chunk, len(idx) - s)])
        print(f"  reference {s + chunk}/{len(idx)}", flush=True)
    ys = np.concatenate(out)
    RESULTS.mkdir(parents=True, exist_ok=True)
    np.savez(path, ys=ys)
    return ys


def diffrax_runner(stacked, t1, method, chunk=50):
    """Final states ``(N, 6)`` of the vmapped diffrax path (``rj.solve_traced`` with the model's breakpoints, as
    ``run_ensemble``'s members), ``chunk`` members vmapped at a time (``lax.map`` over the chunks), at traced
    tolerances."""
    n = int(stacked.params.backlash.shape[0])
    pad = -(-n // chunk) * chunk
    idx = np.minimum(np.arange(pad), n - 1)
    models = jax.tree_util.tree_map(lambda a: a[idx].reshape((pad // chunk, chunk) + a.shape[1:]) if jnp.ndim(a)
                                    else a, stacked)
    cycles = int(np.ceil(t1 / float(member(stacked, 0).mesh_period))) + 2
    config = rj.SolveConfig(solver=method, n_cycles=cycles, save_final=True, max_steps=2_000_000)
    y0 = jnp.asarray(Y_ORBIT)

    @jax.jit
    def run(models, rtol, atol):
        one = lambda m: rj.solve_traced(m, y0, 0.0, t1, rtol, atol, None, None, config).ys[-1]  # noqa: E731
        return jax.lax.map(jax.vmap(one), models).reshape((pad, 6))[:n]

    return lambda rtol, atol: jax.block_until_ready(run(models, jnp.asarray(rtol), jnp.asarray(atol)))


def error_of(ys, ref):
    ys = np.asarray(ys)
    if not np.all(np.isfinite(ys)):
        return float("inf")
    return float(np.max(np.abs(ys - ref) / np.max(np.abs(ref), axis=0)))


def numba_inputs(stacked):
    """Per-member rows for ``_numba_driveline.solve_members`` from the public model parameters."""
    p = stacked.params
    f = lambda a: np.asarray(a, dtype=float)  # noqa: E731
    i1, i2, i3, i4 = f(p.inertia1), f(p.inertia2), f(p.inertia3), f(p.inertia4)
    r3, r4 = f(p.base_radius3), f(p.base_radius4)
    u = r4 / r3
    j1, j2, j3 = i1 * i2 / (i1 + i2), i2 * i3 / (i2 + i3), i3 * i4 / (i4 + u**2 * i3)
    d3 = i3 * u**2 + i4
    c = p.clutch
    cols = [i2 / (i1 + i2) / j1, 1 / j1, i1 / (i1 + i2) / j1, 1 / j2, i3 / (i2 + i3) / j2, i2 / (i2 + i3) / j2,
            i4 / d3 / j3, 1 / j3, u * i3 / d3 * f(p.drag_torque) / j3, f(p.shaft_stiffness), f(p.shaft_damping),
            f(p.pair_stiffness), f(p.mesh_damping), f(p.backlash), f(p.backlash_width), r3, f(p.engine.mean),
            f(c.k1), f(c.k2), f(c.psi_lim), f(c.hysteresis), f(c.c1), f(c.c2), f(c.angle_width), f(c.rate_width)]
    params = np.stack(np.broadcast_arrays(*cols), axis=1)
    eng = member(stacked, 0).params.engine
    wf = float(eng.fundamental)
    lim = np.where(f(c.psi_lim) > 0, f(c.psi_lim), f(p.backlash) / r3)
    twist = f(c.k1) * lim / f(p.shaft_stiffness)
    gap = f(p.backlash) / r3
    scale = np.stack([lim, twist, gap, wf * lim, wf * twist, wf * gap], axis=1)
    n = params.shape[0]
    z1, z2 = member(stacked, 0).tooth_counts
    if p.pitch is None:
        pinion, wheel = np.zeros((n, 1)), np.zeros((n, 1))
    else:
        pinion, wheel = f(p.pitch.pinion), f(p.pitch.wheel)
    m0 = member(stacked, 0)
    return dict(params=params, scale=scale, pinion=pinion, wheel=wheel, period=float(m0.mesh_period),
                eps=float(m0.params.stiffness.eps_alpha), amps=f(eng.amplitudes), phases=f(eng.phases), wf=wf,
                contact=m0.params.damping_mode == "contact")


def check_numba_field(stacked, inputs, nd):
    rng = np.random.default_rng(3)
    worst = 0.0
    for i in range(3):
        m = member(stacked, i)
        y = rng.normal(size=6) * np.array([0.02, 1e-4, 3e-3, 4.0, 0.02, 0.5])
        t = float(rng.uniform(0, 0.03))
        cyc = int(np.floor(t / inputs["period"]))
        e = inputs["pinion"][i, cyc % inputs["pinion"].shape[1]] - inputs["wheel"][i, cyc % inputs["wheel"].shape[1]]
        got = nd.field_at(t, y, inputs["params"][i], e, inputs["period"], inputs["eps"], inputs["amps"],
                          inputs["phases"], inputs["wf"], inputs["contact"])
        ref = np.asarray(m.vector_field(t, jnp.asarray(y)))
        worst = max(worst, float(np.max(np.abs(got - ref) / np.abs(ref))))
    assert worst < 1e-12, worst
    return worst


def median_time(fn, repeats):
    fn()  # warm-up (compile)
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)), ts


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--periods", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="N = 100")
    ap.add_argument("--tag", default="")
    ap.add_argument("--diffrax", action="store_true", help="also the vmapped diffrax path (DIFFRAX_SETTINGS)")
    ap.add_argument("--settings", default=None,
                    help="engine settings steps_per_mesh:rtol,... (default " +
                    ",".join(":".join(f"{v:g}" for v in s) for s in ENGINE_SETTINGS) + ")")
    args = ap.parse_args()
    n = 100 if args.quick else args.n
    engine_settings = ENGINE_SETTINGS if args.settings is None else [
        (int(p[0]), float(p[1])) + ((float(p[2]),) if len(p) > 2 else ())
        for p in (x.split(":") for x in args.settings.split(","))]
    numba_rtols = NUMBA_RTOLS
    import _numba_driveline as nd

    stacked = ensemble(n)
    t1 = args.periods * float(member(stacked, 0).excitation_period)
    load = {"before": os.getloadavg()}
    t = time.perf_counter()
    ref = reference(stacked, t1)
    ref_s = time.perf_counter() - t
    sub = np.arange(0, n, max(1, n // 20))
    ref_loose = reference(stacked, t1, rtol=1e-11, subset=sub)
    ref_err = error_of(ref_loose, ref[sub])
    print(f"reference: {ref_s:.1f} s; rtol 1e-11 vs 1e-12 on {len(sub)} members: {ref_err:.2e}")

    inputs = numba_inputs(stacked)
    field_err = check_numba_field(stacked, inputs, nd)
    breaks = nd.breakpoints(inputs["period"], inputs["eps"], 0.0, t1)
    y0 = np.repeat(Y_ORBIT[None, :], n, axis=0)
    rows = []
    for rtol in numba_rtols:
        atol = rtol * inputs["scale"]
        run = lambda: nd.solve_members(breaks, y0, inputs["params"], atol, inputs["pinion"], inputs["wheel"],  # noqa: E731
                                       inputs["period"], inputs["eps"], inputs["amps"], inputs["phases"],
                                       inputs["wf"], inputs["contact"], rtol)
        sec, ts = median_time(run, args.repeats)
        ys, steps = run()
        err = error_of(ys, ref)
        rows.append(dict(method="numba", rtol=rtol, seconds=sec, times=ts, error=err, mean_steps=float(steps.mean())))
        print(f"numba rtol {rtol:.0e}: {sec:.3f} s, error {err:.2e}, steps/member {steps.mean():.0f}", flush=True)
    runners = {}
    for method, rtol, atol in DIFFRAX_SETTINGS if args.diffrax else []:
        if method not in runners:
            runners[method] = diffrax_runner(stacked, t1, method)
        run = functools.partial(runners[method], rtol, atol)
        t = time.perf_counter()
        ys = run()
        first = time.perf_counter() - t
        sec, ts = median_time(run, args.repeats)
        err = error_of(ys, ref)
        rows.append(dict(method="diffrax", solver=method, rtol=rtol, atol=atol, seconds=sec, times=ts,
                         first_call_s=first, error=err))
        print(f"diffrax {method} rtol {rtol:.0e} atol {atol:.0e}: {sec:.3f} s (first {first:.1f} s), error {err:.2e}",
              flush=True)
    y0j = jnp.asarray(Y_ORBIT)
    for spm, rtol, *redo in engine_settings:
        redo_rtol = redo[0] if redo else None

        def run():
            return jax.block_until_ready(rj.solve_driveline_ensemble(stacked, t1, y0=y0j, steps_per_mesh=spm,
                                                                     rtol=rtol, redo_rtol=redo_rtol))
        t = time.perf_counter()
        out = run()
        first = time.perf_counter() - t
        sec, ts = median_time(run, args.repeats)
        err = error_of(out.ys, ref)
        rows.append(dict(method="rattlejax", steps_per_mesh=spm, rtol=rtol, redo_rtol=redo_rtol or "default (rtol / 100)",
                         seconds=sec, times=ts, first_call_s=first,
                         error=err, failed=int(np.sum(np.asarray(out.code) != 0)), steps=out.steps,
                         redone_fraction=float(np.asarray(out.redone).sum() / (n * out.steps)),
                         redo_substeps_per_member=float(np.asarray(out.redo_steps).mean()),
                         passes_max=int(out.passes_max), grazed=int(np.asarray(out.grazed).sum())))
        print(f"rattlejax spm {spm} rtol {rtol:.0e} redo {redo_rtol or rtol / 100:.0e}: {sec:.3f} s (first {first:.1f} s), error {err:.2e}, "
              f"redone {rows[-1]['redone_fraction']:.3%}, failed {rows[-1]['failed']}", flush=True)
    load["after"] = os.getloadavg()

    def best(method):
        ok = [r for r in rows if r["method"] == method and r["error"] <= TARGET]
        return min(ok, key=lambda r: r["seconds"]) if ok else None

    b_rj, b_nb, b_dx = best("rattlejax"), best("numba"), best("diffrax")
    speedup = b_nb["seconds"] / b_rj["seconds"] if b_rj and b_nb else None
    speedup_dx = b_dx["seconds"] / b_rj["seconds"] if b_rj and b_dx else None
    print(f"at error <= {TARGET:g}: diffrax {b_dx and b_dx['seconds']}, speed-up vs diffrax {speedup_dx}")
    print(f"at error <= {TARGET:g}: rattlejax {b_rj and b_rj['seconds']}, numba {b_nb and b_nb['seconds']}, "
          f"speed-up vs numba {speedup}")
    save("driveline_peers" + (f"_{args.tag}" if args.tag else ""), dict(
        problem=dict(n=n, periods=args.periods, t1=t1, y0=Y_ORBIT.tolist(), variation="backlash 80-120 um, k_c1 "
                     "+-10 %, H_c +-20 %, c_c1 +-20 %, Psi_lim 16-50 mrad (uniform, seed 0)"),
        reference=dict(method="diffrax dopri8 rtol 1e-12 atol 1e-16 (rj.solve_traced, vmapped)", seconds=ref_s,
                       error_of_rtol_1e11_run=ref_err),
        numba_field_check=field_err, target=TARGET, rows=rows, best_rattlejax=b_rj, best_numba=b_nb,
        speedup_vs_numba=speedup, best_diffrax=b_dx, speedup_vs_diffrax=speedup_dx, load=load, xla_flags=os.environ.get("XLA_FLAGS", ""),
        numba_threads=int(os.environ.get("NUMBA_NUM_THREADS", os.cpu_count() or 1)),
    ))


if __name__ == "__main__":
    main()
