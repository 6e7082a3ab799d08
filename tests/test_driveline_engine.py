"""The driveline ensemble engine (``rj.solve_driveline_ensemble``, Eq. 3) against tight diffrax solves of the same
model: a rattling and a non-rattling member in one batch with a member whose NaN parameter must be flagged alone.

One small batch, half an excitation period, one compilation."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import rattlejax as rj
from xla_flags import subprocess_env
from rattlejax._solver.driveline_engine import CODE_NONFINITE
from rattlejax._solver.driveline_members import field, members_of, shared_terms, smoothing_flags

# a state on the periodic impacting orbit of rj.periodic_rattle_driveline() (20.1 excitation periods from rest,
# diffrax at rtol 1e-11): the wheel inside the backlash moving to the back flank, the clutch before its rate
# reversal; the next 0.55 excitation periods have a back-flank and a drive-flank impact and one friction reversal
Y_ORBIT = np.array([-0.01702879076163853, -4.7423439090340344e-05, -0.0035986637616356675, -2.1254958923572698,
                    -0.01272528419728565, -0.5503906366165284])


def starts(ms):
    """Member 1 starts on the drive flank (1 um compression, at rest relative to the pinion)."""
    y1 = Y_ORBIT.copy()
    y1[2], y1[5] = 1e-6 / float(ms[1].params.base_radius3), 0.0
    return np.stack([Y_ORBIT, y1, Y_ORBIT])


def members():
    rattling = rj.periodic_rattle_driveline()
    # a mean drag 4000x the rattling default's (with the engine mean that balances it) holds the flanks together
    loaded = rj.periodic_rattle_driveline(drag_torque=8.0, backlash=0.8e-4)
    poisoned = rj.periodic_rattle_driveline(backlash=1.2e-4)
    return [rattling, loaded, poisoned]


def reference(model, y0, t1):
    ts = np.linspace(0.0, t1, 1101)
    sol = rj.solve(model, t1, y0=jnp.asarray(y0), rtol=1e-12, atol=1e-15, max_steps=10**6, save=ts)
    return np.asarray(sol.ys)


def test_lean_field_is_the_model_vector_field():
    ms = members()
    stacked = rj.stack_models(ms)
    stiffness, engine, period = shared_terms(stacked)
    m = members_of(stacked)
    rng = np.random.default_rng(1)
    y = rng.normal(size=(3, 6)) * np.array([0.02, 1e-4, 3e-3, 4.0, 0.02, 0.5])
    # inside the smoothing bands: friction sign (|psi1'| < 5e-4 rad/s), drive flank, back flank (|d + eta| < 0.1 um)
    r3 = float(ms[0].params.base_radius3)
    y[0, 3], y[1, 2], y[2, 2] = 2e-4, 3e-8 / r3, (-1.2e-4 - 5e-8) / r3
    flags = smoothing_flags(stacked)
    assert flags == (True, False, True)  # smoothed backlash and friction sign, exact clutch stages
    for t in (0.0031, 0.0177):
        for smooth in (None, flags):  # the library kernels and the engine's specialised ones
            f = field(tuple(jnp.asarray(y[:, c]) for c in range(6)), stiffness(t, period), engine(t) - engine.mean,
                      jnp.zeros(3), m, "always", smooth)
            for i, model in enumerate(ms):
                ref = np.asarray(model.vector_field(t, jnp.asarray(y[i])))
                np.testing.assert_allclose(np.stack([np.asarray(a[i]) for a in f]), ref, rtol=1e-12)


def test_engine_matches_tight_diffrax_and_flags_a_nan_member_alone():
    ms = members()
    t1 = 0.55 * float(ms[0].excitation_period)
    stacked = rj.stack_models(ms)
    stacked = eqx.tree_at(lambda m: m.params.mesh_damping, stacked, stacked.params.mesh_damping.at[2].set(jnp.nan))
    y0 = starts(ms)
    # the Dormand-Prince 5 main step: the same engine (grid, buffer, codes) as the default Prince-Dormand 8, whose
    # compile takes twice as long (measured error 1.2e-7 here)
    out = rj.solve_driveline_ensemble(stacked, t1, y0=y0, steps_per_mesh=96, rtol=1e-10, method="dopri5")
    assert out.code.tolist() == [0, 0, CODE_NONFINITE]
    assert np.all(np.isnan(np.asarray(out.ys[2])))
    refs = [reference(m, y, t1) for m, y in zip(ms[:2], y0)]
    # the regimes are what the names say: member 0 crosses the whole backlash, member 1 stays on the drive flank
    d = [np.asarray(m.params.base_radius3) * r[:, 2] for m, r in zip(ms, refs)]
    assert d[0].min() < -float(ms[0].params.backlash) and d[0].max() > 0
    assert d[1].min() > 0
    assert np.diff(np.sign(refs[0][:, 3])).any()  # member 0's clutch friction reverses
    ref = np.stack([r[-1] for r in refs])
    err = np.abs(np.asarray(out.ys[:2]) - ref) / np.abs(ref).max(axis=0)
    assert err.max() <= 1e-6, err
    # the contact changes were redone in the buffer (the fixed step alone would straddle them)
    assert int(out.redone[0]) > 0
    # the redo is a queue through the buffer's lanes: one lane (every member after the other) gives every member
    # the redo of three lanes (all at once) up to rounding, which the two compilations may do differently (one
    # adaptive sub-step in 31000 came out otherwise); a lane handed another member's coefficients, state or result,
    # or a member left out of the queue, is far outside this
    one = rj.solve_driveline_ensemble(stacked, t1, y0=y0, steps_per_mesh=96, rtol=1e-10, method="dopri5", capacity=1)
    assert one.code.tolist() == out.code.tolist() and one.redone.tolist() == out.redone.tolist()
    np.testing.assert_allclose(np.asarray(one.redo_steps), np.asarray(out.redo_steps), rtol=1e-3)
    scale = np.abs(ref).max(axis=0)
    np.testing.assert_allclose(np.asarray(one.ys[:2]) / scale, np.asarray(out.ys[:2]) / scale, rtol=0, atol=1e-9)


def test_bad_input_is_refused_before_compiling():
    stacked = rj.stack_models(members()[:2])
    with pytest.raises(ValueError, match="steps_per_mesh"):
        rj.solve_driveline_ensemble(stacked, 0.01, steps_per_mesh=2)
    with pytest.raises(ValueError, match="t1"):
        rj.solve_driveline_ensemble(stacked, -1.0)
    other = rj.stack_models([rj.periodic_rattle_driveline(),
                             rj.periodic_rattle_driveline(engine=rj.EngineTorque(speed=2 * np.pi * 14, amplitudes=[90.0, 22.5]))])
    with pytest.raises(ValueError, match="engine"):
        rj.solve_driveline_ensemble(other, 0.01)


DEVICES_SCRIPT = """
import json, sys
import numpy as np, jax, jax.numpy as jnp, equinox as eqx
import rattlejax as rj
sys.path.insert(0, sys.argv[1])
from test_driveline_engine import members, starts
assert jax.local_device_count() == 2
ms = members()
stacked = rj.stack_models([ms[i % 3] for i in range(128)])  # two shares of 64
poison = jnp.asarray(np.where(np.arange(128) % 3 == 2, np.nan, 1.0))
stacked = eqx.tree_at(lambda m: m.params.mesh_damping, stacked, stacked.params.mesh_damping * poison)
y0 = np.tile(starts(ms), (43, 1))[:128]
t1 = 0.05 * float(ms[0].excitation_period)
one = rj.solve_driveline_ensemble(stacked, t1, y0=y0, steps_per_mesh=32, method="dopri5", devices=1)
two = rj.solve_driveline_ensemble(stacked, t1, y0=y0, steps_per_mesh=32, method="dopri5")
json.dump({"one": np.asarray(one.ys).tolist(), "two": np.asarray(two.ys).tolist(),
           "code_one": np.asarray(one.code).tolist(), "code_two": np.asarray(two.code).tolist(),
           "redone": np.asarray(one.redone).tolist()}, sys.stdout)
"""


def test_two_device_shares_equal_one_device():
    """The engine split across two host devices (``jax.shard_map``) gives every member its one-device result."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    env = subprocess_env(2)
    here = str(Path(__file__).resolve().parent)
    proc = subprocess.run([sys.executable, "-c", DEVICES_SCRIPT, here], env=env, capture_output=True, text=True,
                          timeout=900, cwd=here)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(proc.stdout.splitlines()[-1])
    one, two = np.asarray(r["one"]), np.asarray(r["two"])
    ok = np.arange(128) % 3 != 2
    scale = np.abs(one[ok]).max(axis=0)
    np.testing.assert_allclose(two[ok] / scale, one[ok] / scale, rtol=0, atol=1e-12)
    assert r["code_two"] == r["code_one"]
    assert all(c == CODE_NONFINITE for c, bad in zip(r["code_one"], ~ok) if bad)
    assert all(c == 0 for c, good in zip(r["code_one"], ok) if good)
    assert max(r["redone"]) > 0  # the buffer ran (contact changes) on both layouts


def test_an_impact_inside_one_step_is_counted_and_redone():
    """A double crossing inside one grid step: at 16 steps per mesh period a step (1.7e-4 s) is longer than a tooth
    contact (half a period of the contact oscillation, pi sqrt(J3 / (k_gl r3^2)) = 9.3e-5 s), so a wheel that
    reaches the back flank just after a step starts hits it and leaves it before the step ends: both step ends are
    in the gap (exact backlash). The engine must see the contact in a Runge-Kutta stage, count the step as grazed
    and redo it; a member moving away from the flank grazes nothing."""
    from rattlejax._solver.driveline_engine import step_grid

    m = rj.periodic_rattle_driveline(backlash_width=0.0)
    r3, eta, period = float(m.params.base_radius3), float(m.params.backlash), float(m.mesh_period)
    starts, hs, _ = step_grid(0.0, period, period, np.asarray(m.params.stiffness.kink_phases()), 16)
    j = int(np.argmax(hs))  # the longest step of a cycle, inside one stiffness piece
    t0, h = float(starts[j]), float(hs[j])
    v = -0.0124  # m/s toward the back flank (the orbit's impact speed, Y_ORBIT)
    hit, away = Y_ORBIT.copy(), Y_ORBIT.copy()
    hit[2], hit[5] = (-eta - v * 0.1 * h) / r3, v / r3  # the flank reached after a tenth of the step
    away[2], away[5] = hit[2], -hit[5]
    ts = np.linspace(t0, t0 + h, 401)
    ref = rj.solve(m, t0 + h, t0=t0, y0=jnp.asarray(hit), rtol=1e-12, atol=1e-16, max_steps=10**6, save=ts)
    d = r3 * np.asarray(ref.ys)[:, 2]
    assert d[0] > -eta and d[-1] > -eta and (d < -eta).any()  # in contact inside the step, not at its ends
    out = rj.solve_driveline_ensemble(rj.stack_models([m, m]), t0 + h, t0=t0, y0=np.stack([hit, away]),
                                      steps_per_mesh=16, rtol=1e-10, method="dopri5")
    assert out.steps == 1
    assert out.grazed.tolist() == [1, 0] and int(out.redone[0]) == 1
    err = np.abs(np.asarray(out.ys[0]) - np.asarray(ref.ys[-1])) / np.abs(np.asarray(ref.ys)).max(axis=0)
    assert err.max() <= 1e-7, err  # the redo at rtol 1e-10 (measured 1.4e-8 of the step's largest values)


def test_a_member_that_changes_clutch_stage_matches_diffrax():
    """The exact clutch-stage kernel (``angle_width = 0``) switches the hysteresis torque at ``|psi1| = Psi_lim``: the
    field jumps there, which the redo's boundary location must handle (a sub-step straddling a jump fails the error
    test at any length). With ``Psi_lim = 16 mrad`` the orbit's clutch swing (about +-20 mrad) crosses both stage
    boundaries; the engine must match a tight diffrax solve through them."""
    m = eqx.tree_at(lambda m: m.params.clutch.psi_lim, rj.periodic_rattle_driveline(), jnp.asarray(0.016))
    t1 = 0.55 * float(m.excitation_period)
    ref = reference(m, Y_ORBIT, t1)
    lim = float(m.params.clutch.psi_lim)
    assert float(m.params.clutch.angle_width) == 0.0
    stage = np.abs(ref[:, 0]) > lim
    assert stage.any() and (~stage).any() and np.abs(np.diff(stage.astype(int))).sum() >= 2  # in and out of stage 2
    out = rj.solve_driveline_ensemble(rj.stack_models([m, m]), t1, y0=Y_ORBIT, steps_per_mesh=96, rtol=1e-10,
                                      method="dopri5")
    assert out.code.tolist() == [0, 0]
    err = np.abs(np.asarray(out.ys[0]) - ref[-1]) / np.abs(ref).max(axis=0)
    assert err.max() <= 1e-6, err  # measured 1.3e-9


def test_a_retry_at_a_jump_late_in_a_run_advances_t():
    """Regression: after 37 excitation periods (t = 1.24 s, an ulp of t 2.2e-16 s) a member of
    ``periodic_rattle_driveline(backlash=8.6349e-5)`` met the exact clutch-stage kernel's jump with a located retry
    4.2e-14 s long whose boundary lay 1e-16 s short of its end: each retry to the boundary rounded back to the same
    sub-step, and the member hit ``max_redo_steps`` (2 of 64 members of ``benchmarks/driveline_ensemble.py``). The
    grid step that stalled, from the state the run had there, now finishes in a dozen sub-steps."""
    from rattlejax._solver.driveline_engine import init_carry, pair_error
    from rattlejax._solver.driveline_stream import cycle_setup, stream_settings

    model = rj.stack_models([rj.periodic_rattle_driveline(backlash=8.634920634920635e-05)])
    _, _, statics, tmpl, shared, tol = stream_settings(model, 446, 32, dict(rtol=1e-8), member_split=False)
    st = dict(statics)
    s = cycle_setup(model, tmpl, shared, *tol, capacity=st["capacity"], max_redo_steps=60,
                    max_passes=st["max_passes"], smooth=st["smooth"], method=st["method"], time_poly=st["time_poly"])
    n, j = 445, 21  # mesh cycle 445, its grid step 21 (ending on sample 20)
    y = jnp.asarray([[-0.018958464991588528, -4.5279701513662615e-05, -0.0038118910332460834, -1.265529594423124,
                      0.006211444588709039, -0.5347466806440248]])
    start = n * s.period
    out = s.advance(init_carry(y), start + tmpl["t0"][j], tmpl["h"][j], pair_error(model.params.pitch, n, 1),
                    s.k_tab[j], s.torque_at(start)[j])
    assert int(out[1][0]) == 0 and 0 < int(out[3][0]) < 60, (out[1], out[3])
