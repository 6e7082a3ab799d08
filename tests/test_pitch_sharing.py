"""Load sharing of pitch errors (pitch_sharing = "per_pair"): the split of Eq. 8 between the two pairs in the
double-contact zone, the per-pair mesh force, and the models' option.

What we check against: the split written out branch by branch from its docstring (np.interp on the breakpoint
table, not the ramps of the kernel), identities (equal errors -> the lumped model, zero errors -> the error-free
model, single-contact zone -> the lumped model), finite differences for every gradient on both sides of every
breakpoint, a convergence-order fit of the smoothed to the exact form, and an independent scipy integration with
the per-pair backlash crossings located as events.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import rattlejax as rj

EPS = float(rj.default_gear_pair().sato_stiffness().eps_alpha)  # 1.678 (the paper_fig4 models use it)
D = EPS - 1.0
PERIOD = 53.8
BREAKS = np.array([0.0, 0.1 * D, 0.9 * D, D, 0.5 * (1.0 + D)])  # stiffness kinks and the centring switch


def split_table(phase):
    """``(k_out, k_in)`` of the pair whose entry is nearest, written from the docstring's four branches."""
    phase = np.asarray(phase, float)
    late = phase >= 0.5 * (1.0 + D)
    p = np.where(late, phase - 1.0, phase)
    k_in = np.interp(p, [0.0, 0.1 * D, 0.9 * D, D], [0.0, 2.0 / 3.0, 1.0, 1.0], left=0.0, right=1.0)
    k_out = np.interp(p, [0.0, 0.1 * D, 0.9 * D, D], [1.0, 1.0, 2.0 / 3.0, 0.0], left=1.0, right=0.0)
    return k_out, k_in


def sato_table(phase):
    p = np.mod(phase, 1.0)
    return np.interp(p, [0.0, 0.1 * D, 0.9 * D, D, 1.0], [1.0, 5.0 / 3.0, 5.0 / 3.0, 1.0, 1.0])


def sided_phases(offset=1e-4):
    return np.sort(np.concatenate([BREAKS - offset, BREAKS + offset, [0.03, 0.5 * D, 0.95 * D, 0.8, 0.97]]) % 1.0)


# ---- the split of Eq. 8 --------------------------------------------------------------------------------------
def test_split_matches_its_branches_and_sums_to_eq8():
    stiff = rj.SatoStiffness(EPS)
    phases = sided_phases()
    n0 = 7.0
    ts = (n0 + phases) * PERIOD
    n_in, k_out, k_in = jax.vmap(lambda t: stiff.pair_split(t, PERIOD))(jnp.asarray(ts))
    ref_out, ref_in = split_table(phases)
    np.testing.assert_allclose(np.asarray(k_in), ref_in, atol=1e-12)
    np.testing.assert_allclose(np.asarray(k_out), ref_out, atol=1e-12)
    np.testing.assert_allclose(np.asarray(k_in + k_out), sato_table(phases), atol=1e-12)
    np.testing.assert_array_equal(np.asarray(n_in), np.where(phases >= 0.5 * (1 + D), n0 + 1, n0))
    # each pair's stiffness along its path is continuous: just before the centring switch the outgoing share of
    # the next cycle (pair n) equals what pair n carries just after it, 1
    assert float(k_out[np.argmin(np.abs(phases - (0.5 * (1 + D) - 1e-4)))]) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("which", [1, 2])
def test_split_gradient_matches_finite_differences_beside_every_breakpoint(which):
    stiff = rj.SatoStiffness(EPS)
    f = lambda t: stiff.pair_split(t, PERIOD)[which]
    g = jax.grad(f)
    h = 1e-6 * PERIOD
    for phase in sided_phases(offset=1e-3):
        t = (3.0 + phase) * PERIOD
        fd = (float(f(t + h)) - float(f(t - h))) / (2 * h)
        assert float(g(t)) == pytest.approx(fd, rel=1e-6, abs=1e-9), phase
        # and the slope is the branch's own (table slope), so a wrong breakpoint would show
        k_out, k_in = split_table(np.array([phase - 1e-7, phase + 1e-7]))
        ref = np.diff(k_out if which == 1 else k_in)[0] / (2e-7 * PERIOD)
        assert float(g(t)) == pytest.approx(ref, rel=1e-5, abs=1e-9), phase


# ---- the per-pair force ----------------------------------------------------------------------------------------
def dead_zone(u, eta):
    return np.where(u > 0, u, np.where(u < -eta, u + eta, 0.0))


def test_shared_force_value_and_gradients_beside_the_dead_zone_kinks():
    eta, k_out, k_in, e_out, e_in = 2.0, 0.7, 1.1, 0.3, -0.45
    force = lambda x, eo, ei: rj.shared_backlash_force(x, k_out, k_in, eo, ei, eta)
    grads = jax.grad(force, argnums=(0, 1, 2))
    h = 1e-7
    for kink in (-e_out, -e_in, -e_out - eta, -e_in - eta):
        for x in (kink - 1e-4, kink + 1e-4):
            ref = k_out * dead_zone(x + e_out, eta) + k_in * dead_zone(x + e_in, eta)
            assert float(force(x, e_out, e_in)) == pytest.approx(float(ref), abs=1e-14)
            gx, go, gi = (float(v) for v in grads(x, e_out, e_in))
            for got, bump in ((gx, (h, 0, 0)), (go, (0, h, 0)), (gi, (0, 0, h))):
                fd = (float(force(x + bump[0], e_out + bump[1], e_in + bump[2]))
                      - float(force(x - bump[0], e_out - bump[1], e_in - bump[2]))) / (2 * h)
                assert got == pytest.approx(fd, abs=1e-7)


def test_shared_error_makes_the_lumped_force_while_both_pairs_touch_one_flank():
    # at tau = 0.1 d the shares are 1 and 2/3: e_eff = (e_out + 2/3 e_in) / (5/3) = 0.6 e_out + 0.4 e_in
    e_out, e_in = 0.4, -0.3
    assert float(rj.shared_error(1.0, 2.0 / 3.0, e_out, e_in)) == pytest.approx(0.6 * e_out + 0.4 * e_in, abs=1e-15)
    x = 2.0  # both pairs in drive contact
    lhs = rj.shared_backlash_force(x, 1.0, 2.0 / 3.0, e_out, e_in, 5.0)
    assert float(lhs) == pytest.approx(5.0 / 3.0 * (x + 0.6 * e_out + 0.4 * e_in), abs=1e-14)


def test_smoothed_force_converges_to_the_exact_one_at_order_one():
    # sup over a cycle, with samples on every kink (stiffness and dead zone): the ramp's deviation there is 3w/32
    model = lambda w, bw: rj.GearRattle1DOF.paper_fig4(seed=3, pitch_sharing="per_pair",
                                                       stiffness=rj.SatoStiffness(EPS, width=w))
    base = model(0.0, 0.0)
    period = float(base.mesh_period)
    phases = np.unique(np.concatenate([np.linspace(0, 1, 2001), BREAKS[:4]]))
    ts = jnp.asarray((5.0 + phases) * period)
    n = jnp.floor(ts / period)
    e_out = jax.vmap(base.pitch.pair_error)(n - 1)
    ys = jnp.stack([-e_out, jnp.zeros_like(ts)], axis=1)  # the outgoing pair sits on its drive kink
    exact = jax.vmap(base.elastic_force)(ts, ys)
    widths = np.array([0.02, 0.01, 0.005, 0.0025])
    errs = []
    for w in widths:
        m = rj.GearRattle1DOF(zeta=base.zeta, eta=base.eta, nu=base.nu, amplitudes=base.amplitudes, z1=base.z1,
                              stiffness=rj.SatoStiffness(EPS, width=w), pitch=base.pitch, backlash_width=w,
                              pitch_sharing="per_pair")
        errs.append(float(jnp.max(jnp.abs(jax.vmap(m.elastic_force)(ts, ys) - exact))))
    slope = np.polyfit(np.log(widths), np.log(errs), 1)[0]
    assert 0.9 < slope < 1.1, (errs, slope)


# ---- the models' option ------------------------------------------------------------------------------------------
def constant_pitch(z1, z2, a, b):
    return rj.PitchDeviations(jnp.full((z1,), a), jnp.full((z2,), b))


def grid_states():
    ts = jnp.asarray((4.0 + sided_phases()) * 2 * math.pi / (2 * math.pi * rj.PAPER_MESH_FREQUENCY))
    zs = jnp.asarray([-25.0, -16.9, -8.0, -0.05, 0.02, 0.7])
    tt, zz = jnp.meshgrid(ts, zs)
    ys = jnp.stack([zz.ravel(), 0.3 * jnp.ones(zz.size)], axis=1)
    return tt.ravel(), ys


@pytest.mark.parametrize("width", [0.0, 0.004])
@pytest.mark.parametrize("damping_mode", ["always", "contact"])
def test_equal_errors_per_pair_equals_lumped(width, damping_mode):
    pitch = constant_pitch(24, 50, 0.3, -0.2)  # every pair has e = 0.5
    kw = dict(stiffness=rj.SatoStiffness(EPS, width=width), backlash_width=width, damping_mode=damping_mode)
    base = rj.GearRattle1DOF.paper_fig4(zeta=0.05)
    mk = lambda sharing: rj.GearRattle1DOF(zeta=base.zeta, eta=base.eta, nu=base.nu, amplitudes=base.amplitudes,
                                           z1=24, pitch=pitch, pitch_sharing=sharing, **kw)
    ts, ys = grid_states()
    lumped = jax.vmap(mk("lumped").vector_field)(ts, ys)
    shared = jax.vmap(mk("per_pair").vector_field)(ts, ys)
    np.testing.assert_allclose(np.asarray(shared), np.asarray(lumped), rtol=1e-14, atol=1e-14)


def test_zero_errors_both_forms_equal_the_error_free_model():
    ts, ys = grid_states()
    free = jax.vmap(rj.GearRattle1DOF.paper_fig4(pitch_errors=False).vector_field)(ts, ys)
    for sharing in rj.PITCH_SHARING:
        m = rj.GearRattle1DOF.paper_fig4(pitch_errors=False, pitch_sharing=sharing)
        m = rj.with_pitch(m, rj.PitchDeviations.zeros(24, 50))
        np.testing.assert_allclose(np.asarray(jax.vmap(m.vector_field)(ts, ys)), np.asarray(free), atol=1e-14)


def test_single_contact_zone_is_lumped_double_contact_zone_is_not():
    lumped = rj.GearRattle1DOF.paper_fig4(seed=2)
    shared = rj.GearRattle1DOF.paper_fig4(seed=2, pitch_sharing="per_pair")
    period = float(lumped.mesh_period)
    y = jnp.array([3.0, 0.0])  # |e| < 1.1: every pair on its drive flank
    errors = np.asarray(jax.vmap(lumped.pitch.pair_error)(jnp.arange(24.0)))
    for n in range(1, 24):
        for phase in (D + 1e-3, 0.7, 0.99):
            t = (n + phase) * period
            assert float(shared.elastic_force(t, y)) == pytest.approx(float(lumped.elastic_force(t, y)), abs=1e-13)
        # double contact, plateau: (2/3 F(x + e_{n-1}) + ... ) differs from 5/3 F(x + e_n) by (k_out)(e_{n-1} - e_n)
        t = (n + 0.1 * D) * period
        k_out = 1.0
        expect = float(lumped.elastic_force(t, y)) + k_out * (errors[n - 1] - errors[n])
        assert float(shared.elastic_force(t, y)) == pytest.approx(expect, abs=1e-12)


def test_per_pair_force_is_continuous_at_cycle_starts_the_lumped_one_jumps():
    lumped = rj.GearRattle1DOF.paper_fig4(seed=4)
    shared = rj.GearRattle1DOF.paper_fig4(seed=4, pitch_sharing="per_pair")
    assert lumped.has_jumps and not shared.has_jumps
    period = float(lumped.mesh_period)
    y = jnp.array([3.0, 0.0])  # both pairs on the drive flank
    for n in (1, 5, 17):
        t = n * period
        before, after = np.nextafter(t, -np.inf), np.nextafter(t, np.inf)
        de = float(lumped.pitch.pair_error(n) - lumped.pitch.pair_error(n - 1))
        assert float(lumped.elastic_force(after, y) - lumped.elastic_force(before, y)) == pytest.approx(de, abs=1e-9)
        assert float(shared.elastic_force(after, y) - shared.elastic_force(before, y)) == pytest.approx(0.0, abs=1e-9)


def test_default_is_lumped_and_bit_identical_to_the_paper_formula():
    m = rj.GearRattle1DOF.paper_fig4(seed=5)
    assert m.pitch_sharing == "lumped"
    ts, ys = grid_states()
    period = m.mesh_period

    def paper(t, y):  # Eq. 7 from the public kernels, as the model computed it before the option existed
        e = m.pitch(t, period)
        elastic = m.stiffness(t, period) * rj.backlash(y[0] + e, m.eta, m.backlash_width)
        return jnp.stack([y[1], m.forcing(t) - (elastic + 2.0 * m.zeta * y[1] * 1.0)])

    np.testing.assert_array_equal(np.asarray(jax.vmap(m.vector_field)(ts, ys)), np.asarray(jax.vmap(paper)(ts, ys)))


def test_pitch_sharing_validation_names_the_parameter():
    with pytest.raises(ValueError, match=r"pitch_sharing = 'pairwise'.*'lumped', 'per_pair'"):
        rj.GearRattle1DOF.paper_fig4(pitch_sharing="pairwise")
    with pytest.raises(ValueError, match="SatoStiffness, got ConstantStiffness"):
        rj.GearRattle1DOF.paper_fig4(pitch_sharing="per_pair", stiffness=rj.ConstantStiffness())
    m = rj.GearRattle1DOF.paper_fig4()
    smooth = rj.PitchDeviations(m.pitch.pinion, jnp.zeros(50), width=0.05)
    with pytest.raises(ValueError, match=r"pitch width = 0.05 .*per_pair.*allowed 0"):
        rj.GearRattle1DOF(
            zeta=m.zeta, eta=m.eta, nu=m.nu, amplitudes=m.amplitudes, z1=24, pitch=smooth, pitch_sharing="per_pair")
    with pytest.raises(ValueError, match="pitch_sharing"):
        rj.GearRattle1DOFDimensional(mass=1.0, damping=1.0, pair_stiffness=1e8, nominal_load=600.0,
                                     torque=rj.EngineTorque(80.0, [1.0]), base_radius=0.02, backlash=1e-4, z1=24,
                                     pitch_sharing="pair")


def test_dimensional_per_pair_reduces_to_the_dimensionless_one():
    gear = rj.default_gear_pair()
    x_st = 6e-6
    pitch = rj.PitchDeviations.uniform(jax.random.key(1), gear.z1, gear.z2, 0.5 * x_st, 0.6 * x_st)
    dim = rj.GearRattle1DOFDimensional(mass=0.5, damping=20.0, pair_stiffness=1e8, nominal_load=600.0,
                                       torque=rj.EngineTorque(80.0, [2.0, 0.5]), base_radius=0.03,
                                       backlash=1e-4, z1=gear.z1, pitch=pitch, pitch_sharing="per_pair")
    red = dim.to_dimensionless()
    assert red.pitch_sharing == "per_pair"
    wn = float(dim.natural_frequency)
    for phase in sided_phases():
        t = (2.0 + phase) * float(dim.mesh_period)
        for x in (-1.2e-4, -3e-6, 1e-6):
            y = jnp.array([x, 0.01])
            lhs = float(dim.elastic_force(t, y)) / 600.0
            rhs = float(red.elastic_force(t * wn, jnp.array([x / x_st, 0.0])))
            assert lhs == pytest.approx(rhs, rel=1e-12, abs=1e-12)


# ---- a solve against an independent integration ------------------------------------------------------------------
def per_pair_reference(model, t_end, y0):
    """scipy DOP853, restarted at every stiffness breakpoint and at every per-pair dead-zone crossing (events),
    right-hand side from the branch tables above (not from the kernels)."""
    period = float(model.mesh_period)
    eta, zeta = float(model.eta), float(model.zeta)
    errors = np.asarray(jax.vmap(model.pitch.pair_error)(jnp.arange(-1.0, 200.0)))
    amps, w1 = np.asarray(model.amplitudes), float(model.excitation_frequency)

    def rhs(t, y):
        phase = (t / period) % 1.0
        n = math.floor(t / period)
        late = phase >= 0.5 * (1 + D)
        n_in = n + 1 if late else n
        k_out, k_in = split_table(phase)
        e_out, e_in = errors[n_in], errors[n_in + 1]  # errors[i] is pair i - 1
        f = k_out * dead_zone(y[0] + e_out, eta) + k_in * dead_zone(y[0] + e_in, eta)
        forcing = sum(a * math.sin((l + 1) * w1 * t) for l, a in enumerate(amps))
        return [y[1], forcing - float(f) - 2 * zeta * y[1]]

    stops = sorted({(n + b) * period for n in range(int(t_end / period) + 2) for b in BREAKS} | {t_end})
    t, y = 0.0, np.asarray(y0, float)
    for stop in (s for s in stops if s > 0):
        if stop > t_end:
            break
        while t < stop - 1e-12:
            n_in = math.floor(t / period) + (1 if (t / period) % 1.0 >= 0.5 * (1 + D) else 0)
            shifts = [errors[n_in], errors[n_in + 1]]
            events = []
            for e in shifts:
                for level in (0.0, -eta):
                    ev = lambda tt, yy, e=e, level=level: yy[0] + e - level
                    ev.terminal = True
                    events.append(ev)
            sol = solve_ivp(rhs, (t, stop), y, method="DOP853", rtol=1e-12, atol=1e-12, events=events)
            t, y = sol.t[-1], sol.y[:, -1]
            if sol.status == 1:  # step just past the crossing so the event does not fire again
                t2 = min(t + 1e-9, stop)
                y = y + np.asarray(rhs(t, y)) * (t2 - t)
                t = t2
    return y


def test_per_pair_solve_matches_an_independent_integration():
    model = rj.GearRattle1DOF.paper_fig4(zeta=0.02, eta=2.0, seed=6, pitch_sharing="per_pair")
    y0 = (-0.9, 0.4)
    t_end = 6.0 * float(model.mesh_period)
    sol = rj.solve(model, t_end, y0=jnp.asarray(y0), rtol=1e-11, atol=1e-11)
    ref = per_pair_reference(model, t_end, y0)
    np.testing.assert_allclose(np.asarray(sol.ys).reshape(-1), ref, atol=2e-7)


def test_the_option_survives_the_ensemble_plumbing():
    # members are built with with_pitch and stacked: both keep the static field, so no member falls back to lumped
    m = rj.GearRattle1DOF.paper_fig4(pitch_errors=False, pitch_sharing="per_pair")
    members = [rj.with_pitch(m, rj.PitchDeviations.uniform(jax.random.key(i), 24, 50, 0.5, 0.6)) for i in range(2)]
    assert all(x.pitch_sharing == "per_pair" and not x.has_jumps for x in members)
    batch = rj.stack_models(members)
    assert batch.pitch_sharing == "per_pair"
    t, y = 0.05 * float(m.mesh_period), jnp.array([0.2, 0.0])
    got = jax.vmap(lambda mm: mm.elastic_force(t, y))(batch)
    np.testing.assert_array_equal(np.asarray(got), [float(x.elastic_force(t, y)) for x in members])
