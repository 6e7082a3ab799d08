"""The affine ensemble engine (``rj.solve_affine``) against the independent event-located scipy reference and
against diffrax ``rj.solve``, on every regime: no impact, single-sided, double-sided, grazing, pitch jumps.

Small batches and short horizons; the batched cases share one compilation."""

import math

import numpy as np
import pytest

import rattlejax as rj
from rattlejax._solver.affine_engine import CODE_NONFINITE, CODE_OVERFLOW, small_capacity, solve_affine

from reference import reference_solution

SPAN = 0.25  # excitation periods (3 mesh periods, t* = 161)
GEAR = rj.default_gear_pair()
BASE = rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False)


def case(eta, seed, bound, mean_force=0.0):
    pitch = rj.PitchDeviations.uniform(rj.realisation_key(seed, 0), GEAR.z1, GEAR.z2, bound, bound)
    return rj.GearRattle1DOF(zeta=0.05, eta=eta, nu=BASE.nu, amplitudes=BASE.amplitudes, z1=BASE.z1,
                             mean_force=mean_force, stiffness=BASE.stiffness, pitch=pitch)


def reference(m, y0, t_end):
    y, crossings = reference_solution(
        zeta=float(m.zeta), eta=float(m.eta), nu=float(m.nu), z1=m.z1, amplitudes=np.asarray(m.amplitudes),
        mean_force=float(m.mean_force), eps=float(m.stiffness.eps_alpha), pinion=np.asarray(m.pitch.pinion),
        wheel=np.asarray(m.pitch.wheel), y0=tuple(y0), t_end=t_end, t_eval=np.array([t_end]))
    return y[-1], crossings


# single-sided (paper backlash), double-sided (small backlash), large pitch jumps (branch changes at cycle starts)
REGIMES = {"single-sided": (16.6666, 3, 0.5), "double-sided": (1.0, 2, 0.5), "pitch jumps": (3.0, 4, 2.0)}


@pytest.fixture(scope="module")
def regimes():
    ms = [case(*p) for p in REGIMES.values()]
    t_end = SPAN * float(BASE.excitation_period)
    refs = [reference(m, (0.0, 0.0), t_end) for m in ms]
    return ms, np.array([r[0] for r in refs]), [r[1] for r in refs]


def test_regimes_match_the_event_located_reference(regimes):
    ms, ref, crossings = regimes
    sides = [{c[1] for c in cr} for cr in crossings]
    assert "back" not in sides[0] and len(crossings[0]) > 5  # single-sided
    assert "back" in sides[1]  # double-sided
    r = solve_affine(rj.stack_models(ms), SPAN, steps_per_mesh=8)
    assert np.all(np.asarray(r.code) == 0)
    np.testing.assert_array_equal(np.asarray(r.crossings), [len(c) for c in crossings])
    # every step is exact to rounding: the error is the reference's own (1e-12 tolerance), not a step-size error
    err = np.max(np.abs(np.asarray(r.ys) - ref) / np.maximum(np.abs(ref), 1.0))
    assert err < 1e-9, err
    assert int(np.sum(r.multi_crossing_steps)) > 0  # 8 steps per mesh period: double crossings in one step occur


def test_regimes_match_diffrax(regimes):
    ms, _, _ = regimes
    r = solve_affine(rj.stack_models(ms), SPAN, steps_per_mesh=8)
    for i, m in enumerate(ms):
        sol = rj.solve(m, SPAN, unit="excitation", rtol=1e-10, atol=1e-10, max_steps=200_000)
        np.testing.assert_allclose(np.asarray(r.ys)[i], np.asarray(sol.ys)[-1], rtol=0, atol=1e-6)


def test_no_impact_regime_is_one_linear_map_per_step():
    m = case(16.6666, 1, 0.5, mean_force=2.0)  # a large mean load: the gap never opens
    y0 = np.array([1.25, 0.0])
    t_end = SPAN * float(BASE.excitation_period)
    ref, crossings = reference(m, y0, t_end)
    assert crossings == []
    r = solve_affine(m, SPAN, y0=y0, steps_per_mesh=8)
    assert int(r.crossings) == 0 and int(r.code) == 0
    np.testing.assert_allclose(np.asarray(r.ys), ref, rtol=0, atol=1e-10)
    sol = rj.solve(m, SPAN, unit="excitation", y0=y0, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(np.asarray(r.ys), np.asarray(sol.ys)[-1], rtol=0, atol=1e-7)


def test_damping_in_contact_only_matches_diffrax():
    m = rj.GearRattle1DOF(zeta=0.05, eta=1.0, nu=BASE.nu, amplitudes=BASE.amplitudes, z1=BASE.z1,
                          stiffness=BASE.stiffness, pitch=case(1.0, 2, 0.5).pitch, damping_mode="contact")
    r = solve_affine(m, SPAN, y0=np.zeros(2), steps_per_mesh=8)
    assert int(r.code) == 0 and int(r.crossings) > 5
    sol = rj.solve(m, SPAN, unit="excitation", rtol=1e-10, atol=1e-10, max_steps=200_000)
    np.testing.assert_allclose(np.asarray(r.ys), np.asarray(sol.ys)[-1], rtol=0, atol=1e-6)
    always = solve_affine(case(1.0, 2, 0.5), SPAN, y0=np.zeros(2), steps_per_mesh=8)
    assert np.max(np.abs(np.asarray(always.ys) - np.asarray(r.ys))) > 1e-3  # the mode matters here


def test_grazing_excursion_inside_one_node_interval_is_found_and_counted():
    # contact oscillation about the static deflection u = B0 = 1 whose first minimum dips 1e-3 below the drive
    # flank: the member is in the gap for 0.12 t*, less than one node interval (0.84 t* at 8 steps per mesh and
    # the default 8 nodes per step)
    nu = 2 * math.pi * 0.01859245
    m = rj.GearRattle1DOF(zeta=0.05, eta=5.0, nu=nu, amplitudes=[0.0], z1=24, mean_force=1.0,
                          stiffness=rj.ConstantStiffness(1.0))
    y0 = np.array([1.0, 1.265])
    ref, crossings = reference_solution(zeta=0.05, eta=5.0, nu=nu, z1=24, amplitudes=[0.0], mean_force=1.0,
                                        k_const=1.0, y0=tuple(y0), t_end=20.0, t_eval=np.array([20.0]))
    assert [c[1] for c in crossings] == ["gap", "drive"] and crossings[1][0] - crossings[0][0] < 0.2
    r = solve_affine(m, 20.0, unit="time", y0=y0, steps_per_mesh=8)
    assert int(r.crossings) == 2 and int(r.grazing) == 1 and int(r.multi_crossing_steps) == 1
    np.testing.assert_allclose(np.asarray(r.ys), ref[-1], rtol=0, atol=1e-10)
    # dropping the excursion (an end-state-only check would) changes the state far more than the tolerance
    from scipy.integrate import solve_ivp

    contact_only = solve_ivp(lambda t, y: [y[1], 1.0 - 0.1 * y[1] - y[0]], (0.0, 20.0), y0, rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(contact_only.y[:, -1] - ref[-1])) > 1e-6


def test_a_member_in_a_batch_equals_the_member_alone(regimes):
    """Bit for bit, over 2 excitation periods (186-254 crossings each): a member's root searches stop on its own
    convergence, not on its buffer neighbours' (before, the double-sided member's last bit depended on them, and a
    chaotic member amplified that into another trajectory: an ensemble's result depended on its chunk size)."""
    ms, _, _ = regimes
    together = solve_affine(rj.stack_models(ms), 2.0, steps_per_mesh=8)
    for i, m in enumerate(ms):
        alone = solve_affine(m, 2.0, steps_per_mesh=8)
        np.testing.assert_array_equal(np.asarray(together.ys)[i], np.asarray(alone.ys))
        assert int(together.crossings[i]) == int(alone.crossings) > 150


def test_a_nan_member_is_flagged_and_does_not_poison_the_others(regimes):
    ms, ref, _ = regimes
    y0 = np.zeros((3, 2))
    y0[0] = np.nan
    r = solve_affine(rj.stack_models(ms), SPAN, steps_per_mesh=8, y0=y0)
    assert int(r.code[0]) & CODE_NONFINITE and not bool(r.success[0])
    assert np.all(np.asarray(r.code)[1:] == 0)
    np.testing.assert_allclose(np.asarray(r.ys)[1:], ref[1:], rtol=0, atol=1e-9)


def test_buffer_overflow_is_flagged_never_silent(regimes):
    ms, ref, _ = regimes
    many = rj.stack_models(ms * 6)  # 18 members that all cross: more than one pass of 8 can hold
    r = solve_affine(many, SPAN, steps_per_mesh=8, capacity=8, max_passes=1)
    code = np.asarray(r.code)
    assert np.any(code & CODE_OVERFLOW)
    ok = code == 0
    err = np.abs(np.asarray(r.ys) - np.tile(ref, (6, 1)))
    assert np.all(err[ok] < 1e-9)
    # with enough passes the same capacity resolves every member
    r = solve_affine(many, SPAN, steps_per_mesh=8, capacity=8, max_passes=3)
    assert np.all(np.asarray(r.code) == 0) and int(r.passes_max) >= 2
    np.testing.assert_allclose(np.asarray(r.ys), np.tile(ref, (6, 1)), rtol=0, atol=1e-9)


def test_passes_that_hold_few_members_take_the_quarter_buffer_and_agree(regimes):
    ms, ref, _ = regimes
    many = rj.stack_models(ms * 24)  # 72 members that all cross: a pass of 64, then the 8 left in a buffer of 16
    assert small_capacity(64) == 16 and small_capacity(40) == 40
    r = solve_affine(many, SPAN, steps_per_mesh=8, capacity=64)
    assert np.all(np.asarray(r.code) == 0) and int(r.passes_max) >= 2
    np.testing.assert_allclose(np.asarray(r.ys), np.tile(ref, (24, 1)), rtol=0, atol=1e-9)
    # one buffer size (below SMALL_BUFFER_FROM): the same members to rounding, the same crossings
    one = solve_affine(many, SPAN, steps_per_mesh=8, capacity=40)
    np.testing.assert_allclose(np.asarray(r.ys), np.asarray(one.ys), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(r.crossings), np.asarray(one.crossings))


def test_poincare_samples_are_the_states_at_the_cycle_starts(regimes):
    ms, _, _ = regimes
    r = solve_affine(rj.stack_models(ms), SPAN, steps_per_mesh=8, poincare=True)
    period = float(BASE.mesh_period)
    np.testing.assert_allclose(r.poincare_times, period * np.arange(1, 4), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(r.poincare)[-1], np.asarray(r.ys), rtol=0, atol=0)
    first, _ = reference(ms[1], (0.0, 0.0), period)
    np.testing.assert_allclose(np.asarray(r.poincare)[0, 1], first, rtol=0, atol=1e-9)


def test_engine_rejects_what_it_does_not_handle():
    with pytest.raises(ValueError, match="share zeta"):
        solve_affine(rj.stack_models([case(1.0, 1, 0.5), rj.set_path(case(1.0, 2, 0.5), "zeta", 0.1)]), 0.1)
    with pytest.raises(ValueError, match="backlash_width"):
        solve_affine(rj.set_path(case(1.0, 1, 0.5), "backlash_width", 0.1), 0.1)
    with pytest.raises(ValueError, match="GearRattle1DOF"):
        solve_affine(rj.default_driveline(), 0.1)
