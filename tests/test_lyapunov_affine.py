"""The affine tangent engine (rj.lyapunov_affine, lyapunov_map's "affine" engine): the tangent of one mesh period
against central finite differences of the exact flow (rj.solve_affine) on crossing and non-crossing members and in
both damping modes, Liouville's identity, a failed member reported alone, the engine choice.

Every lyapunov_affine call here has 2 members, k = 2 and 20 mesh periods: one compilation of the tangent engine
(shared with test_lyapunov.py's map test: same members per group, k, periods and table shapes)."""

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import rattlejax as rj

N_MESH = 20
#: zeta = 5e-2 gives the tables the Taylor degree of test_lyapunov.py's map (whose zeta = 1e-3 group is padded
#: to its zeta = 5e-2 group's): every tangent run of the two files is one compilation
ZETA = 0.05
#: a loaded pair (B0 = 1): member 0 starts in the gap moving to the drive flank (crosses), member 1 at rest on the
#: drive flank near its static deflection (stays in contact)
ETAS = [4.0, 16.6666]
Y0 = np.array([[-2.0, 0.5], [1.0, 0.0]])


def _pair(damping_mode: str):
    b = rj.GearRattle1DOF.paper_fig4(pitch_errors=False)
    m = rj.GearRattle1DOF(zeta=ZETA, eta=4.0, nu=b.nu, amplitudes=b.amplitudes, z1=b.z1, mean_force=1.0,
                          stiffness=b.stiffness, damping_mode=damping_mode)
    return m, eqx.filter_vmap(lambda e: rj.set_path(m, "eta", e))(jnp.asarray(ETAS))


def _fd_monodromy(m, h=1e-6):
    """Central differences of the exact one-mesh-period flow (rj.solve_affine), both members: ``(2, 2, 2)``."""
    signs = [(j, s) for j in range(2) for s in (1.0, -1.0)]
    etas = np.repeat(ETAS, len(signs))
    y0 = np.concatenate([[y + s * h * np.eye(2)[j] for j, s in signs] for y in Y0])
    models = eqx.filter_vmap(lambda e: rj.set_path(m, "eta", e))(jnp.asarray(etas))
    out = rj.solve_affine(models, 1.0, unit="mesh", y0=y0)
    assert bool(np.all(out.success))
    ys = np.asarray(out.ys).reshape(2, 2, 2, 2)  # member, column j, sign, state
    return np.moveaxis((ys[:, :, 0] - ys[:, :, 1]) / (2 * h), 1, 2), np.asarray(out.crossings).reshape(2, 4)


@pytest.mark.parametrize("damping_mode", ["always", "contact"])
def test_tangent_of_a_mesh_period_matches_finite_differences(damping_mode):
    m, pair = _pair(damping_mode)
    r = rj.lyapunov_affine(pair, duration=N_MESH, unit="mesh", k=2, y0=Y0)
    assert r.engine == "affine" and bool(np.all(r.success))
    period = float(m.mesh_period)
    fd, crossings = _fd_monodromy(m)
    assert np.all(crossings[0] >= 1) and np.all(crossings[1] == 0)  # one crossing member, one that stays in contact
    # the first interval starts from Q = I: R's diagonal is |M e1| and det M / |M e1|
    logs = np.asarray(r.running[:, 0]) * period
    np.testing.assert_allclose(np.exp(logs[:, 0]), np.linalg.norm(fd[:, :, 0], axis=1), rtol=1e-6)
    np.testing.assert_allclose(np.exp(logs.sum(axis=1)), np.abs(np.linalg.det(fd)), rtol=1e-6)
    if damping_mode == "always":
        # Liouville: every branch map has det exp(-2 zeta h) and the saltation at a crossing is the identity
        np.testing.assert_allclose(np.linalg.det(fd), math.exp(-2 * ZETA * period), rtol=1e-6)
        np.testing.assert_allclose(np.asarray(r.exponents).sum(axis=1), -2 * ZETA, rtol=1e-10)
    else:
        # the gap has no damping: the crossing member's volume contracts less than exp(-2 zeta T)
        assert np.linalg.det(fd[0]) > math.exp(-2 * ZETA * period) * (1 + 1e-3)


def test_a_failed_member_is_reported_alone():
    _, pair = _pair("always")
    good = rj.lyapunov_affine(pair, duration=N_MESH, unit="mesh", k=2, y0=Y0)
    bad = rj.lyapunov_affine(pair, duration=N_MESH, unit="mesh", k=2, y0=[[np.nan, 0.0], Y0[1]])
    assert np.asarray(bad.success).tolist() == [False, True]
    np.testing.assert_allclose(np.asarray(bad.exponents[1]), np.asarray(good.exponents[1]), rtol=1e-12, atol=1e-15)


def test_a_run_continued_from_a_later_cycle_is_the_same_run():
    # the exponents of a run from t* = 0 with a 5-cycle transient equal those of a run started at cycle 5 from the
    # state there (rj.solve_affine), and of one started at cycle 2 with a 3-cycle transient: first_cycle sets the
    # forcing's phase (12 mesh cycles per excitation period); a start read as t* = 0 would put it 5 cycles off
    m = rj.GearRattle1DOF.paper_fig4(zeta=ZETA, pitch_errors=False)  # double-sided impacts: phase-dependent
    pair = rj.stack_models([m, m])
    whole = rj.lyapunov_affine(pair, duration=N_MESH, transient=5, unit="mesh", k=2, y0=Y0)
    at = lambda c: np.asarray(rj.solve_affine(pair, c, unit="mesh", y0=Y0).ys).reshape(2, 2)  # noqa: E731
    later = rj.lyapunov_affine(pair, duration=N_MESH, unit="mesh", k=2, y0=at(5), first_cycle=5)
    split = rj.lyapunov_affine(pair, duration=N_MESH, transient=3, unit="mesh", k=2, y0=at(2), first_cycle=2)
    for r in (later, split):
        np.testing.assert_allclose(np.asarray(r.exponents), np.asarray(whole.exponents), rtol=1e-9, atol=1e-12)
    shifted = rj.lyapunov_affine(pair, duration=N_MESH, unit="mesh", k=2, y0=at(5))
    assert np.max(np.abs(np.asarray(shifted.exponents) - np.asarray(whole.exponents))) > 1e-6


def test_affine_out_of_scope_raises_before_compiling():
    m = rj.GearRattle1DOF.paper_fig4(pitch_errors=False)
    smooth = rj.GearRattle1DOF(zeta=m.zeta, eta=m.eta, nu=m.nu, amplitudes=m.amplitudes, z1=m.z1, backlash_width=0.1)
    with pytest.raises(ValueError, match="backlash_width"):
        rj.lyapunov_map(smooth, eta=[4.0], zeta=[1e-2], duration=20, unit="mesh",
                        solver=rj.SolverSettings(engine="affine"))
    with pytest.raises(ValueError, match="k"):
        rj.lyapunov_affine(m, duration=20, unit="mesh", k=3)


LONE_MEMBER = """
import numpy as np, rattlejax as rj
from rattlejax._dynamics.lyapunov_affine import lyapunov_affine
base = rj.GearRattle1DOF.paper_fig4(pitch_errors=False)
a, b, c = (rj.set_path(rj.set_path(base, "eta", e), "zeta", z) for e, z in ((4.0, 1e-3), (20.0, 1e-3), (4.0, 1e-2)))
kw = dict(duration=120, transient=24, unit="mesh", k=2)
pair = np.asarray(lyapunov_affine(rj.stack_models([a, b]), **kw).exponents)[0]
lone = np.asarray(lyapunov_affine(rj.stack_models([a, c]), **kw).exponents)[0]  # a alone in its zeta group
print(repr(float(np.max(np.abs(pair - lone)))))
"""


def test_a_member_alone_in_its_group_has_the_exponents_it_has_with_company():
    """Under XLA's default flags (a user's run; tests/xla_flags.py) a batch of one compiled into other code whose
    last bits differ: the chaotic member (zeta = 1e-3) then had other exponents (6e-4 off) when its zeta group of a
    map, or its chunk, held it alone. A group of one now runs as two copies."""
    import subprocess
    import sys

    from xla_flags import subprocess_env

    out = subprocess.run([sys.executable, "-c", LONE_MEMBER], env=subprocess_env(1, xla_defaults=True), check=True,
                         capture_output=True, text=True).stdout.strip().splitlines()[-1]
    assert float(out) == 0.0
