"""The fused event-located engine against the independent scipy reference: order of convergence, batching."""

import numpy as np
import pytest

import rattlejax as rj


from reference import reference_solution


def case(seed):
    gear = rj.default_gear_pair()
    base = rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False)
    return rj.GearRattle1DOF(
        zeta=0.05, eta=base.eta, nu=base.nu, amplitudes=base.amplitudes, z1=base.z1, stiffness=base.stiffness,
        pitch=rj.PitchDeviations.uniform(rj.realisation_key(seed, 0), gear.z1, gear.z2, 0.5, 0.6))


@pytest.fixture(scope="module")
def members_and_reference():
    ms = [case(s) for s in (1, 2)]
    t_end = 0.5 * float(ms[0].excitation_period)
    ref = []
    for m in ms:
        y, crossings = reference_solution(zeta=0.05, eta=float(m.eta), nu=float(m.nu), z1=m.z1,
                                          amplitudes=np.asarray(m.amplitudes), eps=float(m.stiffness.eps_alpha),
                                          pinion=np.asarray(m.pitch.pinion), wheel=np.asarray(m.pitch.wheel),
                                          t_end=t_end, t_eval=np.array([t_end]))
        assert len(crossings) > 10  # the span has many backlash crossings
        ref.append(y[-1])
    return ms, np.array(ref)


def test_fifth_order_convergence_through_backlash_crossings(members_and_reference):
    ms, ref = members_and_reference
    batch = rj.stack_models(ms)
    steps = np.array([160, 320])
    errs = []
    for spm in steps:
        ys, missed = rj.solve_event_rk(batch, 0.5, steps_per_mesh=int(spm))
        assert float(missed) == 0.0
        errs.append(np.max(np.abs(np.asarray(ys) - ref)))
    order = np.log(errs[0] / errs[1]) / np.log(2.0)
    # Dormand-Prince 5 with the kinks located: order ~5 (without location a kink costs ~1-2 orders)
    assert order > 4.0, (errs, order)
    assert errs[1] < 5e-6, errs  # measured 1.6e-6 at 320 steps per mesh period


def test_a_member_in_a_batch_equals_the_member_alone(members_and_reference):
    ms, _ = members_and_reference
    together, _ = rj.solve_event_rk(rj.stack_models(ms), 0.5, steps_per_mesh=160)
    # member 1 beside a copy of itself, not beside member 0: a batch of the same size reuses the compiled program
    # (a batch of one compiled for 20 s); the members cross at different times, so a leak between them would show
    alone, _ = rj.solve_event_rk(rj.stack_models([ms[1], ms[1]]), 0.5, steps_per_mesh=160)
    np.testing.assert_allclose(np.asarray(together)[1], np.asarray(alone)[0], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(np.asarray(alone)[1], np.asarray(alone)[0], rtol=0, atol=0)


def test_engine_rejects_what_it_does_not_handle():
    ms = [case(1), rj.set_path(case(2), "nu", 0.2)]
    with pytest.raises(ValueError, match="share nu"):
        rj.solve_event_rk(rj.stack_models(ms), 1.0)
    with pytest.raises(ValueError, match="backlash_width"):
        rj.solve_event_rk(rj.stack_models([rj.set_path(case(1), "backlash_width", 0.1)]), 1.0)
    with pytest.raises(ValueError, match="GearRattle1DOF"):
        rj.solve_event_rk(rj.default_driveline(), 1.0)
