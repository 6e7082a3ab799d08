"""The driveline engine's shared time-only polynomials (:mod:`rattlejax._solver.driveline_time_terms`): on every
step of the engine's grid they reproduce ``k(t)`` (Eq. 8, exact and rounded kinks, constant) and the engine
harmonics (Eq. 4) as the library kernels evaluate them, to rounding, at points all over each step."""

import numpy as np
import pytest

import jax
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
    u = jnp.linspace(-1.0, 1.0, 41)
    amp = float(np.sum(np.abs(engine.amplitudes)))

    def gaps(a, h):  # one step: the largest gaps of the two polynomials to the kernels over the step
        _, _, c_k, c_te = step_polynomials(a, h, stiffness, engine, period, degrees)
        t = a + 0.5 * h + 0.5 * h * u
        te = harmonic_sum(t[:, None], 0.0, engine.amplitudes, engine.phases, engine.fundamental)
        return jnp.max(jnp.abs(horner(c_k, u) - stiffness(t, period))), jnp.max(jnp.abs(horner(c_te, u) - te))

    gk, gte = jax.jit(jax.vmap(gaps))(jnp.asarray(starts), jnp.asarray(hs))
    worst_k, worst_te = float(gk.max()), float(gte.max()) / amp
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
    u = jnp.linspace(-1.0, 1.0, 41)

    def gap(a, h):
        _, _, c_k, _ = step_polynomials(a, h, st, engine, 1.0, (4, 1))
        t = a + 0.5 * h + 0.5 * h * u
        return jnp.max(jnp.abs(horner(c_k, u) - st(t, 1.0)))

    assert float(jax.jit(jax.vmap(gap))(jnp.asarray(starts), jnp.asarray(hs)).max()) > 1e-6


def test_a_step_many_harmonic_periods_long_falls_back_to_per_lane_terms():
    _, engine, period = shared_terms(rj.stack_models([rj.periodic_rattle_driveline()]))
    assert polynomial_degrees(rj.SatoStiffness(1.678), engine, 1e3 * period) is None
