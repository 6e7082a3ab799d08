"""Lyapunov exponents: linear systems, the Liouville identity of Eq. 7, chaotic references, Floquet theory."""

import math

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rattlejax as rj
from rattlejax._dynamics.lyapunov import _tangent_field


def test_linear_system_exponents_are_real_parts_of_eigenvalues():
    a = jnp.array([[-0.1, 2.0, 0.0], [-2.0, -0.1, 0.0], [0.0, 0.0, -0.5]])  # eigenvalues -0.1 +- 2i, -0.5
    r = rj.lyapunov_spectrum(lambda t, y, args: a @ y, jnp.array([1.0, 0.0, 1.0]), duration=20.0, interval=0.5,
                             rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(r.exponents, [-0.1, -0.1, -0.5], atol=1e-7)
    assert bool(r.success)


@pytest.mark.parametrize("stiffness", ["sato", "constant"])
def test_eq7_exponents_sum_to_minus_two_zeta(stiffness):
    # Liouville: the trace of the Jacobian of Eq. 7 is -2 zeta whatever the stiffness, backlash and errors
    rng = np.random.default_rng(0)
    pitch = rj.PitchDeviations(rng.uniform(-0.5, 0.5, 24), rng.uniform(-0.6, 0.6, 50))
    k = rj.SatoStiffness(1.65) if stiffness == "sato" else rj.ConstantStiffness(1.2)
    m = rj.GearRattle1DOF(zeta=0.013, eta=3.0, nu=0.4, z1=24, amplitudes=[0.6, 0.15], stiffness=k, pitch=pitch)
    r = rj.lyapunov_spectrum(m, duration=40, unit="mesh", rtol=1e-10, atol=1e-10)
    assert float(jnp.sum(r.exponents)) == pytest.approx(-2 * 0.013, rel=1e-7)


def test_a_failed_spectrum_warns_and_a_duration_in_the_wrong_unit_says_how_it_was_read():
    a = jnp.array([[-0.1, 2.0], [-2.0, -0.1]])
    with pytest.warns(rj.RattlejaxSolverWarning, match="not valid"):
        r = rj.lyapunov_spectrum(lambda t, y, args: a @ y, jnp.array([1.0, 0.0]), duration=20.0, interval=0.5,
                                 max_steps_per_interval=2)
    assert not bool(r.success)
    # the tutorial's call without unit=: 200 read as t*, 4 mesh periods, fewer than the 10 blocks
    m = rj.GearRattle1DOF.paper_fig4(pitch_errors=False)
    with pytest.raises(ValueError, match="duration = 200 read in unit = 'time': 200 t\\*"):
        rj.lyapunov_spectrum(m, duration=200, transient=20)


def test_lorenz_against_published_exponents():
    # Lorenz (sigma, rho, beta) = (10, 28, 8/3): 0.9056, 0, -14.5723 (Sprott 2003, Table A.1); sum = -41/3
    lorenz = lambda t, y, a: jnp.stack([10 * (y[1] - y[0]), y[0] * (28 - y[2]) - y[1], y[0] * y[1] - 8 / 3 * y[2]])
    r = rj.lyapunov_spectrum(lorenz, jnp.array([1.0, 1.0, 1.0]), duration=200, transient=20, interval=0.5)
    lam = np.asarray(r.exponents)
    assert float(jnp.sum(r.exponents)) == pytest.approx(-41 / 3, rel=1e-6)
    assert abs(lam[0] - 0.9056) < max(0.05, 3 * float(r.stderr[0]))
    assert abs(lam[1]) < 0.05
    assert abs(lam[2] + 14.5723) < 0.1


def test_rossler_against_published_exponents():
    # Rossler (a, b, c) = (0.2, 0.2, 5.7): 0.0714, 0, -5.3943 (Sprott 2003, Table A.1)
    ross = lambda t, y, a: jnp.stack([-y[1] - y[2], y[0] + 0.2 * y[1], 0.2 + y[2] * (y[0] - 5.7)])
    r = rj.lyapunov_spectrum(ross, jnp.array([1.0, 1.0, 0.0]), duration=2000, transient=100, interval=1.0)
    lam = np.asarray(r.exponents)
    assert abs(lam[0] - 0.0714) < max(0.01, 3 * float(r.stderr[0]))
    assert abs(lam[1]) < 0.01
    assert abs(lam[2] + 5.3943) < 0.05


def test_jvp_tangent_matches_finite_difference_tangent():
    m = rj.GearRattle1DOF.paper_fig4()
    y0 = jnp.array([-3.0, 0.4])
    v = jnp.array([0.6, -0.8])
    t1 = float(m.mesh_period)
    ctrl = diffrax.PIDController(rtol=1e-12, atol=1e-12)
    ctrl = diffrax.ClipStepSizeController(ctrl, jump_ts=m.breakpoint_times(0.0, 3)[1], step_ts=m.breakpoint_times(0.0, 3)[0])
    sol = diffrax.diffeqsolve(diffrax.ODETerm(_tangent_field(m.vector_field)), diffrax.Dopri8(), 0.0, t1, None,
                              (y0, v[:, None]), stepsize_controller=ctrl, max_steps=100_000)
    tangent = np.asarray(sol.ys[1][-1][:, 0])
    h = 1e-6
    plus = rj.solve(m, t1, y0=y0 + h * v, solver="dopri8", rtol=1e-13, atol=1e-13).ys[-1]
    minus = rj.solve(m, t1, y0=y0 - h * v, solver="dopri8", rtol=1e-13, atol=1e-13).ys[-1]
    fd = np.asarray((plus - minus) / (2 * h))
    np.testing.assert_allclose(tangent, fd, rtol=1e-5, atol=1e-6)


def test_periodic_case_matches_floquet_multipliers():
    m = rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False)
    period = float(m.excitation_period)  # the forcing period = 12 mesh periods, the period of the system
    # zeta = 0.05 forgets the start within ~100 t* (a period is 645 t*): five periods put it on the orbit
    y_orbit = rj.solve(m, 5, unit="excitation", rtol=1e-11, atol=1e-11).ys[-1]
    cfg = rj.SolveConfig(n_cycles=16, save_final=True, max_steps=200_000, adjoint="forward")
    flow = lambda y: rj.solve_traced(m, y, 5 * period, 6 * period, 1e-10, 1e-10, None, None, cfg).ys[-1]
    np.testing.assert_allclose(flow(y_orbit), y_orbit, atol=1e-6)  # it is on the periodic orbit
    mu = np.linalg.eigvals(np.asarray(jax.jacfwd(flow)(y_orbit)))
    # Liouville for the monodromy matrix: det = exp(-2 zeta T)
    assert np.prod(mu).real == pytest.approx(math.exp(-2 * 0.05 * period), rel=1e-4)
    floquet = np.sort(np.log(np.abs(mu)) / period)[::-1]
    r = rj.lyapunov_spectrum(m, y_orbit, duration=10, unit="excitation", rtol=1e-10, atol=1e-10)
    assert float(r.exponents[0]) < 0
    np.testing.assert_allclose(np.asarray(r.exponents), floquet, rtol=0.02)
    # the derivative-free two-trajectory estimate agrees with the largest exponent
    two = rj.largest_lyapunov_two_trajectory(m, y_orbit, duration=4 * period)
    assert two == pytest.approx(floquet[0], rel=0.05)


def test_driveline_with_exact_friction_sign_is_refused():
    p = rj.default_driveline_parameters()
    clutch = rj.DualStageClutch(p.clutch.k1, p.clutch.k2, p.clutch.psi_lim, p.clutch.hysteresis, p.clutch.c1, p.clutch.c2)
    m = rj.Driveline3DOF(rj.default_driveline_parameters(clutch=clutch))
    with pytest.raises(ValueError, match="rate_width"):
        rj.lyapunov_spectrum(m, duration=10, unit="mesh")


@pytest.mark.parametrize("kwargs,match", [(dict(duration=-1.0), "duration"), (dict(duration=10.0, k=5), "k"),
                                          (dict(duration=10.0, unit="mesh"), "unit"), (dict(duration=3.0), "n_blocks")])
def test_bad_lyapunov_arguments(kwargs, match):
    f = lambda t, y, a: -y
    with pytest.raises(ValueError, match=match):
        rj.lyapunov_spectrum(f, jnp.ones(2), **kwargs)


def test_map_members_equal_single_calls_and_keep_their_shape():
    base = rj.GearRattle1DOF.paper_fig4(pitch_errors=False)
    etas, zetas = [4.0, 16.6666], [1e-3, 5e-2]
    diffrax = rj.SolverSettings(rtol=1e-10, atol=1e-10, engine="diffrax")
    r = rj.lyapunov_map(base, eta=etas, zeta=zetas, duration=20, unit="mesh", solver=diffrax)
    assert r.exponents.shape == (2, 2, 1) and r.running.shape == (2, 2, 20, 1)
    assert bool(r.success.all()) and r.engine == "diffrax"
    # the default engine is the exact affine one ("auto"); its largest exponent is diffrax's up to diffrax's
    # integration error, far inside the block spread of the run (periodic members at zeta = 5e-2; rattling ones
    # at zeta = 1e-3, where diffrax at 1e-10 is 4e-5 off and at 1e-12 4e-8: the chaotic member amplifies its
    # error); k = 2 also gives Liouville's sum (the same compilation as tests/test_lyapunov_affine.py)
    a = rj.lyapunov_map(base, eta=etas, zeta=zetas, duration=20, unit="mesh", k=2)
    assert a.engine == "affine" and a.engine_reason is None and bool(a.success.all())
    # both carry Eq. 7's time unit, and a map drawn from the result alone titles its exponents with it
    assert r.time_unit == a.time_unit == "t*"
    ax = rj.plot_lyapunov_map(a, grid={"eta": etas, "zeta": zetas})
    assert ax.get_title() == "Largest Lyapunov exponent (per unit t*)"
    assert (ax.get_ylabel(), ax.get_xlabel()) == ("eta [x_st]", "zeta")  # units from the path table; zeta is a ratio
    with pytest.raises(ValueError, match=r"give the map's axes, eta = \.\.\. and zeta = \.\.\..*shape \(2, 2\)"):
        rj.plot_lyapunov_map(a)  # was an IndexError deep in the plotting
    assert np.all(np.abs(a.exponents[..., 0] - r.exponents[..., 0]) <= 0.05 * r.stderr[..., 0] + 1e-8)
    np.testing.assert_allclose(a.exponents.sum(-1), np.broadcast_to(-2 * np.asarray(zetas), (2, 2)), rtol=1e-10)
    for i, e in enumerate(etas):
        for j, z in enumerate(zetas):
            m = rj.GearRattle1DOF.paper_fig4(pitch_errors=False, eta=e, zeta=z)
            single = rj.lyapunov_spectrum(m, duration=20, unit="mesh", k=1, rtol=1e-10, atol=1e-10)
            assert float(r.exponents[i, j, 0]) == pytest.approx(float(single.exponents[0]), abs=1e-6)
    with pytest.raises(ValueError, match="zeta"):
        rj.lyapunov_map(base, eta=[4.0], zeta=[-1.0], duration=20, unit="mesh")


def test_a_failed_map_member_has_nan_exponents_and_is_reported():
    """A member whose solve hits its step limit has no exponents: NaN (not the finite partial sums of the steps it
    took) and a warning naming how many failed."""
    m = rj.GearRattle1DOF.paper_fig4(zeta=0.01, pitch_errors=False)
    kw = dict(eta=np.array([4.0]), zeta=np.array([0.01]), duration=2, transient=1)
    with pytest.warns(UserWarning, match="1 of 1 members failed"):
        bad = rj.lyapunov_map(m, solver=rj.SolverSettings(engine="diffrax", max_steps=50), **kw)
    # (before: the finite partial sums of the steps it took, success False beside them)
    assert not bool(np.any(bad.success)) and np.all(np.isnan(bad.exponents)) and np.all(np.isnan(bad.stderr))


@pytest.mark.parametrize("kw, name", [(dict(duration=0.0), "duration"), (dict(duration=-100.0), "duration"),
                                      (dict(duration=20.0), "duration"), (dict(duration=1000.0, interval=0.0), "interval"),
                                      (dict(duration=1000.0, transient=-1.0), "transient")])
def test_two_trajectory_estimate_refuses_a_span_without_an_interval(kw, name):
    """A duration shorter than one renormalisation interval (0, negative, under a mesh period) or a zero interval
    gave NaN, -0.0 or a ZeroDivisionError; now the parameter is named, before anything is solved."""
    m = rj.GearRattle1DOF.paper_fig4(pitch_errors=False)
    with pytest.raises(ValueError, match=name):
        rj.largest_lyapunov_two_trajectory(m, **kw)
