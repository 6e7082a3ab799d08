"""The affine engine split across devices (``jax.shard_map``, one share per device) gives each member the result it
gets on one device: run on two host CPU devices in a subprocess (the device count is fixed when jax starts)."""

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import rattlejax as rj
from xla_flags import subprocess_env

SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np, jax
    import rattlejax as rj
    assert jax.local_device_count() == 2
    base = rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False)
    gear = rj.default_gear_pair()
    draw = lambda r: rj.PitchDeviations.uniform(rj.realisation_key(0, r), gear.z1, gear.z2, 0.5, 0.6)
    # 129 members: two shares of 65 (one padding copy); member 7 starts from NaN
    batch = rj.stack_models([rj.with_pitch(base, draw(r)) for r in range(129)])
    y0 = np.zeros((129, 2)); y0[7] = np.nan
    one = rj.solve_affine(batch, 0.5, y0=y0, devices=1, poincare=True)
    two = rj.solve_affine(batch, 0.5, y0=y0, poincare=True)
    out = {k: np.asarray(getattr(r, f)).tolist() for r, k0 in ((one, "one"), (two, "two"))
           for f in ("ys", "code", "crossings", "grazing", "poincare") for k in [k0 + "_" + f]}
    out["buffered"] = [int(one.buffered), int(two.buffered)]
    # the per-member engine: every member with its own zeta
    models = rj.stack_models([rj.with_pitch(rj.GearRattle1DOF.paper_fig4(zeta=0.03 + 1e-4 * r, pitch_errors=False),
                                            draw(r)) for r in range(129)])
    from rattlejax._solver import member_devices
    m1 = rj.solve_affine_members(models, 0.25, y0=y0, devices=1)
    m2 = rj.solve_affine_members(models, 0.25, y0=y0)
    # 129 members do not split in two: padded by one copy, not run on one device
    out["member_runner_devices"] = [k[1] for k in member_devices._RUNNERS if k[0][0] == "members"]
    for r, k0 in ((m1, "mone"), (m2, "mtwo")):
        for f in ("ys", "code", "crossings"):
            out[k0 + "_" + f] = np.asarray(getattr(r, f)).tolist()
    # Lyapunov exponents by tangent propagation through the same engine: 128 members (two shares of 64); k = 1
    # (the tangent compile of k = 2 doubled this test's time; Liouville's sum is tested in test_lyapunov_affine.py)
    sub = rj.stack_models([rj.with_pitch(base, draw(r)) for r in range(128)])
    l1 = rj.lyapunov_affine(sub, duration=1.0, transient=0.5, k=1, devices=1)
    l2 = rj.lyapunov_affine(sub, duration=1.0, transient=0.5, k=1)
    out["lone"], out["ltwo"] = np.asarray(l1.exponents).tolist(), np.asarray(l2.exponents).tolist()
    out["lok"] = [bool(np.all(l1.success)), bool(np.all(l2.success))]
    json.dump(out, sys.stdout)
""")


@pytest.fixture(scope="module")
def two_devices():
    env = subprocess_env(2)
    proc = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return {k: np.asarray(v, dtype=float) for k, v in json.loads(proc.stdout.splitlines()[-1]).items()}


def test_two_device_shares_equal_one_device(two_devices):
    r = two_devices
    ok = np.ones(129, bool)
    ok[7] = False
    # every step is exact, so the members' results agree to rounding whatever the share (buffer sizes differ)
    np.testing.assert_allclose(r["two_ys"][ok], r["one_ys"][ok], rtol=0, atol=1e-11)
    np.testing.assert_allclose(r["two_poincare"][:, ok], r["one_poincare"][:, ok], rtol=0, atol=1e-11)
    np.testing.assert_array_equal(r["two_crossings"][ok], r["one_crossings"][ok])
    assert r["one_crossings"][ok].min() > 0  # the members rattle: the buffer passes ran on both shares
    # the NaN member is flagged alone, on either layout; the padding copy of member 128 is not returned
    np.testing.assert_array_equal(r["two_code"], r["one_code"])
    assert r["two_code"][7] == 4 and np.all(r["two_code"][ok] == 0)
    assert r["two_ys"].shape == (129, 2)


def test_more_devices_than_there_are_is_refused():
    m = rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False)
    with pytest.raises(ValueError, match=r"devices = 64: only 1 local device.*xla_force_host_platform_device_count"):
        rj.solve_affine(m, 0.1, devices=64)


def test_per_member_engine_on_two_devices_equals_one(two_devices):
    r = two_devices
    ok = np.ones(129, bool)
    ok[7] = False
    np.testing.assert_allclose(r["mtwo_ys"][ok], r["mone_ys"][ok], rtol=0, atol=1e-11)
    np.testing.assert_array_equal(r["mtwo_crossings"], r["mone_crossings"])
    assert r["mone_crossings"][ok].min() > 0
    np.testing.assert_array_equal(r["mtwo_code"], r["mone_code"])
    assert r["mtwo_code"][7] == 4 and np.all(r["mtwo_code"][ok] == 0)
    # the odd batch really ran on two devices (before, it fell back to one and this test compared one with one)
    assert list(r["member_runner_devices"]) == [2]
    assert r["mtwo_ys"].shape == (129, 2)


def test_lyapunov_exponent_on_two_devices_equals_one(two_devices):
    r = two_devices
    assert r["lok"].all()
    np.testing.assert_allclose(r["ltwo"], r["lone"], rtol=0, atol=1e-10)
    # a damped periodic regime (zeta = 0.05): the largest exponent is negative, and above -2 zeta (the sum of both)
    assert np.all(r["lone"][:, 0] < 0) and np.all(r["lone"][:, 0] > -0.1)


def test_a_batch_run_in_chunks_equals_one_call(monkeypatch):
    from rattlejax._solver import affine_engine

    base = rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False)
    gear = rj.default_gear_pair()
    batch = rj.stack_models([rj.with_pitch(base, rj.PitchDeviations.uniform(rj.realisation_key(0, r), gear.z1,
                                                                            gear.z2, 0.5, 0.6)) for r in range(40)])
    whole = rj.solve_affine(batch, 0.25, poincare=True)
    monkeypatch.setattr(affine_engine, "MAX_SHARE", 16)  # 40 members: 3 chunks of 14 (2 padding copies)
    parts = rj.solve_affine(batch, 0.25, poincare=True)
    np.testing.assert_allclose(parts.ys, whole.ys, rtol=0, atol=1e-12)
    np.testing.assert_allclose(parts.poincare, whole.poincare, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(parts.crossings, whole.crossings)
    assert parts.ys.shape == (40, 2) and int(np.sum(np.asarray(whole.crossings) > 0)) >= 35  # they rattle


def test_runner_cache_keeps_one_runner_per_key_and_device_count_and_drops_the_oldest(monkeypatch):
    from rattlejax._solver import member_devices as md

    monkeypatch.setattr(md, "_RUNNERS", type(md._RUNNERS)())
    monkeypatch.setattr(md, "RUNNER_CACHE_SIZE", 3)
    # the mesh of two devices does not exist here: the runner pair is stood in for
    monkeypatch.setattr(md, "sharded", lambda fn, n_dev, in_axes, out_axes, **kw: (fn, n_dev))
    built = []

    def factory(tag):
        def make():
            built.append(tag)
            return lambda x: x
        return make

    first = md.cached_sharded("a", factory("a"), 1, (0,), 0)
    assert md.cached_sharded("a", factory("a again"), 1, (0,), 0) is first  # built once per key
    md.cached_sharded("a", factory("a, 2 devices"), 2, (0,), 0)  # the device count is part of the key
    md.cached_sharded("b", factory("b"), 1, (0,), 0)
    md.cached_sharded("a", factory("a touched"), 1, (0,), 0)  # used again: now the newest
    md.cached_sharded("c", factory("c"), 1, (0,), 0)  # a fourth runner evicts the least recently used
    assert built == ["a", "a, 2 devices", "b", "c"]
    assert list(md._RUNNERS) == [("b", 1), ("a", 1), ("c", 1)]
