"""A fused fixed-grid engine for Eq. 7 ensembles with event-located backlash crossings.

Why: a vmapped adaptive ``diffeqsolve`` is a masked while loop, so every member pays for the slowest member's
steps and per-step overhead. Here all members advance together in one ``lax.scan`` over a common step grid
that lands on every Eq. 8 stiffness breakpoint and mesh-cycle boundary (:func:`rattlejax.fixed_grid`), so
inside a step ``k(t)`` and ``e(t)`` are smooth and the only non-smoothness left is the backlash kink at
``u = z + e = 0`` and ``u = -eta``. Each step is:

1. a Dormand-Prince 5 step with the backlash branch **frozen** at the one the member starts in (the smooth
   continuation of that branch, so the Runge-Kutta stages never straddle a kink);
2. if the member ends in another branch, the crossing time is located on the step's cubic Hermite
   interpolant (Newton, 8 iterations) and the step is redone as two frozen-branch steps, to the crossing and
   from it.

Both paths are computed for every member (branch-free); ``jnp.where`` picks. The force is continuous at a
crossing, so locating it to the interpolant's O(h^4) is enough for the step to keep order 5. A member that
crosses twice inside one step (gap crossed within a step) is handled only to first order; the steps per mesh
period should keep that rare (``crossings_missed`` counts steps where it happened).

Validated against the event-located scipy reference (``tests/test_event_rk.py``) and measured in
``benchmarks/peers.py``. Scope: :class:`rattlejax.GearRattle1DOF` with exact backlash (``backlash_width = 0``),
all members sharing ``nu`` (one step grid).
"""

from __future__ import annotations


import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._models.gear_model import GearRattle1DOF
from .solve import fixed_grid
from .._validation import check_choice, check_int, check_positive, finite_float

# Dormand-Prince 5(4) tableau (Dormand and Prince, J. Comput. Appl. Math. 6 (1980)); the 5th-order weights
_C = (0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0)
_A = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
)
_B = (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84)


def _branch(u, eta):
    """0: drive-flank contact (u > 0), 1: gap, 2: back-flank contact (u < -eta)."""
    return jnp.where(u > 0, 0, jnp.where(u < -eta, 2, 1))


def _accel(models, t, z, v, e, branch):
    t = jnp.broadcast_to(t, z.shape)  # per member after a crossing split
    k = jax.vmap(lambda m, tt: m.stiffness(tt, m.mesh_period))(models, t)
    f = jax.vmap(lambda m, tt: m.forcing(tt))(models, t)
    u = z + e
    g = jnp.where(branch == 0, u, jnp.where(branch == 2, u + models.eta, 0.0))
    return f - k * g - 2.0 * models.zeta * v


_A_TABLE = np.array([row + (0.0,) * (6 - len(row)) for row in _A])


def _dp5(models, t, h, z, v, e, branch):
    # the stage loop rolled: one right-hand side to compile instead of six per call (three calls per step; the
    # per-member stiffness and forcing made each copy large: tests/test_event_rk.py's two grids compiled in 47 s
    # unrolled)
    a, c = jnp.asarray(_A_TABLE), jnp.asarray(_C)
    zero = jnp.zeros((6,) + jnp.shape(z), jnp.result_type(z, h))

    def stage(i, s):
        kz, kv = s
        zi = z + h * _weighted(a[i], kz)
        vi = v + h * _weighted(a[i], kv)
        return kz.at[i].set(vi), kv.at[i].set(_accel(models, t + c[i] * h, zi, vi, e, branch))

    kz, kv = jax.lax.fori_loop(0, 6, stage, (zero, zero))
    b = jnp.asarray(_B)
    return z + h * _weighted(b, kz), v + h * _weighted(b, kv)


def _weighted(row, ks):
    """``sum_j row[j] ks[j]`` element by element (a dot product's summation order may differ between lanes, and
    a member's result would then depend on its place in the batch)."""
    return sum(row[j] * ks[j] for j in range(ks.shape[0]))


def _crossing_fraction(z0, v0, z1, v1, h, e, threshold):
    """theta in [0, 1] where the cubic Hermite interpolant of z + e reaches ``threshold``."""
    s0, s1 = z0 + e - threshold, z1 + e - threshold
    denom = jnp.where(s0 != s1, s0 - s1, 1.0)
    theta = jnp.clip(s0 / denom, 0.0, 1.0)
    for _ in range(8):
        t2, t3 = theta * theta, theta**3
        h00, h10, h01, h11 = 2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + theta, -2 * t3 + 3 * t2, t3 - t2
        s = h00 * z0 + h10 * h * v0 + h01 * z1 + h11 * h * v1 + e - threshold
        d00, d10, d01, d11 = 6 * t2 - 6 * theta, 3 * t2 - 4 * theta + 1, -6 * t2 + 6 * theta, 3 * t2 - 2 * theta
        ds = d00 * z0 + d10 * h * v0 + d01 * z1 + d11 * h * v1
        ds = jnp.where(jnp.abs(ds) > 0, ds, 1.0)
        theta = jnp.clip(theta - s / ds, 0.0, 1.0)
    return theta


def _step(models, carry, step):
    z, v, missed = carry
    t, h = step
    e = jax.vmap(lambda m: m.transmission_error(t + 0.5 * h))(models)
    eta = models.eta
    b0 = _branch(z + e, eta)
    zt, vt = _dp5(models, t, h, z, v, e, b0)
    b1 = _branch(zt + e, eta)
    crossed = b1 != b0
    # the branch boundary crossed first: leaving drive or entering drive is u = 0, else u = -eta
    threshold = jnp.where((b0 == 0) | ((b0 == 1) & (b1 == 0)), 0.0, -eta)
    theta = _crossing_fraction(z, v, zt, vt, h, e, threshold)
    theta = jnp.where(crossed, theta, 0.5)
    zc, vc = _dp5(models, t, theta * h, z, v, e, b0)
    # after the crossing the member is in the branch next to b0 on the way to b1
    b_next = jnp.where(b0 == 1, b1, 1)
    z2, v2 = _dp5(models, t + theta * h, (1.0 - theta) * h, zc, vc, e, b_next)
    missed = missed + jnp.sum(crossed & (_branch(z2 + e, eta) != b_next)).astype(missed.dtype)
    z = jnp.where(crossed, z2, zt)
    v = jnp.where(crossed, v2, vt)
    return (z, v, missed), None


@eqx.filter_jit
def _run(models, z0, v0, ts, hs):
    (z, v, missed), _ = jax.lax.scan(lambda c, s: _step(models, c, s), (z0, v0, jnp.zeros((), float)), (ts, hs))
    return jnp.stack([z, v], axis=-1), missed


def solve_event_rk(models: GearRattle1DOF, t1: float, *, unit: str = "excitation", steps_per_mesh: int = 48,
                   y0=None):
    """Final states of a batch of Eq. 7 models after ``t1`` (from rest by default), by the fused engine.

    Args:
        models: a :class:`rattlejax.GearRattle1DOF` whose array leaves have a leading member axis ``(B, ...)``
            (e.g. stacked pitch realisations, backlash or damping values); ``nu`` must be the same for all.
        t1: end time in ``unit`` (``"excitation"``, ``"mesh"`` periods or ``"time"``, t*).
        steps_per_mesh: grid steps per mesh period (the breakpoints are added to the grid).
        y0: initial states ``(B, 2)`` (default rest).

    Returns:
        ``(ys, crossings_missed)``: states at ``t1``, shape ``(B, 2)``, and the number of member-steps where a
        second crossing inside one step was handled to first order only.
    """
    if not isinstance(models, GearRattle1DOF):
        raise ValueError(f"models = {type(models).__name__}: the event engine handles GearRattle1DOF (Eq. 7) only")
    check_choice("unit", unit, ("excitation", "mesh", "time"))
    steps_per_mesh = check_int("steps_per_mesh", steps_per_mesh, lower=4)
    nus = np.atleast_1d(np.asarray(models.nu))
    if nus.ndim != 1 or not np.all(nus == nus[0]):
        raise ValueError("models must share nu (one step grid for the batch); sweep nu with run_ensemble instead")
    if np.any(np.asarray(models.backlash_width) != 0):
        raise ValueError("the event engine needs exact backlash (backlash_width = 0): it locates the kinks itself")
    if models.damping_mode != "always":
        raise ValueError(f"damping_mode = {models.damping_mode!r}: the event engine handles damping acting at all "
                         "times ('always') only; use rattlejax.solve")
    b = nus.size
    one = jax.tree_util.tree_map(lambda x: x[0] if eqx.is_array(x) and x.ndim and x.shape[0] == b else x, models)
    scale = one.time_scale(unit)
    t_end = finite_float("t1", t1) * scale
    check_positive("t1", t_end)
    grid = fixed_grid(one, 0.0, t_end, float(one.mesh_period) / steps_per_mesh)
    ts, hs = jnp.asarray(grid[:-1]), jnp.asarray(np.diff(grid))
    if y0 is None:
        y0 = jnp.zeros((b, 2))
    y0 = jnp.asarray(y0, dtype=float)
    if y0.shape != (b, 2):
        raise ValueError(f"y0 has shape {y0.shape}; expected ({b}, 2)")
    return _run(models, y0[:, 0], y0[:, 1], ts, hs)


def steps_for(model: GearRattle1DOF, t1_excitation: float, steps_per_mesh: int) -> int:
    """Number of grid steps the engine takes (for reporting)."""
    period = float(model.mesh_period)
    return len(fixed_grid(model, 0.0, t1_excitation * float(model.excitation_period), period / steps_per_mesh)) - 1


__all__ = ["solve_event_rk", "steps_for"]
