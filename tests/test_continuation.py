"""Continuation of periodic branches: the linear (contact-free) branch against its closed form, a grazing point
against the closed-form amplitude, Liouville's identity along the branch, the multiple-shooting system.

Both branches continue the same model structure in ``B1`` at one excitation period (12 mesh periods, 12
segments), so the compiled shooting, first-guess and flank-margin functions are shared by the two tests."""

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

import rattlejax as rj
from rattlejax._dynamics.multiple_shooting import cyclic_jacobian, monodromy_product

ZETA, B0, B1, W = 0.02, 1.0, 0.2, 0.8
STEP = 0.04


def oscillator(w=W, b1=B1):
    # constant mesh stiffness 1 (natural frequency 1), mean load B0, one harmonic B1 sin(w t), backlash 2
    return rj.GearRattle1DOF(zeta=ZETA, eta=2.0, nu=12 * w, z1=24, amplitudes=[b1], mean_force=B0,
                             stiffness=rj.ConstantStiffness(1.0))


def linear_orbit(b1, w=W):
    """The contact-free steady state z = B0 + Im(H B1 exp(i w t)), H = 1 / (1 - w^2 + 2 i zeta w), at t = 0, and
    its amplitude |H| B1."""
    h = b1 / (1 - w**2 + 2j * ZETA * w)
    return np.array([B0 + h.imag, (1j * w * h).imag]), abs(h)


@pytest.fixture(scope="module")
def branch():
    # in contact with the drive flank (a linear oscillator) until the amplitude |H| B1 reaches B0 at B1 = 0.361
    return rj.continue_orbit(oscillator(), "B1", 0.12, 0.48, linear_orbit(0.12)[0], step=STEP, rtol=1e-10,
                             atol=1e-10)


def test_linear_branch_is_the_closed_form_forced_response(branch):
    quiet = branch.impact_class == 0
    assert quiet.sum() >= 5 and quiet[0]
    expected = np.stack([linear_orbit(b)[0] for b in branch.values[quiet]])
    np.testing.assert_allclose(branch.y0[quiet], expected, atol=1e-7)
    # the multipliers of a linear oscillator over one period T = 2 pi / w: exp((-zeta +- i sqrt(1 - zeta^2)) T)
    T = 2 * np.pi / W
    lam = -ZETA + 1j * math.sqrt(1 - ZETA**2)
    mu = np.sort_complex(branch.multipliers[quiet])
    np.testing.assert_allclose(mu, np.sort_complex(np.broadcast_to([np.exp(lam * T), np.exp(np.conj(lam) * T)],
                                                                   mu.shape)), atol=1e-7)
    assert np.all(branch.stable[quiet])
    np.testing.assert_allclose(branch.period, T, rtol=1e-12)


def test_liouville_along_the_branch(branch):
    assert branch.multipliers.dtype.kind == "c"  # complex as documented
    # trace of the Jacobian = -2 zeta everywhere (damping always acting), impacts or not
    np.testing.assert_allclose(branch.liouville, -2 * ZETA, rtol=1e-6)


def test_grazing_where_the_closed_form_amplitude_reaches_the_mean_load(branch):
    # the contact-free orbit leaves the drive flank when its amplitude |H(w)| B1 reaches B0: min d = 0
    b_graze = brentq(lambda b: linear_orbit(b)[1] - B0, 0.12, 0.48)
    graze = branch.of_kind("grazing-drive")
    assert len(graze) >= 1, branch.summary()
    g = graze[0]
    lo, hi = g.bracket
    # the margins are sampled extremes (64 per mesh period, parabola-refined), so the bracket may miss the
    # exact value by their error: ~1e-7 in d, ~1e-7 / |H| in B1 here
    assert lo - 1e-6 <= b_graze <= hi + 1e-6
    # bisection (8 halvings of the step, fewer if the step was halved), then interpolation in the last bracket
    assert hi - lo < STEP / 2**7 and g.value == pytest.approx(b_graze, abs=0.1 * (hi - lo) + 1e-6)
    assert not branch.of_kind("period-doubling") and not branch.of_kind("neimark-sacker")


def test_branch_plot(branch, tmp_path):
    import dataclasses

    ax = branch.plot(path=tmp_path / "branch.png")
    assert (tmp_path / "branch.png").stat().st_size > 5_000 and ax.get_xlabel() == "B1"
    assert "grazing-drive" in branch.summary()
    # no diagram drawn, none named; the legend names what is drawn: stable points, unstable ones only if any
    assert ax.get_title() == "Periodic branch in B1"
    labels = ax.get_legend_handles_labels()[1]
    assert ("branch, stable" in labels) == bool(branch.stable.any())
    assert ("branch, unstable" in labels) == bool((~branch.stable).any())
    assert "grazing-drive" in labels
    # this branch ends before its stop (Newton fails past the graze, where the orbit starts to impact): its last
    # point is marked with the reason; one that reached its stop is not marked, one that ended at a fold says so
    assert branch.end.startswith("Newton failed") and "fold" not in branch.end
    assert [lab for lab in labels if lab.startswith("branch ends")] == ["branch ends: Newton failed"]
    full = dataclasses.replace(branch, end="reached stop").plot(path=tmp_path / "full.png")
    assert not any(lab.startswith("branch ends") for lab in full.get_legend_handles_labels()[1])
    folded = dataclasses.replace(branch, end=f"Newton failed beyond B1 = {branch.values[-1]:.6g} with step 0.001 "
                                             "< min_step (a multiplier near +1: a fold)")
    labels = folded.plot(path=tmp_path / "folded.png").get_legend_handles_labels()[1]
    assert "branch ends: a fold (multiplier near +1)" in labels


def test_multiple_shooting_jacobian_is_the_cyclic_block_system():
    # r_i = phi_{i-1}(Y_{i-1}) - Y_i with linear segment maps Y -> A_i Y: its Jacobian, and the product of
    # the A_i is the monodromy (for N = 1 the system is single shooting, M - I)
    rng = np.random.default_rng(1)
    a = rng.normal(size=(3, 2, 2))
    y = rng.normal(size=(3, 2))
    r = lambda ys: (np.roll(np.einsum("kij,kj->ki", a, ys), 1, axis=0) - ys).ravel()
    jac = np.stack([(r(y + 1e-7 * e.reshape(3, 2)) - r(y - 1e-7 * e.reshape(3, 2))) / 2e-7 for e in np.eye(6)], 1)
    np.testing.assert_allclose(np.asarray(cyclic_jacobian(jnp.asarray(a))), jac, atol=1e-7)
    np.testing.assert_allclose(np.asarray(monodromy_product(jnp.asarray(a))), a[2] @ a[1] @ a[0], atol=1e-12)
    np.testing.assert_allclose(np.asarray(cyclic_jacobian(jnp.asarray(a[:1]))), a[0] - np.eye(2), atol=1e-15)


def test_bad_continuation_arguments():
    m = oscillator()
    with pytest.raises(ValueError, match="start != stop"):
        rj.continue_orbit(m, "nu", 8.0, 8.0, [1.0, 0.0])
    with pytest.raises(ValueError, match="min_step"):
        rj.continue_orbit(m, "nu", 8.0, 9.0, [1.0, 0.0], step=0.1, min_step=0.2)
    with pytest.raises(ValueError, match="B3"):
        rj.continue_orbit(m, "B3", 0.1, 0.2, [1.0, 0.0])
    with pytest.raises(ValueError, match="y0"):
        rj.continue_orbit(m, "nu", 8.0, 9.0, [1.0])


def test_period_doubling_agrees_with_the_brute_force_diagram():
    # below resonance (w = 0.6) a double-sided rattle orbit of one forcing period loses stability as B1 falls: a
    # real multiplier passes -1. Brute force from the orbit's state at the located point, 500 forcing periods per
    # value (|mu|^500 < 1e-5 one step above the point): period 12 above, 24 below, the change within one step.
    m = oscillator(w=0.6)  # the structure of the linear branch's model: its compiled steps are reused
    step = 0.05
    br = rj.continue_orbit(m, "B1", 2.25, 2.20, [-0.64, 2.95], step=step, rtol=1e-10, atol=1e-10)
    pd = br.of_kind("period-doubling")
    assert len(pd) == 1, br.summary()
    p = pd[0]
    assert p.multiplier.real == pytest.approx(-1.0, abs=0.01) and p.bracket[1] - p.bracket[0] < step / 2**6
    assert np.all(br.stable[br.values > p.value]) and not np.any(br.stable[br.values < p.value])
    np.testing.assert_allclose(br.liouville, -2 * ZETA, rtol=1e-6)
    values = np.array([2.20, 2.25])
    def set_b1(model, value):
        return eqx.tree_at(lambda q: q.amplitudes, model, jnp.asarray(model.amplitudes).at[0].set(value))

    d = rj.bifurcation_diagram(m, set_b1, values, transient_cycles=6000, n_samples=96, y0=p.y0)
    assert d.period.tolist() == [24, 12]
    above = values[d.period == 12].min()
    below = values[d.period == 24].max()
    assert below < p.value < above and above - below <= step + 1e-12
