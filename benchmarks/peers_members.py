"""Per-member coefficients: N Eq. 7 members, each with its own zeta, nu, forcing amplitudes and pitch deviations.

Problem: the ``peers.py`` problem (paper Fig. 4 data in the periodic variant, Eq. 8 stiffness, z1 = 24) with every
member drawn around it (seed 0): ``zeta`` uniform in [0.03, 0.07], ``nu`` the paper's times a factor uniform in
[0.95, 1.05], each forcing amplitude the paper's times a factor uniform in [0.8, 1.2], pitch deviations uniform
(|x_p| < 0.5, |x_w| < 0.6, realisation r); each member runs one of its own excitation periods from rest. Error: the
worst over *all* members of ``max |y(T) - y_ref(T)| / max(|y_ref|, 1)`` against the event-located scipy DOP853
reference at 1e-12 (``tests/reference.py``, per-member coefficients; cached in ``results/`` like ``peers.py``).

Methods: ``rj.solve_affine_members`` (exact per-member step tables on the common mesh-cycle grid, compacted exact
crossings; the table build is inside every timed call) at several steps per mesh period, and the numba adaptive
Dormand-Prince ``prange`` peer with per-member coefficients (``_numba_members.py``) at several tolerances, in the
same process. Ratio: numba's time at the loosest tolerance whose worst error is <= 1e-6 over the engine's fastest
setting with worst error <= 1e-6. Writes ``results/peers_members[_TAG].json``.

Usage: ``python benchmarks/peers_members.py [--n 1000] [--repeats 5] [--processes 2] [--tag NAME]``.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests"))

import jax  # noqa: E402

import rattlejax as rj  # noqa: E402
from _common import machine, save  # noqa: E402
from peers import _reference_one  # noqa: E402

TARGET = 1e-6
REFERENCE_VERSION = 2


def members(n: int, seed: int = 0):
    base = rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False)
    gear = rj.default_gear_pair()
    out = []
    for r in range(n):
        # one generator per member: the first k members of any run are the same (a reference subset stays valid)
        rng = np.random.default_rng([seed, r])
        zeta, nu_f = rng.uniform(0.03, 0.07), rng.uniform(0.95, 1.05)
        amps = np.asarray(base.amplitudes) * rng.uniform(0.8, 1.2, np.size(base.amplitudes))
        pitch = rj.PitchDeviations.uniform(rj.realisation_key(0, r), gear.z1, gear.z2, 0.5, 0.6)
        out.append(rj.GearRattle1DOF(zeta=float(zeta), eta=float(base.eta), nu=float(base.nu) * float(nu_f),
                                     amplitudes=amps, z1=base.z1, stiffness=base.stiffness, pitch=pitch))
    return out


def references(ms, processes: int, cache: Path):
    """Reference final states ``(len(ms), 2)``, each member at its own ``t_end`` (one excitation period)."""
    kws = [dict(zeta=float(m.zeta), eta=float(m.eta), nu=float(m.nu), z1=m.z1, amplitudes=np.asarray(m.amplitudes),
                eps=float(m.stiffness.eps_alpha), pinion=np.asarray(m.pitch.pinion), wheel=np.asarray(m.pitch.wheel),
                t_end=float(m.excitation_period), t_eval=np.array([float(m.excitation_period)])) for m in ms]
    h = hashlib.sha256(f"members reference v{REFERENCE_VERSION}".encode())
    for kw in kws:
        for v in kw.values():
            h.update(np.asarray(v, dtype=float).tobytes())
    path = cache / f"peers_members_reference_{len(ms)}_{h.hexdigest()[:16]}.npz"
    if path.exists():
        return np.load(path)["ys"]
    if processes > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(processes) as pool:
            out = np.array(pool.map(_reference_one, kws, chunksize=4))
    else:
        out = np.array([_reference_one(kw) for kw in kws])
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(path, ys=out)
    return out


def error_of(ys, ref):
    ok = np.all(np.isfinite(ref), axis=-1)
    return float(np.max(np.abs(ys[ok] - ref[ok]) / np.maximum(np.abs(ref[ok]), 1.0)))


def run_engine(batch, settings, repeats):
    rows = []
    for spm in settings:
        def fn():
            r = rj.solve_affine_members(batch, 1.0, steps_per_mesh=spm)
            jax.block_until_ready(r.ys)
            return r

        t = time.perf_counter()
        r = fn()
        first = time.perf_counter() - t
        walls = []
        for _ in range(repeats):
            t = time.perf_counter()
            r = fn()
            walls.append(time.perf_counter() - t)
        code = np.asarray(r.code)
        rows.append(dict(setting=spm, wall_s=min(walls), wall_median_s=float(np.median(walls)),
                         compile_s=first - float(np.median(walls)), ys=np.asarray(r.ys), steps=r.steps,
                         buffered_fraction=int(r.buffered) / (code.size * r.steps), passes_max=int(r.passes_max),
                         failed_members=int(np.sum(code != 0)), crossings_mean=float(np.mean(r.crossings)),
                         multi_crossing_steps=int(np.sum(r.multi_crossing_steps)), grazing=int(np.sum(r.grazing))))
    return rows


def run_numba(ms, settings, repeats):
    from _numba_members import member_breakpoints, solve_members_own

    eps = float(ms[0].stiffness.eps_alpha)
    periods = np.array([float(m.mesh_period) for m in ms])
    cycles = float(ms[0].excitation_period) / float(ms[0].mesh_period)
    br = member_breakpoints(periods, eps, cycles)
    zeta = np.array([float(m.zeta) for m in ms])
    eta = np.array([float(m.eta) for m in ms])
    pin = np.stack([np.asarray(m.pitch.pinion) for m in ms])
    whl = np.stack([np.asarray(m.pitch.wheel) for m in ms])
    amps = np.stack([np.asarray(m.amplitudes) for m in ms])
    w1 = np.array([float(m.excitation_frequency) for m in ms])
    t = time.perf_counter()
    solve_members_own(br[:2], zeta[:2], eta[:2], pin[:2], whl[:2], eps, periods[:2], amps[:2], w1[:2], 1e-6, 1e-6)
    compile_s = time.perf_counter() - t
    rows = []
    for tol in settings:
        walls = []
        for _ in range(repeats):
            t = time.perf_counter()
            ys, steps = solve_members_own(br, zeta, eta, pin, whl, eps, periods, amps, w1, tol, tol)
            walls.append(time.perf_counter() - t)
        rows.append(dict(setting=tol, wall_s=min(walls), wall_median_s=float(np.median(walls)), compile_s=compile_s,
                         ys=ys, mean_steps=float(steps.mean())))
    return rows


def matched(rows):
    """The fastest row with worst error <= TARGET (None if none)."""
    ok = [r for r in rows if r["error"] <= TARGET]
    return min(ok, key=lambda r: r["wall_s"]) if ok else None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument("--settings", default="8,12,16,24")
    ap.add_argument("--tols", default="1e-7,1e-8,1e-9,1e-10")
    ap.add_argument("--tag", default="")
    ap.add_argument("--reference-only", action="store_true")
    ap.add_argument("--ref-n", type=int, default=None,
                    help="members with a reference (the first ref-n; default all): the errors are over those")
    args = ap.parse_args(argv)
    ms = members(args.n)
    t = time.perf_counter()
    k = args.n if args.ref_n is None else min(args.ref_n, args.n)
    ref = references(ms[:k], args.processes, HERE / "results")
    ref_s = time.perf_counter() - t
    print(f"reference: {k} of {args.n} members, {ref_s:.1f} s (cached when 0), unfinished: {int(np.sum(~np.isfinite(ref[:, 0])))}")
    if args.reference_only:
        return
    load_before = os.getloadavg()
    batch = rj.stack_models(ms)
    eng = run_engine(batch, [int(s) for s in args.settings.split(",")], args.repeats)
    nb = run_numba(ms, [float(s) for s in args.tols.split(",")], args.repeats)
    for rows, name in ((eng, "members"), (nb, "numba")):
        for r in rows:
            r["error"] = error_of(r.pop("ys")[:k], ref)
            print(f"{name:8s} setting {r['setting']:>8g}: {r['wall_s'] * 1e3:9.2f} ms (median "
                  f"{r['wall_median_s'] * 1e3:.2f}), worst error over all members {r['error']:.2e}")
    me, mn = matched(eng), matched(nb)
    speedup = None if me is None or mn is None else mn["wall_s"] / me["wall_s"]
    print(f"speedup vs numba at worst error <= {TARGET:g}: {speedup}")
    payload = dict(problem=dict(n=args.n, zeta=[0.03, 0.07], nu_factor=[0.95, 1.05], amplitude_factor=[0.8, 1.2],
                                horizon="one excitation period per member", seed=0,
                                error_over_members=k),
                   target=TARGET, members=eng, numba=nb, speedup_vs_numba=speedup,
                   matched=dict(members=None if me is None else me["setting"], numba=None if mn is None else mn["setting"]),
                   load_before=list(load_before), load_after=list(os.getloadavg()), reference_s=ref_s,
                   xla_flags=os.environ.get("XLA_FLAGS", ""), machine=machine())
    path = save("peers_members" + (f"_{args.tag}" if args.tag else ""), payload)
    print(f"saved {path}")


if __name__ == "__main__":
    main()
