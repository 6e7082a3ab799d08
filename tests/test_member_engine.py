"""The per-member affine engine (``rj.solve_affine_members``): members with their own ``zeta``, ``nu``, forcing and
pitch in one batch against the independent event-located scipy reference, and against ``rj.solve_affine`` where
the coefficients are shared. Small batches, short horizons, one compilation per test module and shape."""

import numpy as np
import pytest

import rattlejax as rj
from rattlejax._solver.affine_engine import CODE_NONFINITE

from horizon import assert_window_split, count_traces
from reference import reference_solution

GEAR = rj.default_gear_pair()
BASE = rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False)
SPAN = 0.25  # excitation periods: 3 of each member's own mesh periods


def member(eta, seed, bound, zeta, nu_scale, amp_scale, mean_force=0.0, phase=0.0):
    pitch = rj.PitchDeviations.uniform(rj.realisation_key(seed, 0), GEAR.z1, GEAR.z2, bound, bound)
    amps = np.asarray(BASE.amplitudes) * np.asarray(amp_scale)
    return rj.GearRattle1DOF(zeta=zeta, eta=eta, nu=float(BASE.nu) * nu_scale, amplitudes=amps, z1=BASE.z1,
                             phases=[phase, -phase], mean_force=mean_force, stiffness=BASE.stiffness, pitch=pitch)


# no impact (large mean load), single-sided, double-sided, pitch jumps: each its own zeta, nu, amplitudes, phases
MEMBERS = [member(16.6666, 1, 0.5, 0.07, 0.95, [1.2, 0.8], mean_force=2.0),
           member(16.6666, 3, 0.5, 0.03, 1.05, [0.8, 1.1], phase=0.4),
           member(1.0, 2, 0.5, 0.05, 1.02, [1.1, 1.2]),
           member(3.0, 4, 2.0, 0.06, 0.97, [0.9, 0.85], phase=-1.0)]


def reference(m, t_end):
    y, crossings = reference_solution(
        zeta=float(m.zeta), eta=float(m.eta), nu=float(m.nu), z1=m.z1, amplitudes=np.asarray(m.amplitudes),
        phases=np.asarray(m.phases), mean_force=float(m.mean_force), eps=float(m.stiffness.eps_alpha),
        pinion=np.asarray(m.pitch.pinion), wheel=np.asarray(m.pitch.wheel), t_end=t_end, t_eval=np.array([t_end]))
    return y[-1], crossings


@pytest.fixture(scope="module")
def solved():
    refs = [reference(m, SPAN * float(m.excitation_period)) for m in MEMBERS]
    r = rj.solve_affine_members(rj.stack_models(MEMBERS), SPAN, steps_per_mesh=8)
    return r, np.array([x[0] for x in refs]), [x[1] for x in refs]


def test_per_member_coefficients_match_the_event_located_reference(solved):
    r, ref, crossings = solved
    sides = [{c[1] for c in cr} for cr in crossings]
    assert crossings[0] == [] and "back" not in sides[1] and "back" in sides[2]  # the regimes are what they say
    assert np.all(np.asarray(r.code) == 0)
    np.testing.assert_array_equal(np.asarray(r.crossings), [len(c) for c in crossings])
    # every step is exact to rounding: the error is the reference's own (1e-12 tolerance)
    err = np.max(np.abs(np.asarray(r.ys) - ref) / np.maximum(np.abs(ref), 1.0))
    assert err < 1e-9, err
    assert int(np.sum(r.multi_crossing_steps)) > 0  # double crossings in one step occur and are counted


def test_shared_coefficients_give_solve_affine_to_rounding():
    # the same four members (same shapes: no new compilation of the member engine) with the coefficients shared
    ms = [rj.GearRattle1DOF(zeta=0.05, eta=m.eta, nu=BASE.nu, amplitudes=BASE.amplitudes, z1=BASE.z1,
                            phases=[0.0, 0.0], stiffness=BASE.stiffness, pitch=m.pitch) for m in MEMBERS]
    shared = rj.solve_affine(rj.stack_models(ms), SPAN, steps_per_mesh=8)
    per = rj.solve_affine_members(rj.stack_models(ms), SPAN, steps_per_mesh=8)
    np.testing.assert_allclose(np.asarray(per.ys), np.asarray(shared.ys), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(per.crossings), np.asarray(shared.crossings))


def test_a_nan_member_is_flagged_and_does_not_poison_the_others(solved):
    r, ref, _ = solved
    y0 = np.zeros((len(MEMBERS), 2))
    y0[1] = np.nan
    bad = rj.solve_affine_members(rj.stack_models(MEMBERS), SPAN, steps_per_mesh=8, y0=y0)
    code = np.asarray(bad.code)
    assert code[1] & CODE_NONFINITE and not bool(bad.success[1])
    keep = np.arange(len(MEMBERS)) != 1
    assert np.all(code[keep] == 0)
    np.testing.assert_allclose(np.asarray(bad.ys)[keep], np.asarray(r.ys)[keep], rtol=0, atol=1e-13)


def test_engine_rejects_what_it_does_not_handle():
    other = rj.set_path(MEMBERS[2], "stiffness.eps_alpha", 1.4)
    with pytest.raises(ValueError, match="share stiffness"):
        rj.solve_affine_members(rj.stack_models([MEMBERS[2], other]), 0.1)
    with pytest.raises(ValueError, match="unit = 'time'"):
        rj.solve_affine_members(rj.stack_models(MEMBERS), 10.0, unit="time")
    with pytest.raises(ValueError, match="backlash_width"):
        rj.solve_affine_members(rj.set_path(MEMBERS[0], "backlash_width", 0.1), 0.1)


def test_ensemble_chunk_over_a_zeta_nu_grid_gives_the_shared_engines_statistics():
    from rattlejax._ensembles.affine_statistics import affine_chunk

    # a 2 x 2 grid over zeta and nu (four coefficient groups of one member each): the per-member engine in one
    # batch against the shared engine group by group; both are exact, so the statistics agree to rounding
    ms = [rj.GearRattle1DOF(zeta=z, eta=1.0, nu=float(BASE.nu) * f, amplitudes=BASE.amplitudes, z1=BASE.z1,
                            stiffness=BASE.stiffness, pitch=MEMBERS[2].pitch) for z in (0.04, 0.06) for f in (0.97, 1.03)]
    stacked = rj.stack_models(ms)
    kw = dict(samples_per_cycle=16, n_poincare=2, width=4)
    per = affine_chunk(stacked, 1, 1, 2, per_member=True, **kw)
    shared = affine_chunk(stacked, 1, 1, 2, per_member=False, **kw)
    assert np.all(per["result"] == 0) and np.all(shared["result"] == 0)
    assert np.all(per["drive_impacts"] > 0)  # rattling members: the statistics see impacts
    for k in shared:
        np.testing.assert_allclose(per[k], shared[k], rtol=1e-9, atol=1e-10, err_msg=k)
    # the horizon and the window are traced: a window two cycles later and one twice as long trace nothing, and
    # the long one is the union of the two
    with count_traces() as traces:
        later = affine_chunk(stacked, 3, 1, 2, per_member=True, **kw)
        both = affine_chunk(stacked, 1, 2, 2, per_member=True, **kw)
    assert len(traces) == 0
    assert_window_split(per, later, both)


def test_on_demand_series_continue_the_tabled_nodes_and_their_short_forms_agree():
    """The buffer's local series (generated per node interval from the node values, unrolled) against the
    per-member node table (built by ``member_tables``' scanned recurrence, chained interval by interval): each
    series at the interval's right end is the table's next node, value and time derivative. The trajectory form
    (``weights``) and the point form (``at``) equal the full series combined and summed."""
    import jax.numpy as jnp

    from rattlejax._solver import member_engine as me
    from rattlejax._solver.member_setup import member_setup
    from rattlejax._solver.member_tables import cycle_pattern

    st = member_setup(rj.stack_models(MEMBERS))
    arr = me.member_arrays(st, cycle_pattern(st.stiffness, 16))
    idx = jnp.arange(len(MEMBERS))
    M = arr.nodes_ab.shape[-2] - 1
    rng = np.random.default_rng(0)
    for j, cyc in ((0, 0), (5, 3), (arr.ab.shape[0] - 1, st.p - 1)):
        nodes, series, _, h = me._buffer_tables(arr, idx, j, cyc)
        local = me._local_series(nodes, series, M, arr.degree)
        hl = np.asarray(h) / M
        for f in (0, 1):
            for q in (0, M // 2, M - 1):
                fv, qv = jnp.full(idx.shape, f), jnp.full(idx.shape, q)
                c = np.asarray(local(fv, qv))  # (C, 3, D + 1)
                n = np.arange(c.shape[-1])
                nxt = np.asarray(nodes)[:, f, :, q + 1]  # (C, 6): A, A_t, B, B_t, P, P_t
                np.testing.assert_allclose(c.sum(-1), nxt[:, 0::2], rtol=1e-12, atol=1e-12)
                np.testing.assert_allclose((c * n).sum(-1) / hl[:, None], nxt[:, 1::2], rtol=1e-11, atol=1e-11)
                yw, yv = rng.normal(size=(2, idx.size))
                comb = np.asarray(local(fv, qv, (jnp.asarray(yw), jnp.asarray(yv))))
                np.testing.assert_allclose(comb, yw[:, None] * c[:, 0] + yv[:, None] * c[:, 1] + c[:, 2],
                                           rtol=1e-12, atol=1e-13)
                phi = rng.uniform(size=idx.size)
                val, der = (np.asarray(a) for a in local(fv, qv, at=jnp.asarray(phi)))
                pw = phi[:, None, None] ** n
                np.testing.assert_allclose(val, (c * pw).sum(-1), rtol=1e-12, atol=1e-13)
                dpw = np.where(n > 0, n * phi[:, None, None] ** np.maximum(n - 1, 0), 0.0)
                np.testing.assert_allclose(der, (c * dpw).sum(-1), rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("r, steps, nodes, detect", [(156, 8, 8, 3), (38, 12, 6, 2)])
def test_members_of_the_benchmark_match_the_reference_at_long_steps_and_other_node_counts(r, steps, nodes, detect):
    """Members of ``benchmarks/peers_members.py`` that failed once. Member 156 at 8 steps/mesh has a near-tangent
    crossing where Newton converges linearly at first: with at most 6 Newton updates per root it ended 1.1e-9
    (relative) off the event-located reference; with 10, 2.4e-12. Member 38 with 6 node intervals per step: the
    on-demand series took the interval's offset ``q / M`` in float32 (jax divides int32 by an int in float32, exact
    only for powers of two), 1.4e-8 off; in float64, 1.1e-11."""
    base = rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False)
    rng = np.random.default_rng([0, r])
    zeta, nu_f = rng.uniform(0.03, 0.07), rng.uniform(0.95, 1.05)
    amps = np.asarray(base.amplitudes) * rng.uniform(0.8, 1.2, np.size(base.amplitudes))
    pitch = rj.PitchDeviations.uniform(rj.realisation_key(0, r), GEAR.z1, GEAR.z2, 0.5, 0.6)
    m = rj.GearRattle1DOF(zeta=float(zeta), eta=float(base.eta), nu=float(base.nu) * float(nu_f), amplitudes=amps,
                          z1=base.z1, stiffness=base.stiffness, pitch=pitch)
    ref, crossings = reference(m, float(m.excitation_period))
    res = rj.solve_affine_members(m, 1.0, steps_per_mesh=steps, nodes=nodes, detect_nodes=detect)
    assert int(res.code) == 0 and int(res.crossings) == len(crossings)
    err = np.max(np.abs(np.asarray(res.ys) - ref)) / max(np.max(np.abs(ref)), 1.0)
    assert err < 1e-10, err


def test_the_quarter_buffer_of_the_late_iterations_changes_no_member():
    """A buffer of 64 slots or more runs the resolve iterations that have few active slots left on a quarter of
    them, gathered (``tail_sizes``): every member must get the result of a one-size buffer, bit for bit (a slot
    gathered from or scattered to the wrong place would change its member or another)."""
    from rattlejax._solver.affine_crossing import tail_sizes

    assert tail_sizes(64) == (64, 16) and tail_sizes(56) == (56,)
    base = rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False)
    ms = []
    for r in range(128):  # the members of benchmarks/peers_members.py: ~80 crossings per excitation period each
        rng = np.random.default_rng([0, r])
        zeta, nu_f = rng.uniform(0.03, 0.07), rng.uniform(0.95, 1.05)
        amps = np.asarray(base.amplitudes) * rng.uniform(0.8, 1.2, np.size(base.amplitudes))
        pitch = rj.PitchDeviations.uniform(rj.realisation_key(0, r), GEAR.z1, GEAR.z2, 0.5, 0.6)
        ms.append(rj.GearRattle1DOF(zeta=float(zeta), eta=float(base.eta), nu=float(base.nu) * float(nu_f),
                                    amplitudes=amps, z1=base.z1, stiffness=base.stiffness, pitch=pitch))
    batch = rj.stack_models(ms)
    quarter = rj.solve_affine_members(batch, SPAN, steps_per_mesh=8, capacity=64, devices=1)
    one = rj.solve_affine_members(batch, SPAN, steps_per_mesh=8, capacity=56, devices=1)
    assert np.all(np.asarray(one.code) == 0) and np.all(np.asarray(quarter.code) == 0)
    # more members per step than the quarter holds: the first iterations ran on the full buffer
    assert int(quarter.buffered) / quarter.steps > 16
    assert np.sum(np.asarray(one.crossings) >= 2) > 100  # from rest, most members rattle within the span
    np.testing.assert_array_equal(np.asarray(quarter.ys), np.asarray(one.ys))
    np.testing.assert_array_equal(np.asarray(quarter.crossings), np.asarray(one.crossings))
    np.testing.assert_array_equal(np.asarray(quarter.grazing), np.asarray(one.grazing))
