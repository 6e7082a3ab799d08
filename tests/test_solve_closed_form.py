"""Eq. 7 with constant stiffness and a gap that never opens is a linear oscillator: closed-form steady state."""

import numpy as np
import pytest

import rattlejax as rj

ZETA, K, B0 = 0.03, 1.0, 4.0
AMPS, PHASES = np.array([0.8, 0.3]), np.array([0.4, -1.1])
NU, Z1 = 0.9, 10


def steady_state(t):
    """z_p(t) = B0 / k + sum_l B_l |H(w_l)| sin(w_l t + phi_l - theta_l), H(w) = 1 / (k - w^2 + 2 i zeta w)."""
    w1 = 2 * NU / Z1
    z, dz = np.full_like(t, B0 / K), np.zeros_like(t)
    for l, (b, ph) in enumerate(zip(AMPS, PHASES), 1):
        w = l * w1
        h = 1.0 / (K - w**2 + 2j * ZETA * w)
        z += b * np.abs(h) * np.sin(w * t + ph + np.angle(h))
        dz += b * np.abs(h) * w * np.cos(w * t + ph + np.angle(h))
    return np.stack([z, dz], axis=-1)


def model():
    return rj.GearRattle1DOF(
        zeta=ZETA, eta=2.0, nu=NU, z1=Z1, mean_force=B0, amplitudes=AMPS, phases=PHASES,
        stiffness=rj.ConstantStiffness(K),
    )


@pytest.mark.parametrize("solver", ["tsit5", "dopri8", "kvaerno5"])
def test_linear_steady_state(solver):
    m = model()
    ts = np.linspace(0.0, 300.0, 61)
    y0 = steady_state(np.array([0.0]))[0]
    sol = rj.solve(m, 300.0, y0=y0, save=ts, solver=solver, rtol=1e-10, atol=1e-10)
    assert bool(sol.success)
    want = steady_state(ts)
    assert np.all(want[:, 0] > 0.5)  # the gap never opens: the closed form applies
    np.testing.assert_allclose(np.asarray(sol.ys), want, atol=2e-8)


def test_transient_decays_to_steady_state():
    # from rest, the free response decays like exp(-zeta t): after t = 1000, e^-30 ~ 1e-13
    m = model()
    sol = rj.solve(m, 1000.0, save=np.array([990.0, 1000.0]), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.asarray(sol.ys), steady_state(np.array([990.0, 1000.0])), atol=1e-7)


def test_contact_only_damping_is_the_same_linear_oscillator_while_in_contact():
    # damping_mode="contact" differs from the paper's damping only inside the gap; with the gap never open the
    # closed form (which has the damper acting) must hold exactly as for "always"
    m = rj.GearRattle1DOF(
        zeta=ZETA, eta=2.0, nu=NU, z1=Z1, mean_force=B0, amplitudes=AMPS, phases=PHASES,
        stiffness=rj.ConstantStiffness(K), damping_mode="contact",
    )
    ts = np.linspace(0.0, 300.0, 61)
    sol = rj.solve(m, 300.0, y0=steady_state(np.array([0.0]))[0], save=ts, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(np.asarray(sol.ys), steady_state(ts), atol=2e-8)


def test_contact_only_damping_leaves_the_free_flight_undamped():
    # inside the gap the wheel flies freely: with "contact" damping z' is constant there (no force at all),
    # with "always" it decays like exp(-2 zeta t)
    common = dict(zeta=0.05, eta=50.0, nu=NU, z1=Z1, amplitudes=[0.0], stiffness=rj.ConstantStiffness(K))
    y0 = np.array([-1.0, -0.01])  # in the gap, moving towards the back flank (reached after ~4900 t*)
    ts = np.array([0.0, 100.0])
    for mode, want in (("contact", -0.01), ("always", -0.01 * np.exp(-2 * 0.05 * 100.0))):
        m = rj.GearRattle1DOF(**common, damping_mode=mode)
        sol = rj.solve(m, 100.0, y0=y0, save=ts, rtol=1e-12, atol=1e-14)
        assert float(sol.ys[-1, 1]) == pytest.approx(want, rel=1e-9)


def test_elastic_and_damping_parts_of_the_force_match_the_closed_form():
    """solution_metrics splits the alternating mesh force into its elastic (k z) and damping (2 zeta z') parts;
    in the linear steady state both RMS values are known: sum_l (B_l |H_l|)^2 / 2 and sum_l (2 zeta w_l B_l |H_l|)^2 / 2."""
    m = model()
    w1 = 2 * NU / Z1
    period = 2 * np.pi / w1  # both harmonics repeat over the first one's period
    ts = np.linspace(0.0, 4 * period, 4 * 4096, endpoint=False)
    sol = rj.solve(m, 4 * period, y0=steady_state(np.array([0.0]))[0], save=ts, rtol=1e-10, atol=1e-10)
    amp = np.array([b * np.abs(1.0 / (K - (l * w1) ** 2 + 2j * ZETA * l * w1)) for l, b in enumerate(AMPS, 1)])
    want_e = K * np.sqrt(np.sum(amp**2) / 2)
    want_d = 2 * ZETA * np.sqrt(np.sum((amp * w1 * np.arange(1, 3)) ** 2) / 2)
    with pytest.warns(rj.NoRattleWarning):  # the gap never opens: no impact
        met = rj.solution_metrics(sol)
    assert float(met["rms_elastic_force"]) == pytest.approx(want_e, rel=1e-6)
    assert float(met["rms_damping_force"]) == pytest.approx(want_d, rel=1e-6)
    assert float(met["elastic_share"]) == pytest.approx(want_e**2 / (want_e**2 + want_d**2), rel=1e-6)
    assert int(met["impact_class"]) == 0 and not bool(met["rattles"]) and float(met["fraction_contact"]) == 1.0


def test_metrics_over_a_steady_window_and_of_a_failed_run():
    m = rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False)
    sol = rj.solve(m, 2, unit="excitation", save=4000)
    t_half = float(m.excitation_period)
    late = rj.solve(m, 2 * t_half, unit="time", save=np.asarray(sol.ts)[np.asarray(sol.ts) >= t_half])
    a, b = rj.solution_metrics(sol, steady_from=t_half), rj.solution_metrics(late)
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=1e-9, err_msg=k)
    assert bool(a["rattles"])  # the paper's data do rattle at zeta = 0.05: no warning was raised above
    with pytest.raises(ValueError, match="steady_from"):
        rj.solution_metrics(sol, steady_from=1e9)
    failed = rj.solve(m, 2, unit="excitation", save=400, max_steps=50, on_failure="ignore")
    assert not bool(failed.success)
    met = rj.solution_metrics(failed)
    assert all(np.isnan(v) for v in met.values())  # missing, never numbers over failed samples
