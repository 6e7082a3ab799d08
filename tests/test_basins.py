"""Coexisting attractors and basins: a bistable pre-loaded backlash oscillator, the grouping rules."""

import numpy as np
import pytest

import rattlejax as rj
from rattlejax._basins import basins, group_attractors
from rattlejax._periodic_orbit import periodic_orbit

W, B1, ZETA, B0 = 0.8, 0.2, 0.02, 1.0


@pytest.fixture(scope="module")
def bistable():
    # constant stiffness, mean load B0 = 1, backlash 2, forcing at w = 0.8 below the natural frequency 1: a small
    # contact-free orbit (the linear steady state, amplitude 0.56 < B0) coexists with a large double-sided one
    m = rj.GearRattle1DOF(zeta=ZETA, eta=2.0, nu=12 * W, z1=24, amplitudes=[B1], mean_force=B0,
                          stiffness=rj.ConstantStiffness(1.0))
    return m, basins(m, np.linspace(-3, 4, 6), np.linspace(-3, 3, 6), transient=200, window=3)


def test_two_coexisting_orbits_with_their_basins(bistable):
    m, b = bistable
    assert b.label.shape == (6, 6) and bool(b.success.all()) and b.multistable
    assert [(a.period, rj.IMPACT_CLASSES[a.impact_class]) for a in b.attractors] == [(12, "double-sided"),
                                                                                    (12, "none")]
    assert sum(a.count for a in b.attractors) == 36 and b.fractions.sum() == pytest.approx(1.0)
    assert 0 < b.fractions[1] < b.fractions[0]
    assert np.all(b.label[b.impact_class == 0] == 1) and np.all(b.label[b.impact_class == 2] == 0)
    assert set(np.unique(b.label)) == {0, 1}


def test_attractors_agree_with_the_closed_form_and_with_shooting(bistable):
    m, b = bistable
    quiet, rattle = b.attractors[1], b.attractors[0]
    # the contact-free attractor is the linear steady state z = B0 + Im(H B1 exp(i w t))
    h = B1 / (1 - W**2 + 2j * ZETA * W)
    phase = np.exp(1j * W * b.t_end)
    np.testing.assert_allclose(quiet.state, [B0 + (h * phase).imag, (1j * W * h * phase).imag], atol=1e-6)
    # the rattling attractor is a stable periodic orbit: shooting from it converges without moving far
    o = periodic_orbit(m, 1.0, y0=rattle.state, t0=b.t_end)
    assert bool(o.converged) and bool(o.stable)
    np.testing.assert_allclose(o.y0, rattle.state, atol=1e-4)
    assert float(o.liouville) == pytest.approx(-2 * ZETA, rel=1e-6)


def test_basin_plot(bistable, tmp_path):
    _, b = bistable
    b.plot(path=tmp_path / "basins.png")
    assert (tmp_path / "basins.png").stat().st_size > 0
    assert "period 12, none" in b.summary()


def test_grouping_rules():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(4, 2))            # a period-4 cycle
    c = rng.normal(size=(4, 2)) + 5.0      # another period-4 cycle
    cycles = np.stack([a, np.roll(a, 2, axis=0), np.roll(a, 1, axis=0), c, a, a, a])
    period = np.array([4, 4, 4, 4, 0, 0, 4])
    impact = np.array([2, 2, 2, 2, 2, 1, 2])
    ok = np.array([True, True, True, True, True, True, False])
    labels, reps = group_attractors(cycles, period, impact, ok, shift=2, tol=1e-9)
    # a shift by a whole forcing period (2 samples) is the same attractor; by one sample it is not
    assert labels[1] == labels[0] and labels[2] != labels[0]
    assert labels[3] not in (labels[0], labels[2])
    # aperiodic members group by impact class; a failed member gets -1
    assert labels[4] != labels[5] and labels[6] == -1
    assert len(reps) == 5 and len(set(labels[:6])) == 5


def test_bad_basin_arguments():
    m = rj.GearRattle1DOF.paper_fig4(pitch_errors=False)
    with pytest.raises(ValueError, match="components"):
        basins(m, [0.0], [0.0], components=(0, 0))
    with pytest.raises(ValueError, match="max_period"):
        basins(m, [0.0], [0.0], window=1.0, max_period=12)
