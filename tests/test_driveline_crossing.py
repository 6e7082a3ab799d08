"""Location of Eq. 3's piece boundaries inside a step (the driveline engine's redo): on motions whose scalars are
exactly cubic in time the Hermite interpolants are exact, so the located fraction must be the first root of the
cubic at the boundary, which numpy's polynomial roots give independently."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import rattlejax as rj
from rattlejax._solver.driveline_crossing import first_crossing, next_crossing
from rattlejax._solver.driveline_members import members_of

H = 2e-5  # step [s]


@pytest.fixture(scope="module")
def lanes():
    """Two lanes of the rattling default with a smoothed clutch-stage band (all three scalars have bands)."""
    base = rj.periodic_rattle_driveline()
    model = eqx.tree_at(lambda m: m.params.clutch.angle_width, base, jnp.asarray(2e-3))
    return members_of(rj.stack_models([model, model]))


def cubic(c, th):
    """``x(th) = c0 + c1 th + c2 th^2 + c3 th^3`` over the step fraction and its time derivative [per s]."""
    return c[0] + c[1] * th + c[2] * th**2 + c[3] * th**3, (c[1] + 2 * c[2] * th + 3 * c[3] * th**2) / H


def first_root(c, b, lo=0.0, hi=1.0):
    """The first root in (lo, hi] of ``x(th) = b`` (numpy, independent of the Newton iteration under test)."""
    r = np.roots([c[3], c[2], c[1], c[0] - b])
    r = np.real(r[(np.abs(np.imag(r)) < 1e-12) & (np.real(r) > lo) & (np.real(r) <= hi)])
    return float(np.min(r))


def states(m, d_coef, psi1_coef, w1_coef):
    """``(y0, f0, y1, f1)`` of two identical lanes whose backlash coordinate, clutch angle and clutch rate follow
    the cubics (a cubic clutch rate is not the derivative of the clutch angle here: the locator uses each
    scalar's own value and rate, which is all this checks)."""
    r3 = float(m.r3[0])
    out = []
    for th in (0.0, 1.0):
        d, dd = cubic(d_coef, th)
        p, _ = cubic(psi1_coef, th)
        w, dw = cubic(w1_coef, th)
        y = np.zeros((6, 2))
        f = np.zeros((6, 2))
        y[2], y[5] = d / r3, dd / r3
        y[0] = p
        y[3] = w
        f[3] = dw
        out += [y, f]
    y0, f0, y1, f1 = out
    return tuple(jnp.asarray(a) for a in (y0, f0, y1, f1))


def locate(m, d_coef, psi1_coef, w1_coef, where=first_crossing):
    y0, f0, y1, f1 = states(m, d_coef, psi1_coef, w1_coef)
    return np.asarray(where(y0, f0, y1, f1, jnp.full((2,), H), jnp.zeros(2), m))


def test_a_contact_entered_on_a_cubic_is_located_at_the_cubic_s_root(lanes):
    m = lanes
    hw = 0.5 * float(m.width[0])
    # the wheel moves through the gap towards the drive flank and crosses the band's near edge (d = -hw) first;
    # clutch angle and rate stay still well inside their pieces (the clutch angle's cubic uses y[3] = 0 as rate)
    d_coef = [-3e-7, 1.5e-7, 4e-7, -1e-7]  # d(1) = 1.5e-7 > hw: the end is on the flank
    theta = locate(m, d_coef, [0.01, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0])
    want = first_root(d_coef, -hw)
    assert theta == pytest.approx(np.full(2, want), rel=1e-12, abs=1e-14)
    assert 0.0 < want < 1.0


def test_a_departure_downwards_takes_the_boundary_below(lanes):
    m = lanes
    eta, hw = float(m.eta[0]), 0.5 * float(m.width[0])
    # from inside the gap to beyond the back flank's band: the first boundary met is -eta + hw, not -eta - hw
    d_coef = [-0.5 * eta, -0.3 * eta, -0.3 * eta, 0.05 * eta]
    theta = locate(m, d_coef, [0.01, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0])
    assert theta == pytest.approx(np.full(2, first_root(d_coef, -eta + hw)), rel=1e-12)


def test_the_earliest_of_the_three_scalars_is_taken(lanes):
    m = lanes
    c = m.clutch
    lim, aw, rw = float(c.psi_lim[0]), 0.5 * float(c.angle_width[0]), 0.5 * float(c.rate_width[0])
    # the clutch rate reverses (crosses +rw) late, the angle enters the stage band (psi_lim - aw) early
    w1_coef = [3 * rw, -1 * rw, -3 * rw, 0.0]
    psi1_coef = [lim - 4 * aw, 2 * aw, 3 * aw, -0.2 * aw]
    theta = locate(m, [-0.5 * float(m.eta[0]), 0.0, 0.0, 0.0], psi1_coef, w1_coef)
    # the angle's interpolant uses the rate held in y[3], the clutch-rate cubic's value, not psi1_coef's own rate:
    # rebuild the expected angle cubic from the same Hermite data
    h00, h10, h01, h11 = (lambda t: 2 * t**3 - 3 * t**2 + 1, lambda t: t**3 - 2 * t**2 + t,
                          lambda t: 3 * t**2 - 2 * t**3, lambda t: t**3 - t**2)
    p0, p1 = cubic(psi1_coef, 0.0)[0], cubic(psi1_coef, 1.0)[0]
    v0, v1 = cubic(w1_coef, 0.0)[0] * H, cubic(w1_coef, 1.0)[0] * H
    ts = np.linspace(0, 1, 200001)
    angle = h00(ts) * p0 + h10(ts) * v0 + h01(ts) * p1 + h11(ts) * v1
    angle_root = ts[np.argmax(angle > lim - aw)]
    rate_root = first_root(w1_coef, rw)
    assert angle_root < rate_root
    assert theta == pytest.approx(np.full(2, angle_root), abs=1e-5)


def test_no_boundary_between_the_ends_gives_inf(lanes):
    m = lanes
    eta = float(m.eta[0])
    theta = locate(m, [-0.5 * eta, 0.1 * eta, -0.1 * eta, 0.0], [0.01, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0])
    assert np.all(np.isinf(theta))


def test_a_step_that_ended_short_is_continued_to_the_boundary_beyond_its_end(lanes):
    m = lanes
    hw = 0.5 * float(m.width[0])
    # the wheel approaches the drive flank and stops just short of the band's near edge (d = -hw) at the step's end
    d_coef = [-3e-7, 1.2e-7, 4e-8, -1e-8]  # d(1) = -1.5e-7 < -hw = -1e-7: still in the gap
    assert cubic(d_coef, 1.0)[0] < -hw
    theta = locate(m, d_coef, [0.01, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], where=next_crossing)
    want = first_root(d_coef, -hw, 1.0, 1.5)
    assert theta == pytest.approx(np.full(2, want), rel=1e-12)
    assert 1.0 < want < 1.5
    # slowly towards the back flank from the middle of the gap: its band is 500 steps away, beyond the reach
    away = [-0.5 * float(m.eta[0]), -1e-3 * float(m.eta[0]), 0.0, 0.0]
    assert np.all(np.isinf(locate(m, away, [0.01, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], where=next_crossing)))
