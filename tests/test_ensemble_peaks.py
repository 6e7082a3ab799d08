"""Ensemble extremes between the statistics' samples: the cubic Hermite interpolant's interior extreme on a
sinusoid against the closed form, and the peak force and impact counts of a rattling orbit against a dense,
tight, independent diffrax run (the statistics take 32 samples per mesh cycle, about three per contact
oscillation in the paper's case: the largest sample read the peak 12 % low, and missed back-flank impacts)."""

import math

import numpy as np
import pytest

import rattlejax as rj
from rattlejax._ensembles.sample_statistics import hermite_extremes


@pytest.mark.parametrize("per_period, bound", [(4, 0.016), (6, 0.0031)])
def test_interior_extreme_of_a_sinusoid(per_period, bound):
    # x = sin(t) sampled with its rate cos(t): the interpolant's largest interior value over all phases of the
    # samples is within the bound of 1 (the larger sample alone is 1 - cos(pi / per_period) low: 29 %, 13 %)
    h = 2 * math.pi / per_period
    worst, worst_sample = 0.0, 0.0
    for phase in np.linspace(0.0, h, 41):
        t = phase + h * np.arange(per_period + 1)
        x, r = np.sin(t), np.cos(t)
        best = x.max()
        for s, xs, valid in hermite_extremes(x[:-1], r[:-1], x[1:], r[1:], h):
            s, xs, valid = np.asarray(s), np.asarray(xs), np.asarray(valid)
            assert np.all((s[valid] > 0) & (s[valid] < 1))
            best = max(best, xs[valid].max(initial=-np.inf))
        worst = max(worst, abs(best - 1.0))
        worst_sample = max(worst_sample, 1.0 - x.max())
    assert worst < bound < worst_sample / 4
    # a monotone interval has no interior extreme
    assert not any(bool(v) for _, _, v in hermite_extremes(0.0, 1.0, 1.0, 1.0, 1.0))


def test_peak_force_and_impacts_of_a_rattling_orbit_match_a_dense_run():
    # zeta = 0.05, no pitch errors: a periodic double-sided orbit (12 drive and 10 back impacts over the window),
    # so the engine's trajectory and diffrax's are the same one and the window's extremes are comparable
    m = rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False)
    transient, duration = 4, 2  # excitation periods
    tz, cycles = float(m.mesh_period), float(m.excitation_period) / float(m.mesh_period)
    t0 = (round(transient * cycles) + 1) * tz  # the statistics' window: from the cycle after the transient
    n = round(duration * cycles)
    ts = t0 + tz * np.arange(n * 1024) / 1024  # 1024 samples per mesh cycle (the window's end excluded)
    sol = rj.solve(m, float(ts[-1]), unit="time", save=ts, rtol=1e-11, atol=1e-11)
    force = np.asarray(sol.mesh_force())
    d = np.asarray(sol.mesh_deflection())
    drive, back = d > 0, d < -float(m.backlash_gap)
    ref_impacts, ref_back = int(np.sum(~drive[:-1] & drive[1:])), int(np.sum(~back[:-1] & back[1:]))
    coarse = force[::32]  # the statistics' own samples: the problem this fixes
    assert coarse.max() < 0.9 * force.max()
    for engine in ("affine", "diffrax"):
        ds = rj.run_ensemble(m, transient=transient, duration=duration, progress=False,
                             solver=rj.SolverSettings(engine=engine, rtol=1e-10, atol=1e-10))
        assert ds.attrs["engine"] == engine
        assert float(ds.force_max) == pytest.approx(force.max(), rel=0.02)  # measured 1.4 % low
        assert float(ds.force_min) == pytest.approx(force.min(), rel=0.005)
        assert float(ds.deflection_max) == pytest.approx(d.max(), rel=0.02)
        assert (int(ds.drive_impacts), int(ds.back_impacts)) == (ref_impacts, ref_back) == (12, 10)
