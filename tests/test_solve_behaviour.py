"""Solver plumbing: Eq. 6 = Eq. 7, fixed-step convergence order, failure reporting, recompilation, vmap."""

import functools
import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import rattlejax as rj


def contact_model(pitch=None):
    # heavy mean load, small forcing: the drive flank never opens (checked below), so the vector field is
    # smooth between the known breakpoints and a fixed-step method keeps its classical order
    return rj.GearRattle1DOF(
        zeta=0.02, eta=2.0, nu=0.7, z1=20, mean_force=3.0, amplitudes=[0.5, 0.1],
        stiffness=rj.SatoStiffness(1.6), pitch=pitch,
    )


@functools.lru_cache(maxsize=1)
def _order_problem():
    pitch = rj.PitchDeviations(np.linspace(-0.2, 0.2, 20), np.linspace(0.1, -0.1, 23))
    m = contact_model(pitch)
    t1 = 3 * float(m.mesh_period)
    y0 = jnp.array([3.0 / float(m.stiffness.mean()), 0.0])  # near the static equilibrium
    ref = rj.solve(m, t1, y0=y0, solver="dopri8", rtol=1e-13, atol=1e-13)
    assert float(jnp.min(rj.solve(m, t1, y0=y0, save=400, rtol=1e-10, atol=1e-10).mesh_deflection())) > 0
    return m, t1, y0, ref


@pytest.mark.parametrize("solver,order", [("heun", 2), ("bosh3", 3), ("dopri5", 5), ("tsit5", 5)])
def test_fixed_step_convergence_order(solver, order):
    m, t1, y0, ref = _order_problem()
    # two steps in each method's asymptotic range (each step size is a compile; a halving gives the order):
    # measured slopes heun 2.03, bosh3 2.96, dopri5 4.91, tsit5 5.67
    dts = np.array([0.2, 0.1]) if order < 5 else np.array([0.4, 0.2])
    errs = []
    for dt in dts:
        sol = rj.solve(m, t1, y0=y0, dt=float(dt), solver=solver)
        errs.append(float(jnp.max(jnp.abs(sol.ys[-1] - ref.ys[-1]))))
    slope = np.log(errs[0] / errs[1]) / np.log(dts[0] / dts[1])
    if solver == "tsit5":
        # Tsit5's leading error coefficients are tuned small, so at these steps the next term still shows:
        # the observed slope sits between 5 and 6; an O(h) defect at the jumps would give 1
        assert order - 0.35 < slope < order + 1.0, (errs, slope)
    else:
        assert slope == pytest.approx(order, abs=0.35), (errs, slope)


def test_fixed_grid_lands_on_every_breakpoint():
    m = contact_model(rj.PitchDeviations(np.zeros(20), np.zeros(23)))
    period = float(m.mesh_period)
    grid = rj.fixed_grid(m, 0.3, 3 * period, 0.7)
    assert grid[0] == 0.3 and grid[-1] == 3 * period
    assert np.all(np.diff(grid) > 0) and np.max(np.diff(grid)) <= 0.7 + 1e-12
    d = 0.6
    for n in (1, 2):
        for ph in (0.1 * d, 0.9 * d, d):
            assert np.min(np.abs(grid - (n + ph) * period)) < 1e-12
        start = n * period
        assert start in grid and np.nextafter(start, -np.inf) in grid


def test_dimensional_model_equals_dimensionless():
    torque = rj.EngineTorque(speed=2 * math.pi * 15.0, amplitudes=[12.0, 3.0], phases=[0.0, 0.5])
    kgl, mass, pn = 2.0e8, 0.9, 1500.0
    dim = rj.GearRattle1DOFDimensional(
        mass=mass, damping=2 * 0.02 * math.sqrt(kgl * mass), pair_stiffness=kgl, nominal_load=pn, load=300.0,
        torque=torque, base_radius=0.0225, backlash=5e-5, z1=24,
        pitch=rj.PitchDeviations(np.linspace(-2e-6, 2e-6, 24), np.linspace(1e-6, -1e-6, 50)),
    )
    red = dim.to_dimensionless()
    x_st, wn = float(dim.static_deflection), float(dim.natural_frequency)
    assert float(red.zeta) == pytest.approx(0.02)
    assert float(red.eta) == pytest.approx(5e-5 / (pn / kgl))
    assert float(red.nu) == pytest.approx(24 * 2 * math.pi * 15 / wn)
    assert float(red.mesh_period) == pytest.approx(float(dim.mesh_period) * wn)
    t1 = 0.01  # seconds
    ts = np.linspace(0.0, t1, 21)
    a = rj.solve(dim, t1, save=ts, rtol=1e-11, atol=1e-11 * x_st)
    b = rj.solve(red, t1 * wn, save=ts * wn, rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(np.asarray(a.ys[:, 0]) / x_st, b.ys[:, 0], atol=2e-7)
    np.testing.assert_allclose(np.asarray(a.ys[:, 1]) / (x_st * wn), b.ys[:, 1], atol=2e-7)
    np.testing.assert_allclose(np.asarray(a.mesh_force()) / pn, b.mesh_force(), atol=2e-7)


def test_failed_member_is_reported_not_raised():
    m = rj.GearRattle1DOF.paper_fig4()
    with pytest.warns(rj.RattlejaxSolverWarning, match="member 0"):
        sol = rj.solve(m, 5, unit="excitation", max_steps=50)
    assert not bool(sol.success)
    assert "step" in sol.messages()[0]
    with pytest.raises(rj.SolverError):
        rj.solve(m, 5, unit="excitation", max_steps=50, on_failure="raise")
    assert "max_steps" in sol.messages()[0]  # a real step limit says which setting to raise


def test_a_nan_parameter_is_named_not_reported_as_a_step_limit():
    # a parameter set behind the constructor's checks (tree_at): every error estimate is NaN, every step rejected
    m = eqx.tree_at(lambda q: q.zeta, rj.GearRattle1DOF.paper_fig4(), jnp.asarray(np.nan))
    sol = rj.solve(m, 1, unit="excitation", on_failure="ignore")
    assert not bool(sol.success)
    assert sol.messages() == ["member 0: non-finite model parameter(s) .zeta; the solver could not take a step"]


def test_vmapped_members_equal_single_solves_and_failure_stays_local():
    base = rj.GearRattle1DOF.paper_fig4(pitch_errors=False)
    # periodic regimes (at zeta = 1e-3 the response is chaotic and any rounding difference grows)
    zetas = jnp.array([2e-2, 5e-2, 1e-1])
    models = eqx.filter_vmap(lambda z: eqx.tree_at(lambda m: m.zeta, base, z))(zetas)
    t1 = 2 * float(base.excitation_period)
    cfg = rj.SolveConfig(n_cycles=int(t1 / float(base.mesh_period)) + 2, save_final=True, max_steps=100_000)
    f = lambda m: rj.solve_traced(m, jnp.zeros(2), 0.0, t1, 1e-10, 1e-10, None, None, cfg)
    batch = eqx.filter_jit(eqx.filter_vmap(f))(models)
    for i, z in enumerate(np.asarray(zetas)):
        single = rj.solve(eqx.tree_at(lambda m: m.zeta, base, z), t1, rtol=1e-10, atol=1e-10)
        # vectorised arithmetic may round differently in the last bit, which can flip an accept/reject
        # decision: agreement is then to the solver's accuracy (1e-6 at rtol 1e-10, see test_solve_reference)
        np.testing.assert_allclose(batch.ys[i], single.ys, rtol=0, atol=1e-6)
    assert bool(jnp.all(batch.success))
    # a member given an impossible step limit fails alone; the others are unchanged
    steps = np.asarray(batch.num_steps)
    limit = int(np.sort(steps)[1]) + 1  # between the members' step counts: the slowest member must fail
    cfg_small = rj.SolveConfig(n_cycles=cfg.n_cycles, save_final=True, max_steps=limit)
    g = lambda m: rj.solve_traced(m, jnp.zeros(2), 0.0, t1, 1e-10, 1e-10, None, None, cfg_small)
    small = eqx.filter_jit(eqx.filter_vmap(g))(models)
    ok = np.asarray(small.success)
    np.testing.assert_array_equal(ok, steps <= limit)
    assert ok.any() and not ok.all()
    for i in np.flatnonzero(ok):
        np.testing.assert_array_equal(small.ys[i], batch.ys[i])  # same arithmetic: identical to the last bit
    assert np.flatnonzero(~ok).tolist() == [int(np.argmax(steps))]


def test_changing_numbers_does_not_recompile():
    traced = eqx.debug.assert_max_traces(rj.solve_traced, max_traces=1)
    jitted = eqx.filter_jit(traced)
    m = rj.GearRattle1DOF.paper_fig4(pitch_errors=False)
    cfg = rj.SolveConfig(n_cycles=30, save_final=True, max_steps=100_000)
    for zeta, rtol in [(1e-3, 1e-6), (2e-3, 1e-7), (5e-3, 1e-8)]:
        mm = eqx.tree_at(lambda q: q.zeta, m, jnp.asarray(zeta))
        jitted(mm, jnp.zeros(2), jnp.asarray(0.0), jnp.asarray(500.0), jnp.asarray(rtol), jnp.asarray(rtol), None, None, cfg)


def test_another_span_or_save_count_reuses_the_compiled_solve_and_pads_nothing_into_the_result():
    """``rj.solve`` rounds the breakpoint cycles and the save count up to powers of two (breakpoints past the span
    steer no step; the padded save times are copies of the last one, cut off again), so other spans and save
    counts share one program; the states are those of the unpadded solve to the last bit."""
    from horizon import count_traces
    from rattlejax._solver.solve import SolveConfig, _solve_jit

    m = rj.GearRattle1DOF.paper_fig4(zeta=0.05)  # pitch jumps: jump times as well as kinks
    rj.solve(m, 2.0, unit="excitation", save=3000)
    with count_traces() as traces:
        sol = rj.solve(m, 2.4, unit="excitation", save=2100)
    assert "_solve_jit" not in traces
    assert sol.ts.shape == (2100,) and sol.ys.shape == (2100, 2)
    # the same solve unpadded (its own compilation): the exact breakpoint count of the span, and the save times
    t1 = 2.4 * float(m.excitation_period)
    needed = m.cycles_spanned(0.0, t1)
    exact = SolveConfig(n_cycles=needed, save_final=False)
    assert exact.n_cycles > needed  # the solve above carried spare breakpoints
    object.__setattr__(exact, "n_cycles", needed)
    ref = _solve_jit(m, m.rest_state(), jnp.asarray(0.0), jnp.asarray(t1), jnp.asarray(1e-8), jnp.asarray(1e-8),
                     jnp.asarray(sol.ts), None, exact)
    np.testing.assert_array_equal(np.asarray(sol.ys), np.asarray(ref.ys))
    assert int(sol.num_steps) == int(ref.num_steps)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(zeta=-0.1), "zeta = -0.1 is out of range"),
        (dict(eta=0.0), "eta"),
        (dict(nu=float("nan")), "nu"),
        (dict(backlash_width=50.0), "backlash_width"),
    ],
)
def test_bad_model_parameters(kwargs, match):
    base = dict(zeta=0.01, eta=2.0, nu=0.5, z1=20, amplitudes=[0.3])
    with pytest.raises(ValueError, match=match):
        rj.GearRattle1DOF(**{**base, **kwargs})


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(solver="rk45"), "solver"),
        (dict(rtol=0.0), "rtol"),
        (dict(unit="seconds"), "unit"),
        (dict(t0=2.0), "t1"),
        (dict(save="every"), "save"),
        (dict(y0=[0.0, 0.0, 0.0]), "y0"),
        (dict(dt=-1.0), "dt"),
        (dict(on_failure="explode"), "on_failure"),
    ],
)
def test_bad_solve_arguments(kwargs, match):
    m = rj.GearRattle1DOF.paper_fig4()
    with pytest.raises(ValueError, match=match):
        rj.solve(m, 1.0, **kwargs)


def test_poincare_samples_are_mesh_cycle_starts():
    m = rj.GearRattle1DOF.paper_fig4()
    sol = rj.solve(m, 24, unit="mesh", save="poincare", save_from=12)
    np.testing.assert_array_equal(np.asarray(sol.ts), np.arange(12, 25) * float(m.mesh_period))
