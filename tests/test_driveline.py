"""Eq. 1 and Eq. 3 drivelines: same physics, modes, energy balance, reductions, defaults, bad input."""

import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rattlejax as rj


def test_default_modes_near_the_papers_10_and_470_hz():
    p = rj.default_driveline_parameters()
    rel = rj.linear_modes(p).frequencies_hz
    ab = rj.linear_modes(p, coordinates="absolute").frequencies_hz
    assert rel[0] == pytest.approx(10.0, rel=1e-3)
    assert rel[1] == pytest.approx(470.0, rel=1e-3)
    # the same physics in two coordinate sets: Eq. 1 has the extra rigid-body mode at 0 Hz
    assert ab[0] == pytest.approx(0.0, abs=1e-3)
    np.testing.assert_allclose(ab[1:], rel, rtol=1e-9)
    # the mesh mode lies far above the 360 Hz mesh frequency
    assert rel[2] > 5 * 360.0
    assert float(p.clutch.k1) == pytest.approx(8.741) and 5.0 <= float(p.clutch.k1) <= 10.0
    assert 1 / float(p.mesh_period) == pytest.approx(360.0)


def test_modes_against_two_mass_limits():
    p = rj.default_driveline_parameters()
    u = float(p.ratio)
    # flywheel fixed (huge I1), stiff shaft and mesh: hub, gear and wheel rotate together on the clutch spring
    stiff = eqx.tree_at(lambda q: (q.inertia1, q.shaft_stiffness, q.pair_stiffness), p, (jnp.asarray(1e9), jnp.asarray(1e12), jnp.asarray(1e14)))
    f = rj.linear_modes(stiff).frequencies_hz[0]
    rigid = float(p.inertia2 + p.inertia3 + p.inertia4 / u**2)
    assert f == pytest.approx(math.sqrt(float(p.clutch.k1) / rigid) / (2 * math.pi), rel=1e-5)
    # clutch and shaft almost free: the gears alone on the mesh spring
    free = eqx.tree_at(lambda q: q.shaft_stiffness, p, jnp.asarray(1e-9))
    free = eqx.tree_at(lambda q: q.clutch.k1, free, jnp.asarray(1e-9))
    km = float(p.pair_stiffness * p.stiffness.mean())
    r3, r4 = float(p.base_radius3), float(p.base_radius4)
    want = math.sqrt(km * (r3**2 / float(p.inertia3) + r4**2 / float(p.inertia4))) / (2 * math.pi)
    assert rj.linear_modes(free).frequencies_hz[-1] == pytest.approx(want, rel=1e-6)
    # stage 2 is stiffer than stage 1
    assert rj.linear_modes(p, stage=2).frequencies_hz[0] > rj.linear_modes(p, stage=1).frequencies_hz[0]


def _initial_absolute(p):
    # a consistent, non-trivial state: some twist in every spring, gears in contact, non-zero rates
    u = float(p.ratio)
    phi = np.array([0.02, 0.015, 0.014, 0.014 / u])
    rates = np.array([1.0, 0.8, 0.8, 0.8 / u - 1e-3])
    return jnp.asarray(np.concatenate([phi, rates]))


def test_eq1_and_eq3_give_the_same_relative_motion():
    m4 = rj.default_driveline(relative=False)
    m3 = rj.default_driveline(relative=True)
    y4 = _initial_absolute(m4.params)
    y3 = m4.to_relative(y4)
    span = 2 * float(m3.excitation_period)
    ts = np.linspace(0.0, span, 201)
    # two coordinate systems, two error controls: the impact times differ at the level of the tolerance, so
    # the rates right after impacts agree to ~1e-5 at rtol 1e-10 and ~2e-7 at rtol 1e-12 (converging)
    s4 = rj.solve(m4, span, y0=y4, save=ts, rtol=1e-12, atol=1e-14)
    s3 = rj.solve(m3, span, y0=y3, save=ts, rtol=1e-12, atol=1e-14)
    rel = np.asarray(jax.vmap(m4.to_relative)(s4.ys))
    y = np.asarray(s3.ys)
    d = np.asarray(s3.mesh_deflection())
    assert d.min() < 0  # the mesh does open: the comparison covers the nonlinear regime
    scale = np.abs(y).max(axis=0)
    np.testing.assert_allclose(rel / scale, y / scale, atol=1e-6)
    np.testing.assert_allclose(np.asarray(s4.mesh_force()), np.asarray(s3.mesh_force()), atol=1e-6 * float(jnp.abs(s3.mesh_force()).max()))


@pytest.mark.parametrize("damping_mode,drag", [("always", 0.0), ("contact", 0.01)])
def test_energy_balance_of_eq1(damping_mode, drag):
    """E(t) - E(0) = input work - dissipation + work of the time-varying mesh stiffness (no pitch errors); with
    contact-only damping the damper dissipates only in contact, the drag does work -T_D phi4'."""
    m = rj.default_driveline(relative=False, damping_mode=damping_mode, drag_torque=drag, drag_damping=2e-5 * (drag > 0))
    p = m.params

    def augmented(t, z, args):
        y = z[:8]
        dy = m.vector_field(t, y, args)
        psi1, r1 = y[0] - y[1], y[4] - y[5]
        x, dx = m.mesh_displacement(y)
        p_in = p.engine(t) * y[4]
        diss = (p.clutch.friction(psi1, r1) + p.clutch.viscous(psi1, r1)) * r1
        chi = jnp.where((x > 0) | (x < -p.backlash), 1.0, 0.0) if damping_mode == "contact" else 1.0
        diss += p.shaft_damping * (y[5] - y[6]) ** 2 + p.mesh_damping * chi * dx**2
        diss += (p.drag_torque + p.drag_damping * y[7]) * y[7]
        dk = jax.grad(lambda s: p.stiffness(s, p.mesh_period))(t)
        d = x
        g = 0.5 * jnp.maximum(d, 0.0) ** 2 + 0.5 * jnp.maximum(-d - p.backlash, 0.0) ** 2
        p_param = p.pair_stiffness * dk * g
        return jnp.concatenate([dy, jnp.stack([p_in, diss, p_param])])

    y0 = _initial_absolute(p)
    z0 = jnp.concatenate([y0, jnp.zeros(3)])
    t1 = 1.5 * float(m.excitation_period)
    kinks, _ = m.breakpoint_times(0.0, int(t1 / float(m.mesh_period)) + 2)
    ctrl = diffrax.ClipStepSizeController(diffrax.PIDController(rtol=1e-11, atol=1e-13), step_ts=kinks)
    sol = diffrax.diffeqsolve(diffrax.ODETerm(augmented), diffrax.Tsit5(), 0.0, t1, None, z0,
                              stepsize_controller=ctrl, max_steps=2_000_000)
    z1 = sol.ys[-1]
    e0, e1 = float(m.energy(0.0, y0)), float(m.energy(t1, z1[:8]))
    w_in, diss, w_param = (float(v) for v in z1[8:])
    assert diss > 0 and abs(w_in) > 0
    scale = max(abs(w_in), diss, abs(e1 - e0))
    assert abs((e1 - e0) - (w_in - diss + w_param)) < 1e-7 * scale, (e1 - e0, w_in, diss, w_param)


STEADY_FROM, STEADY_TO = 10, 22  # excitation periods: transient, end of the steady window


@pytest.fixture(scope="module")
def default_steady():
    m = rj.default_driveline()
    n = STEADY_TO - STEADY_FROM
    sol = rj.solve(m, STEADY_TO, unit="excitation", save=n * 2048, save_from=STEADY_FROM, rtol=1e-8, atol=1e-11)
    assert bool(sol.success)
    return m, sol


def test_default_driveline_rattles_in_its_steady_window(default_steady):
    """Issue 12: the default driveline's wheel leaves and regains contact every excitation period (after the
    transient), and it reaches the back flank: double-sided rattle."""
    m, sol = default_steady
    counts = rj.impacts_per_cycle(sol.ts, sol.mesh_deflection(), m.backlash_gap, float(m.excitation_period))
    assert counts["drive_impacts"].shape[-1] == STEADY_TO - STEADY_FROM
    assert np.all(counts["drive_impacts"] >= 1) and np.all(counts["drive_losses"] >= 1)
    assert np.all(counts["back_impacts"] >= 1)
    met = rj.solution_metrics(sol)
    assert int(met["impact_class"]) == 2 and bool(met["rattles"])
    assert 0 < float(met["fraction_contact"]) < 0.5
    # the alternating mesh force is the teeth's, not the damper's (the first default's was 100 % damper)
    assert float(met["elastic_share"]) > 0.9
    d = np.asarray(sol.mesh_deflection())
    assert d.max() > 0 and d.min() < -float(m.backlash_gap)


def test_default_driveline_keeps_the_papers_frequencies_and_no_mesh_line(default_steady):
    m, sol = default_steady
    p = m.params
    rel = rj.linear_modes(p).frequencies_hz
    assert rel[0] == pytest.approx(10.0, rel=1e-3) and rel[1] == pytest.approx(470.0, rel=1e-3)
    # the mesh damping lies in the paper's rattle range on the Eq. 7 scale of the version-2 reduction
    zeta = float(rj.reduce_to_single_dof(p, 2, nominal_load=rj.DEFAULT_NOMINAL_LOAD).to_dimensionless().zeta)
    assert 1e-3 <= zeta <= 1e-2
    # spectrum of the deflection: the mesh frequency (360 Hz, also engine order 12 with z1 = 24) does not stand
    # out of the engine-order comb around it (orders 11 and 13)
    ts = np.asarray(sol.ts)
    freqs, amps = rj.amplitude_spectrum(np.asarray(sol.mesh_deflection()), ts[1] - ts[0])
    at = lambda f: amps[np.argmin(np.abs(freqs - f))]  # noqa: E731
    assert at(360.0) < 3 * max(at(330.0), at(390.0)), (at(330.0), at(360.0), at(390.0))


def test_default_reduced_to_eq7_version_2_rattles_with_the_papers_forcing():
    p = rj.default_driveline_parameters()
    red = rj.reduce_to_single_dof(p, 2, nominal_load=rj.DEFAULT_NOMINAL_LOAD).to_dimensionless()
    # T1 is derived so that version 2 gives the paper's B1 (its Fig. 4 forcing), at eta = 16.67
    assert float(red.amplitudes[0]) == pytest.approx(rj.PAPER_B1, rel=1e-9)
    sol = rj.solve(red, 20, unit="excitation", save=10 * 1024, save_from=10, rtol=1e-8, atol=1e-10)
    counts = rj.impacts_per_cycle(sol.ts, sol.mesh_deflection(), red.eta, float(red.excitation_period))
    assert np.all(counts["drive_impacts"] + counts["back_impacts"] >= 1)


def test_eq3_mean_drag_equals_eq1():
    """The wheel drag term of Eq. 3 (derived here, not in the paper) against Eq. 1 with -T_D0 on I4."""
    m4 = rj.default_driveline(relative=False, drag_torque=0.05)
    m3 = rj.default_driveline(relative=True, drag_torque=0.05)
    y4 = _initial_absolute(m4.params)
    span = float(m3.excitation_period)
    ts = np.linspace(0.0, span, 101)
    s4 = rj.solve(m4, span, y0=y4, save=ts, rtol=1e-11, atol=1e-13)
    s3 = rj.solve(m3, span, y0=m4.to_relative(y4), save=ts, rtol=1e-11, atol=1e-13)
    rel, y = np.asarray(jax.vmap(m4.to_relative)(s4.ys)), np.asarray(s3.ys)
    scale = np.abs(y).max(axis=0)
    np.testing.assert_allclose(rel / scale, y / scale, atol=1e-5)
    # and the drag does load the drive flank: without it the relative motion differs
    s0 = rj.solve(rj.default_driveline(), span, y0=m4.to_relative(y4), save=ts, rtol=1e-11, atol=1e-13)
    assert np.max(np.abs(np.asarray(s0.ys) - y) / scale) > 1e-3
    with pytest.raises(ValueError, match="drag_damping"):
        rj.default_driveline(relative=True, drag_damping=1e-4)


def test_three_reductions():
    p = rj.default_driveline_parameters()
    r3, r4 = float(p.base_radius3), float(p.base_radius4)
    m2 = float(p.inertia4) / r4**2
    bare = 3.0e-4
    expected_inertia = {1: float(p.inertia1 + p.inertia2 + p.inertia3), 2: float(p.inertia3), 3: bare}
    wn, b1 = {}, {}
    for v, i_in in expected_inertia.items():
        d = rj.reduce_to_single_dof(p, v, nominal_load=rj.DEFAULT_NOMINAL_LOAD, bare_gear_inertia=bare)
        m1 = i_in / r3**2
        assert float(d.forcing_mass) == pytest.approx(m1)
        assert float(d.mass) == pytest.approx(m1 * m2 / (m1 + m2))
        wn[v] = float(jnp.sqrt(d.pair_stiffness * p.stiffness.mean() / d.mass)) / (2 * math.pi)
        red = d.to_dimensionless()
        assert float(red.eta) == pytest.approx(16.6667, rel=1e-4)  # 0.1 mm at x_st = 600 N / 1e8 N/m
        b1[v] = float(red.amplitudes[0])
        # the reduction's own forcing: B1 = (T1 / r3) / P_N * M_z / m1
        want_b1 = float(p.engine.amplitudes[0]) / r3 / rj.DEFAULT_NOMINAL_LOAD * float(d.mass) / m1
        assert b1[v] == pytest.approx(want_b1, rel=1e-12)
    # versions (1) and (2) keep the full model's mesh mode (the paper: f3 "very close" to Eq. 7's)
    f_mesh = rj.linear_modes(p).frequencies_hz[-1]
    assert wn[2] == pytest.approx(f_mesh, rel=0.05)
    assert wn[1] == pytest.approx(f_mesh, rel=0.05)
    # the torque drives through the pinion mass m1, so B_l = (T_l / r3) (M_z / m1) / P_N: the lighter the
    # pinion side, the larger the forcing. The isolated gear (3) is forced several times harder than (2), the
    # paper's "unrealistic amplitudes"; (1), with the flywheel rigidly attached, barely at all
    assert b1[1] < b1[2] < b1[3]
    assert b1[3] > 3 * b1[2] and b1[1] < 0.02 * b1[2]
    with pytest.raises(ValueError, match="bare_gear_inertia"):
        rj.reduce_to_single_dof(p, 3, nominal_load=600.0)
    with pytest.raises(ValueError, match="version"):
        rj.reduce_to_single_dof(p, 4, nominal_load=600.0)


def test_equivalent_input_inertia():
    assert rj.equivalent_input_inertia(1.0, 2.0, 3.0, 4.0, 5.0, 1.0, 2.0, 3.0, 6.0) == pytest.approx(
        1 + 2 + 4 + 3 * 0.25 + 5 * 0.25
    )


@pytest.mark.parametrize(
    "field,value,match",
    [("inertia2", 0.0, "inertia2"), ("inertia4", -1.0, "inertia4"), ("shaft_stiffness", -5.0, "shaft_stiffness"),
     ("backlash", -1e-4, "backlash"), ("pair_stiffness", 0.0, "pair_stiffness"),
     # 0.1 given for 0.1 mm: wider than a tooth's base pitch, 2 pi r_b3 / z1 = pi m cos(20 deg) = 5.904 mm
     ("backlash", 0.1, r"backlash = 0.1 m .*base pitch 2 pi base_radius3 / z1 = 0.005904 m")],
)
def test_bad_driveline_parameters(field, value, match):
    with pytest.raises(ValueError, match=match):
        rj.default_driveline_parameters(**{field: value})


def test_clutch_smoothing_convergence():
    """Results converge as the friction-sign width shrinks (the exact sign chatters an explicit solver)."""
    base = rj.default_driveline_parameters()
    rms = {}
    for w in (1e-1, 1e-2, 1e-3):
        c = eqx.tree_at(lambda cl: cl.rate_width, base.clutch, jnp.asarray(w))
        m = rj.Driveline3DOF(rj.default_driveline_parameters(clutch=c))
        s = rj.solve(m, 4, unit="excitation", save=800, save_from=2, rtol=1e-8, atol=1e-11)
        rms[w] = float(jnp.sqrt(jnp.mean(s.ys[:, 3] ** 2)))
    d1 = abs(rms[1e-1] - rms[1e-3])
    d2 = abs(rms[1e-2] - rms[1e-3])
    assert d2 < 0.5 * d1 and d2 < 1e-2 * rms[1e-3], rms


def test_a_backlash_wider_than_a_tooth_is_refused_for_the_dimensional_gear_too():
    torque = rj.EngineTorque(speed=80.0, amplitudes=[5.0], cylinders=4)
    kw = dict(mass=0.4, damping=0.0, pair_stiffness=2e8, nominal_load=1e3, torque=torque, base_radius=0.03, z1=20,
              stiffness=rj.ConstantStiffness(1.0))
    # base pitch 2 pi 0.03 / 20 = 9.425 mm: 9 mm is allowed (if wide), 1 cm is not
    rj.GearRattle1DOFDimensional(backlash=9e-3, **kw)
    with pytest.raises(ValueError, match=r"backlash = 0.01 m .*2 pi base_radius / z1 = 0.009425 m"):
        rj.GearRattle1DOFDimensional(backlash=1e-2, **kw)
