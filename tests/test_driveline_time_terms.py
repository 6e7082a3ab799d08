"""The driveline engine's shared time-only polynomials (:mod:`rattlejax._solver.driveline_time_terms`): on every
step of the engine's grid they reproduce ``k(t)`` (Eq. 8, exact and rounded kinks, constant) and the engine
harmonics (Eq. 4) as the library kernels evaluate them, to rounding, at points all over each step."""

import numpy as np
import pytest

import jax.numpy as jnp

import rattlejax as rj
from rattlejax._kernels.forcing import harmonic_sum
from rattlejax._solver.driveline_engine import step_grid
from rattlejax._solver.driveline_members import shared_terms
from rattlejax._solver.driveline_time_terms import horner, piece_phases, polynomial_degrees, step_polynomials


def stiffnesses():
    return {"sato exact": rj.SatoStiffness(1.678), "sato rounded": rj.SatoStiffness(1.678, width=0.05),
            "constant": rj.ConstantStiffness(1.3)}


@pytest.mark.parametrize("name", list(stiffnesses()))
@pytest.mark.parametrize("steps_per_mesh", [5, 32])
def test_step_polynomials_match_the_kernels_on_every_grid_step(name, steps_per_mesh):
    stiffness = stiffnesses()[name]
    model = rj.periodic_rattle_driveline()
    _, engine, period = shared_terms(rj.stack_models([model]))
    # two mesh cycles from a late start (large t: the phases as the kernels round them)
    t0 = 1234.5 * period
    starts, hs, _ = step_grid(t0, t0 + 2 * period, period, piece_phases(stiffness), steps_per_mesh)
    degrees = polynomial_degrees(stiffness, engine, float(hs.max()))
    assert degrees is not None and degrees[0] == {"sato exact": 1, "sato rounded": 4, "constant": 0}[name]
    u = np.linspace(-1.0, 1.0, 41)
    worst_k = worst_te = 0.0
    amp = float(np.sum(np.abs(engine.amplitudes)))
    for a, h in zip(starts, hs):
        tm, half, c_k, c_te = step_polynomials(jnp.asarray(a), jnp.asarray(h), stiffness, engine, period, degrees)
        t = a + 0.5 * h + 0.5 * h * u
        k_ref = np.asarray(stiffness(jnp.asarray(t), period))
        te_ref = np.asarray(harmonic_sum(jnp.asarray(t)[:, None], 0.0, engine.amplitudes, engine.phases,
                                         engine.fundamental))
        worst_k = max(worst_k, float(np.max(np.abs(np.asarray(horner(c_k, jnp.asarray(u))) - k_ref))))
        worst_te = max(worst_te, float(np.max(np.abs(np.asarray(horner(c_te, jnp.asarray(u))) - te_ref))) / amp)
    # rounding of the kernels at t ~ 1e3 T_z (their phase carries ~1e-13 absolute error) and of the polynomials
    assert worst_k < 1e-11, worst_k
    assert worst_te < 1e-11, worst_te


def test_the_grid_lands_on_the_rounding_band_edges():
    """Without the band edges a step would straddle the end of a rounding band, where ``k`` changes polynomial:
    the interpolant would miss by far more than rounding."""
    st = rj.SatoStiffness(1.678, width=0.05)
    phases = piece_phases(st)
    kinks = np.asarray(st.kink_phases())
    for k in kinks:
        assert np.any(np.isclose(phases, k - 0.025)) and np.any(np.isclose(phases, k + 0.025))
    starts, hs, _ = step_grid(0.0, 1.0, 1.0, np.asarray(st.kink_phases()), 5)  # kinks only
    _, engine, _ = shared_terms(rj.stack_models([rj.periodic_rattle_driveline()]))
    u = np.linspace(-1.0, 1.0, 41)
    worst = 0.0
    for a, h in zip(starts, hs):
        _, _, c_k, _ = step_polynomials(jnp.asarray(a), jnp.asarray(h), st, engine, 1.0, (4, 1))
        t = a + 0.5 * h + 0.5 * h * u
        worst = max(worst, float(np.max(np.abs(np.asarray(horner(c_k, jnp.asarray(u))) - np.asarray(st(t, 1.0))))))
    assert worst > 1e-6


def test_a_step_many_harmonic_periods_long_falls_back_to_per_lane_terms():
    _, engine, period = shared_terms(rj.stack_models([rj.periodic_rattle_driveline()]))
    assert polynomial_degrees(rj.SatoStiffness(1.678), engine, 1e3 * period) is None
