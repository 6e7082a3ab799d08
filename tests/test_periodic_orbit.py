"""Periodic orbits by shooting: Liouville, finite-difference monodromy through impacts, the linear closed form,
vmapped members."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rattlejax as rj
from rattlejax._dynamics.periodic_orbit import periodic_orbit

ZETA = 0.02
SETTINGS = dict(solver="dopri8", rtol=1e-12, atol=1e-12, tol=1e-11)


@pytest.fixture(scope="module")
def model():
    return rj.GearRattle1DOF.paper_fig4(zeta=ZETA, pitch_errors=False)


@pytest.fixture(scope="module")
def orbit(model):
    # one excitation period (12 mesh periods), from a guess near the back flank
    return periodic_orbit(model, 1.0, y0=[-16.6, 0.0], **SETTINGS)


@pytest.fixture(scope="module")
def reference_flow(model, orbit):
    """An independent flow over one period (rj.solve, adaptive dopri8 at 1e-12 without the tangent in the error
    control), saved densely for the impact check."""
    T = float(orbit.period)
    ts = np.linspace(0.0, T, 4001)

    def flow(y):
        return rj.solve(model, T, y0=y, save=ts, solver="dopri8", rtol=1e-12, atol=1e-12, on_failure="raise")

    return flow


def test_orbit_impacts_on_both_flanks_and_closes(model, orbit, reference_flow):
    assert bool(orbit.converged) and 1 <= int(orbit.iterations) <= 10
    sol = reference_flow(orbit.y0)
    d = np.asarray(sol.mesh_deflection())
    eta = float(model.eta)
    drive_entries = np.sum((d[1:] > 0) & (d[:-1] <= 0))
    back_entries = np.sum((d[1:] < -eta) & (d[:-1] >= -eta))
    assert drive_entries >= 5 and back_entries >= 5  # a double-sided rattle orbit, not a contact-free one
    # the residual is at the Newton tolerance, and an independent, tighter solve closes the orbit too
    assert float(orbit.residual) <= 1e-11 * (1 + np.abs(orbit.y0).max())
    np.testing.assert_allclose(np.asarray(sol.ys[-1]), orbit.y0, atol=1e-9)


def test_multipliers_obey_liouville(orbit):
    # Eq. 7: trace of the Jacobian = -2 zeta, so prod(mu) = det M = exp(-2 zeta T) whatever the impacts
    T = float(orbit.period)
    assert np.prod(orbit.multipliers).real == pytest.approx(math.exp(-2 * ZETA * T), rel=1e-6)
    assert orbit.multipliers.dtype.kind == "c"  # complex as documented, also when every multiplier is real
    assert float(orbit.liouville) == pytest.approx(-2 * ZETA, rel=1e-6)
    assert bool(orbit.stable) and 0 < float(orbit.spectral_radius) < 1


def test_monodromy_matches_central_difference_through_impacts(model, orbit, reference_flow):
    # the backlash is continuous: the monodromy needs no saltation matrix at the contact changes. h = 1e-4: the
    # central difference of two dopri8 1e-12 flows through the impacts is noise-limited below that (its relative
    # difference to the monodromy, measured: 8e-6 and 1.5e-6 at h = 1e-4 under XLA's default and classic CPU
    # emitters; 6e-5 and 3.5e-4 at h = 1e-5; 6e-4 and 5e-4 at 1e-6), and its truncation error is O(h^2)
    h = 1e-4
    cols = []
    for e in np.eye(2):
        plus = np.asarray(reference_flow(orbit.y0 + h * e).ys[-1])
        minus = np.asarray(reference_flow(orbit.y0 - h * e).ys[-1])
        cols.append((plus - minus) / (2 * h))
    fd = np.stack(cols, axis=1)
    scale = np.abs(fd).max()
    # the default (variational equation, error-controlled with the state)
    assert np.abs(orbit.monodromy - fd).max() <= 1e-4 * scale
    # jax.jacfwd through rj.solve_traced: through the exact kinks the derivative of the Runge-Kutta steps that
    # straddle a kink is not error-controlled, so it converges slowly with the tolerance (measured 0.3 % at
    # tsit5 1e-12, 2 % at 1e-10); a dropped or wrong contact term would be O(1)
    T = float(orbit.period)
    cfg = rj.SolveConfig(solver="tsit5", n_cycles=16, save_final=True, max_steps=200_000, adjoint="forward")
    jac = jax.jit(jax.jacfwd(lambda y: rj.solve_traced(model, y, 0.0, T, 1e-12, 1e-12, None, None, cfg).ys[-1]))
    mono = np.asarray(jac(jnp.asarray(orbit.y0)))
    assert np.abs(mono - fd).max() <= 1e-2 * scale
    assert np.linalg.det(mono) == pytest.approx(math.exp(-2 * ZETA * T), rel=1e-6)
    mu_fd = np.sort(np.abs(np.linalg.eigvals(fd)))[::-1]
    assert float(np.abs(orbit.multipliers[0])) == pytest.approx(mu_fd[0], rel=1e-4)


def test_linear_oscillator_orbit_and_multipliers_in_closed_form():
    # constant stiffness 1 and a mean load B0 = 5 that keeps the drive flank in contact: Eq. 7 is
    # z'' + 2 zeta z' + z = B0 + sum_l B_l sin(l w t), whose T-periodic orbit and multipliers are closed form
    zeta, b0, amps = 2e-3, 5.0, np.array([rj.PAPER_B1, rj.PAPER_B1 / 4])
    m = rj.GearRattle1DOF(zeta=zeta, eta=16.6666, nu=2 * math.pi * rj.PAPER_MESH_FREQUENCY, z1=24, amplitudes=amps,
                          mean_force=b0, stiffness=rj.ConstantStiffness(1.0))
    o = periodic_orbit(m, 1.0, y0=[0.0, 0.0], solver="dopri8", rtol=1e-13, atol=1e-13, tol=1e-10)
    w = float(m.excitation_frequency)
    orders = np.arange(1, 3) * w
    h = amps / (1.0 - orders**2 + 2j * zeta * orders)  # z_l(t) = Im(h_l exp(i l w t))
    z0, v0 = b0 + np.sum(h.imag), np.sum((1j * orders * h).imag)
    assert bool(o.converged)
    np.testing.assert_allclose(o.y0, [z0, v0], atol=1e-8)
    T = float(o.period)
    mu = np.exp((-zeta + 1j * np.sqrt(1 - zeta**2)) * T)
    expected = np.sort_complex(np.array([mu, np.conj(mu)]))
    # the tangent's phase error over ~100 oscillations: 1.7e-6 at dopri8 1e-12, 1.8e-7 at 1e-13 (measured)
    np.testing.assert_allclose(np.sort_complex(o.multipliers), expected, atol=1e-6)
    assert abs(o.multipliers[0]) == pytest.approx(math.exp(-zeta * T), rel=1e-6)


def test_solver_settings_and_loose_keywords_give_the_same_orbit():
    # one form of the solver choices: a SolverSettings, a method name with loose overrides, and the 1e-10
    # default that a method name alone keeps (the model structure and method of the closed-form test above,
    # whose compiled shooting is reused: tolerances are traced)
    m = rj.GearRattle1DOF(zeta=2e-3, eta=16.6666, nu=2 * math.pi * rj.PAPER_MESH_FREQUENCY, z1=24,
                          amplitudes=np.array([rj.PAPER_B1, rj.PAPER_B1 / 4]), mean_force=5.0,
                          stiffness=rj.ConstantStiffness(1.0))
    run = lambda **kw: periodic_orbit(m, 1.0, y0=[0.0, 0.0], tol=1e-10, **kw)
    settings = run(solver=rj.SolverSettings(method="dopri8", rtol=1e-7, atol=1e-7))
    assert bool(settings.converged)
    for loose in (run(solver="dopri8", rtol=1e-7, atol=1e-7),  # the older loose form
                  run(solver=rj.SolverSettings(method="dopri8"), rtol=1e-7, atol=1e-7)):  # overrides win
        np.testing.assert_array_equal(loose.y0, settings.y0)
        np.testing.assert_array_equal(loose.monodromy, settings.monodromy)
    # a method name alone keeps the shooting default 1e-10, not SolverSettings()'s 1e-8
    tight = run(solver="dopri8")
    np.testing.assert_array_equal(tight.y0, run(solver=rj.SolverSettings(method="dopri8", rtol=1e-10,
                                                                         atol=1e-10)).y0)
    assert np.abs(tight.y0 - run(solver=rj.SolverSettings(method="dopri8")).y0).max() > 0
    with pytest.raises(ValueError, match="max_steps"):
        run(solver=rj.SolverSettings(method="dopri8"), max_steps=0)


def test_vmapped_members_equal_single_orbits(model, orbit):
    values = [ZETA, 0.05]
    batch = periodic_orbit(model, 1.0, y0=[-16.6, 0.0], param="zeta", values=values, **SETTINGS)
    assert batch.y0.shape == (2, 2) and batch.multipliers.shape == (2, 2) and batch.param == "zeta"
    assert bool(batch.converged.all())
    single = [orbit, periodic_orbit(rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False), 1.0,
                                    y0=[-16.6, 0.0], **SETTINGS)]
    # a batch of two is not bit-identical to a single solve (vectorised rounding moves adaptive steps), so the
    # members agree to the method's accuracy: the orbit to the Newton tolerance, the monodromy to the
    # tangent's accuracy through the exact kinks
    for i, s in enumerate(single):
        member = batch.member(i)
        np.testing.assert_allclose(member.y0, s.y0, atol=1e-9)
        np.testing.assert_allclose(member.monodromy, s.monodromy, atol=1e-2 * np.abs(s.monodromy).max())
        np.testing.assert_allclose(np.abs(member.multipliers), np.abs(s.multipliers), rtol=1e-2)
    np.testing.assert_allclose(batch.liouville, -2 * np.asarray(values), rtol=1e-6)


def test_a_period_that_is_not_a_period_of_the_forcing_is_refused(model):
    with pytest.raises(ValueError, match="not a period"):
        periodic_orbit(model, 0.5)  # half an excitation period
    with pytest.raises(ValueError, match="param and values"):
        periodic_orbit(model, 1.0, param="zeta")
