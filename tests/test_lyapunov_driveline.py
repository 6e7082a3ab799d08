"""Lyapunov exponents of the Eq. 3 driveline through the driveline engine (rj.lyapunov_driveline, lyapunov_map's
"driveline" engine): Liouville's formula against an independent diffrax integral of the Jacobian's trace, and the
exponents against the diffrax tangent flow on the same window."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rattlejax as rj
from rattlejax._solver.solve import SolveConfig, integrate_quadrature

GRID = {"backlash": [1.0e-4, 1.2e-4]}
# the periodic impacting driveline after 3 excitation periods (the clutch slips: out of its stiff friction band,
# see the module docstring of rattlejax._solver.driveline_tangents), one excitation period (12 mesh periods) averaged
WINDOW = dict(transient=3, duration=1, k=6, n_blocks=4, rtol=1e-10)


@pytest.fixture(scope="module")
def maps():
    base = rj.periodic_rattle_driveline()
    engine = rj.lyapunov_map(base, grid=GRID, **WINDOW)
    diffrax = rj.lyapunov_map(base, grid=GRID, atol=1e-13, solver=rj.SolverSettings(engine="diffrax", method="dopri8"),
                              **WINDOW)
    return base, engine, diffrax


def _trace_integrals(base):
    """int tr J dt over the window for each grid member, from its state after the transient (diffrax Dopri8 at rtol
    1e-12: the state by rj.solve, the integral with the state by integrate_quadrature)."""
    te = float(base.excitation_period)
    cfg = SolveConfig(solver="dopri8", n_cycles=int(round(4 * te / float(base.mesh_period))) + 3)
    out = []
    for b in GRID["backlash"]:
        m = rj.set_path(base, "backlash", b)
        y = rj.solve(m, 3, unit="excitation", rtol=1e-12, atol=1e-14).ys[-1]
        trace = lambda t, yy, m=m: jnp.trace(jax.jacfwd(lambda z: m.vector_field(t, z))(yy))[None]  # noqa: E731
        _, q, result = jax.jit(lambda y0, m=m, trace=trace: integrate_quadrature(m, y0, 3 * te, 4 * te, 1e-12, 1e-15,
                                                                                 trace, cfg))(y)
        assert int(result) == 0
        out.append(float(q[0]))
    return np.asarray(out), te


def test_the_six_exponents_sum_to_the_trace_of_the_jacobian(maps):
    base, engine, _ = maps
    assert engine.engine == "driveline" and engine.exponents.shape == (2, 6) and np.all(engine.success)
    integrals, te = _trace_integrals(base)
    # Liouville: sum_i lambda_i T = log |det Phi(T)| = int tr J dt (measured 5e-11 relative)
    np.testing.assert_allclose(engine.exponents.sum(axis=1) * te, integrals, rtol=1e-7)
    # the contact and the clutch damping dominate: strongly contracting on average
    assert np.all(integrals < 0)


def test_the_engine_matches_the_diffrax_tangent_flow(maps):
    _, engine, diffrax = maps
    assert diffrax.engine == "diffrax" and np.all(diffrax.success)
    assert engine.time_unit == diffrax.time_unit == "s"  # the driveline's exponents are per second
    # the same finite-time exponents of the same window (measured to 7e-7 relative of the largest)
    scale = np.max(np.abs(diffrax.exponents))
    np.testing.assert_allclose(engine.exponents, diffrax.exponents, rtol=0, atol=1e-5 * scale)
    np.testing.assert_allclose(engine.running, diffrax.running, rtol=0, atol=1e-5 * scale)
    # the two members differ (the backlash matters), so agreeing is not agreeing on a constant
    assert np.max(np.abs(np.diff(engine.exponents, axis=0))) > 1.0


def test_bad_input_is_refused_before_compiling():
    base = rj.periodic_rattle_driveline()
    with pytest.raises(ValueError, match="rate_width"):
        rj.lyapunov_driveline(rj.set_path(base, "clutch.rate_width", 0.0), duration=1)
    with pytest.raises(ValueError, match="k = 7"):
        rj.lyapunov_driveline(base, duration=1, k=7)
    with pytest.raises(ValueError, match="n_blocks"):
        rj.lyapunov_driveline(base, duration=2, unit="mesh")
    with pytest.raises(ValueError, match="backlash"):
        rj.lyapunov_map(base, grid={"backlash": [-1e-4]}, duration=1)
    with pytest.raises(ValueError, match="eta and zeta"):
        rj.lyapunov_map(base, duration=1)
    with pytest.raises(ValueError, match="time-only"):
        rj.lyapunov_map(base, grid={"engine.speed": [80.0, 90.0]}, duration=1, solver=rj.SolverSettings(engine="driveline"))
