"""The affine ensemble engine for Eq. 7: exact branch maps for every member, exact crossings for the few that cross.

Method (issue 16). All members advance together in one ``lax.scan`` over a common step grid that lands on every
Eq. 8 kink and mesh-cycle start (:func:`rattlejax._solver.affine_maps.step_grid`). Inside a step Eq. 7 is linear in each
backlash branch, so the step is an exact affine map per branch, the same for all members
(:mod:`rattlejax._solver.affine_maps`, built once per run). Per step and member:

1. the branch (drive flank, gap, back flank) from ``u = z + e_n``; the map of that branch applied to the branch
   coordinate ``w = z + c`` (about 12 flops; time-only terms are in the shared maps);
2. a *safe* test: the member's exact trajectory at ``K`` interior detection nodes and at the end (3 flops per
   node) stays inside its branch by more than the interpolation bound ``|w0| rho_A + |w0'| rho_B + rho_P``;
   then the map's result is exact (no crossing can hide between the nodes);
3. members that are not safe (they cross, or may graze a boundary) are compacted into a fixed-capacity buffer
   (:func:`rattlejax._solver.compaction.compact`, gather, scatter; more passes while any remain, up to
   ``max_passes``) and resolved exactly by :func:`rattlejax._solver.affine_crossing.resolve_step`: every crossing
   located on the exact local Taylor series, any number of crossings per step (double crossings and grazing
   excursions are found by the interpolation bound and a minimum search, and counted).

Every step is exact to rounding (~1e-14 per step), so the error does not depend on ``steps_per_mesh``: that
parameter trades main-path work against the fraction of members that need the buffer.

Result codes (bit flags, per member, sticky over the run): 1 = needed the buffer but it stayed full after
``max_passes`` passes (that step's state is the unchecked branch map: not trustworthy); 2 = more crossings and
grazing checks in one step than ``max_iterations``; 4 = non-finite state (excluded from the buffer, so it
cannot crowd out the others). ``success`` is ``code == 0``.

Scope: :class:`rattlejax.GearRattle1DOF` (either ``damping_mode``) with exact backlash and exact pitch jumps
(widths 0), a piecewise-linear
stiffness (:class:`rattlejax.SatoStiffness` with width 0 or :class:`rattlejax.ConstantStiffness`); all members share
``zeta``, ``nu``, stiffness, ``B0`` and the forcing harmonics; ``eta``, the pitch deviations and the initial
state are per member. Validated in ``tests/test_affine_engine.py``; measured in ``benchmarks/peers.py``.
"""

from __future__ import annotations

import dataclasses
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .affine_crossing import resolve_step
from .affine_maps import affine_tables, step_grid
from .compaction import compact, left_after
from .member_devices import cached_sharded, member_devices, pad_members
from .._models.gear_model import GearRattle1DOF
from .._kernels.stiffness import ConstantStiffness, SatoStiffness
from .._validation import check_choice, check_int, check_positive, finite_float

CODE_OVERFLOW = 1
CODE_UNRESOLVED = 2
CODE_NONFINITE = 4


class AffineResult(eqx.Module):
    """Output of :func:`solve_affine` for ``B`` members.

    Attributes:
        ys: final states ``(B, 2)`` (``z``, ``z'``) at ``t1``.
        code: per-member result bit flags ``(B,)`` (0 = success; see :mod:`rattlejax._solver.affine_engine`).
        crossings: backlash crossings per member over the run ``(B,)``.
        multi_crossing_steps: steps in which the member crossed twice or more ``(B,)`` (handled exactly).
        grazing: crossings found only by the grazing test (no sign change at any node) ``(B,)``.
        buffered: member-steps resolved in the buffer (scalar), ``passes_max``: most buffer passes in one step.
        poincare: states at the mesh-cycle starts ``n T_z`` inside ``(0, t1]`` and at ``t1``, shape
            ``(n_samples, B, 2)``, or ``None``; ``poincare_times`` the matching times (a tuple of floats).
        steps: grid steps of the run.
    """

    ys: jax.Array
    code: jax.Array
    crossings: jax.Array
    multi_crossing_steps: jax.Array
    grazing: jax.Array
    buffered: jax.Array
    passes_max: jax.Array
    poincare: jax.Array | None
    poincare_times: tuple | None = eqx.field(static=True)
    steps: int = eqx.field(static=True)

    @property
    def success(self):
        return self.code == 0


def affine_unsupported(model) -> str | None:
    """Why the affine engine cannot run ``model`` (a sentence naming the field and its value), or None when it can.

    Structural checks only (the members' shared coefficients are checked by :func:`engine_setup`): Eq. 7
    (:class:`rattlejax.GearRattle1DOF`), exact backlash, a piecewise-linear stiffness, exact pitch jumps, lumped
    pitch sharing (``pitch_sharing = "lumped"``)."""
    if not isinstance(model, GearRattle1DOF):
        return f"model = {type(model).__name__}: the affine engine handles GearRattle1DOF (Eq. 7) only"
    if np.any(np.asarray(model.backlash_width) != 0):
        return (f"backlash_width = {np.asarray(model.backlash_width).tolist()}: the affine engine needs exact "
                f"backlash (backlash_width = 0); it locates the kinks itself")
    stiff = model.stiffness
    if isinstance(stiff, SatoStiffness):
        if np.any(np.asarray(stiff.width) != 0):
            return (f"stiffness width = {np.asarray(stiff.width).tolist()}: the affine engine needs the exact Eq. 8 "
                    f"stiffness (width = 0), linear between kinks")
    elif not isinstance(stiff, ConstantStiffness):
        return f"stiffness {type(stiff).__name__} is not piecewise linear: the affine engine cannot step it exactly"
    if model.pitch is not None and np.any(np.asarray(model.pitch.width) != 0):
        return (f"pitch width = {np.asarray(model.pitch.width).tolist()}: the affine engine needs exact pitch jumps "
                f"(pitch width = 0)")
    if model.damping_mode not in ("always", "contact"):
        return f"damping_mode = {model.damping_mode!r} is not handled by the affine engine"
    if model.pitch_sharing != "lumped":
        return (f"pitch_sharing = {model.pitch_sharing!r}: the affine engine lumps the pairs of the double-contact "
                f"zone into one transmission error per cycle (pitch_sharing = 'lumped' only)")
    return None


def resolve_engine(settings, models, engines: tuple[str, ...] = ("affine",)) -> tuple[str, str | None]:
    """The engine an ensemble entry point uses for :class:`rattlejax.SolverSettings` ``settings``.

    ``engines``: the fast engines the entry point can run (``"affine"``, for Eq. 7; ``"driveline"``, for Eq. 3:
    :func:`rattlejax.run_ensemble` and what is built on it). The fast engine for the models' type (the affine
    engine for :class:`rattlejax.GearRattle1DOF`, the driveline engine for :class:`rattlejax.Driveline3DOF`) is
    chosen, ``(name, None)``, when ``settings.engine`` is ``"auto"`` or that name and every model in ``models``
    (the base model with each grid value and a pitch realisation applied) is in its scope; otherwise
    ``("diffrax", reason)`` (``reason`` says why not; None when diffrax was asked for). ``"auto"`` also keeps
    diffrax when ``settings`` name a diffrax method other than the default or a step limit other than the default:
    both only mean something to diffrax, and a user who sets them asks for that solver (``rtol``, ``atol`` do not
    count: the affine engine is exact to rounding, tighter than any tolerance; the driveline engine uses ``rtol``
    with its own per-state absolute scale). A named engine out of scope, or one the entry point cannot run,
    raises ``ValueError`` naming why, before anything is compiled."""
    from .driveline_engine import driveline_unsupported
    from .solve import SolverSettings
    from .._models.driveline import Driveline3DOF

    requested = settings.engine
    if requested == "diffrax":
        return "diffrax", None
    if requested != "auto" and requested not in engines:
        raise ValueError(f"solver engine = {requested!r} is not available here: allowed 'auto', 'diffrax'"
                         + "".join(f", {e!r}" for e in engines))
    kind = "driveline" if isinstance(models[0], Driveline3DOF) else "affine"
    if requested != "auto" and requested != kind:
        why = affine_unsupported(models[0]) if requested == "affine" else driveline_unsupported(models)
        raise ValueError(f"solver engine = {requested!r} does not apply to this run: {why}; use engine = 'auto' "
                         f"or 'diffrax'")
    if kind not in engines:
        return "diffrax", (affine_unsupported(models[0]) if kind == "affine" else
                           f"model = {type(models[0]).__name__}: this entry point has no driveline engine")
    why = next((w for w in map(affine_unsupported, models) if w is not None), None) if kind == "affine" else \
        driveline_unsupported(models)
    if why is not None:
        if requested == kind:
            raise ValueError(f"solver engine = {requested!r} does not apply to this run: {why}; use engine = 'auto' "
                             f"or 'diffrax'")
        return "diffrax", why
    default = SolverSettings()
    if requested == "auto" and settings.method != default.method:
        return "diffrax", f"solver method = {settings.method!r} names a diffrax solver"
    if requested == "auto" and settings.max_steps != default.max_steps:
        return "diffrax", f"max_steps = {settings.max_steps} is a diffrax step limit"
    return kind, None


def shared_groups(models) -> list:
    """Index arrays of the members of a stacked model (leading axis ``B``) that share the engine's shared
    coefficients (``zeta``, ``nu``, ``mean_force``, forcing, stiffness): each group is one engine batch."""
    st = models.stiffness
    leaves = [models.zeta, models.nu, models.mean_force, models.amplitudes, models.phases,
              st.eps_alpha if isinstance(st, SatoStiffness) else st.value]
    b = int(np.shape(models.eta)[0])
    rows = np.concatenate([np.asarray(x, dtype=np.float64).reshape((b, -1)) for x in leaves], axis=1)
    _, inverse = np.unique(rows, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    return [np.flatnonzero(inverse == g) for g in range(int(inverse.max()) + 1)]


def _shared(models, b, name, value):
    a = np.asarray(value)
    if a.ndim and a.shape[0] == b and b > 1 and not np.all(a == a[:1]):
        raise ValueError(f"solve_affine: all members must share {name} (per-member {name} is not supported yet)")
    return a[0] if a.ndim and a.shape[0] == b else a


@dataclasses.dataclass(frozen=True)
class EngineSetup:
    """Host-side data of a batch of ``b`` members for the affine engine (see :func:`engine_setup`)."""

    b: int
    single: bool
    eta: np.ndarray  # (b,)
    stiffness: object  # shared SatoStiffness(eps) or ConstantStiffness(value), scalar leaves
    zeta: float
    nu: float
    mean: float
    amps: np.ndarray
    phases: np.ndarray
    gap_damping: bool
    pinion: np.ndarray | None  # (b, z1) pitch deviations, or None
    wheel: np.ndarray | None  # (b, z2)
    cylinders: int
    z1: int

    @property
    def period(self) -> float:
        return 2.0 * np.pi / self.nu

    @property
    def w1(self) -> float:
        """Angular frequency of the first forcing harmonic (rad per unit t*)."""
        return 0.5 * self.cylinders * self.nu / self.z1

    @property
    def omegas(self) -> np.ndarray:
        return self.w1 * np.arange(1, self.amps.size + 1)

    def key(self) -> tuple:
        """The shared coefficients as a hashable tuple (tables are a function of it and the grid)."""
        st = ("sato", float(self.stiffness.eps_alpha)) if isinstance(self.stiffness, SatoStiffness) else (
            "const", float(self.stiffness.value))
        return (st, self.zeta, self.nu, self.mean, tuple(self.amps.tolist()), tuple(self.phases.tolist()),
                self.gap_damping, self.cylinders, self.z1)

    def errors(self, n_cycles: int) -> np.ndarray:
        """Transmission error ``e_n = x_p[n mod z1] - x_w[n mod z2]`` per cycle and member, ``(n_cycles, b)``."""
        if self.pinion is None:
            return np.zeros((n_cycles, self.b))
        n = np.arange(n_cycles)
        return (self.pinion[:, n % self.pinion.shape[1]] - self.wheel[:, n % self.wheel.shape[1]]).T


def batch_members(models, caller: str) -> tuple[np.ndarray, bool, int]:
    """The checks every affine engine makes first: ``models`` in scope (:func:`affine_unsupported`, raised as
    ``ValueError`` prefixed by ``caller``) and ``eta`` with at most one leading member axis. Returns ``(eta (B,),
    single, B)``; ``single``: ``models`` is one model without a member axis."""
    why = affine_unsupported(models)
    if why is not None:
        raise ValueError(f"{caller}: {why}")
    eta = np.atleast_1d(np.asarray(models.eta, dtype=np.float64))
    if eta.ndim != 1:
        raise ValueError(f"eta has shape {eta.shape}: expected one leading member axis")
    return eta, np.ndim(models.eta) == 0, eta.size


def engine_setup(models: GearRattle1DOF) -> EngineSetup:
    """Validate ``models`` for the affine engine and read its host-side data; raises ``ValueError`` naming why not.

    ``models``: a :class:`rattlejax.GearRattle1DOF` with a leading member axis ``(B, ...)`` on its array leaves, or a
    single model. ``eta`` and the pitch deviations may differ per member; ``zeta``, ``nu``, stiffness,
    ``mean_force``, ``amplitudes`` and ``phases`` must be shared."""
    eta_all, single, b = batch_members(models, "solve_affine")
    stiff = models.stiffness
    if isinstance(stiff, SatoStiffness):
        stiff = SatoStiffness(float(_shared(models, b, "stiffness", stiff.eps_alpha)))
    else:
        stiff = ConstantStiffness(float(_shared(models, b, "stiffness", stiff.value)))
    xp = xw = None
    if models.pitch is not None:
        xp = np.asarray(models.pitch.pinion, dtype=np.float64).reshape((b, -1))
        xw = np.asarray(models.pitch.wheel, dtype=np.float64).reshape((b, -1))
    return EngineSetup(
        b, single, eta_all, stiff, float(_shared(models, b, "zeta", models.zeta)),
        float(_shared(models, b, "nu", models.nu)), float(_shared(models, b, "mean_force", models.mean_force)),
        np.atleast_1d(_shared(models, b, "amplitudes", models.amplitudes)).astype(np.float64),
        np.atleast_1d(_shared(models, b, "phases", models.phases)).astype(np.float64),
        models.damping_mode == "always", xp, xw, int(models.cylinders), int(models.z1))


def init_carry(z0, v0):
    """The engine's per-run carry: ``(z, v, code, crossings, multi, grazing, buffered, passes_max)``."""
    zi = jnp.zeros(z0.shape, jnp.int32)
    return (z0, v0, zi, zi, zi, zi, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def branch_coordinates(z, v, e, eta):
    """Each member's backlash branch at the step start and its branch coordinate (traced, ``(B,)`` arrays).

    ``u = z + e``: drive flank ``u > 0``, back flank ``u < -eta``, gap between (on a boundary the velocity says
    which side the member enters). Returns ``(drive, back, gap, c, w)`` with ``w = z + c`` the deflection from the
    branch's own zero (``c = e``, plus ``eta`` on the back flank)."""
    u = z + e
    drive = (u > 0) | ((u == 0) & (v > 0))
    back = ~drive & ((u < -eta) | ((u == -eta) & (v < 0)))
    gap = ~drive & ~back
    c = e + jnp.where(back, eta, 0.0)
    return drive, back, gap, c, z + c


def advance(carry, eta, e, x, max_passes, max_iterations, *, capacity: int):
    """One grid step for all ``B`` members (traced): the branch map, the safe test, the buffer passes.

    Args:
        carry: as :func:`init_carry` (per-member ``(B,)`` arrays and two scalar counters).
        eta ``(B,)``; e ``(B,)``: the step's transmission error; x: this step's tables (``maps`` ``(2, 6)``,
            ``detect`` ``(2, 3, K)``, ``rho`` ``(2, 3)``, ``nodes``, ``local``, ``rho_fine``, ``h``).

    Returns:
        the carry at the step end.
    """
    z, v, code, ncross, nmulti, ngraze, nbuf, pmax = carry
    B = z.shape[0]
    drive, back, gap, c, w = branch_coordinates(z, v, e, eta)
    mk, mg = x["maps"][0], x["maps"][1]
    w1 = jnp.where(gap, w + mg[2] * v + mg[4], mk[0] * w + mk[2] * v + mk[4])
    v1 = jnp.where(gap, mg[3] * v + mg[5], mk[1] * w + mk[3] * v + mk[5])
    dk, dg = x["detect"][0], x["detect"][1]  # (3, K)
    nodes = jnp.where(gap[None, :], w[None, :] + dg[1][:, None] * v[None, :] + dg[2][:, None],
                      dk[0][:, None] * w[None, :] + dk[1][:, None] * v[None, :] + dk[2][:, None])
    # the interpolant runs through the start node too: a member that has just entered a branch starts close
    # to its boundary and may leave again before the first detection node
    lo = jnp.minimum(jnp.minimum(jnp.min(nodes, axis=0), w1), w)
    hi = jnp.maximum(jnp.maximum(jnp.max(nodes, axis=0), w1), w)
    rk, rg = x["rho"][0], x["rho"][1]
    rho = jnp.where(gap, rg[1] * jnp.abs(v) + rg[2], rk[0] * jnp.abs(w) + rk[1] * jnp.abs(v) + rk[2])
    safe = jnp.where(drive, lo - rho > 0, jnp.where(back, hi + rho < 0, (hi + rho < 0) & (lo - rho > -eta)))
    finite = jnp.isfinite(z) & jnp.isfinite(v)
    need = ~safe & finite
    z_new, v_new = w1 - c, v1

    def pass_(s, size):
        zn, vn, remaining, nc, nm, ng, p = s
        idx = compact(remaining, size)
        take = lambda a: jnp.take(a, idx, mode="fill", fill_value=0.0)  # noqa: E731
        zb, vb, cb, gb, unres = resolve_step(take(z), take(v), take(e), jnp.take(eta, idx, mode="fill",
                                             fill_value=1.0), x["nodes"], x["local"], x["rho_fine"], x["h"],
                                             idx < B, max_iterations=max_iterations)
        put = lambda a, val: a.at[idx].set(val, mode="drop")  # noqa: E731
        zn, vn = put(zn, zb), put(vn, vb)
        nc = nc.at[idx].add(cb, mode="drop")
        nm = nm.at[idx].add((cb >= 2).astype(nm.dtype), mode="drop")
        ng = ng.at[idx].add(gb, mode="drop")
        remaining = left_after(remaining, idx)
        unresolved = jnp.zeros(B, bool).at[idx].set(unres, mode="drop")
        return zn, vn, remaining, nc, nm, ng, p + 1, unresolved

    small = small_capacity(capacity)

    def cond(s):
        return jnp.any(s[2]) & (s[6] < max_passes)

    def body(s):
        *rest, unres_acc = s
        rest = tuple(rest)
        if small < capacity:
            # a pass costs in proportion to its slots, used or not: the overflow of a full pass (a few members)
            # and small bursts take a quarter-size buffer (issue 16: 0.044-0.046 s against 0.052-0.055 s, medians,
            # benchmarks/peers.py problem on two host devices; a third size gained nothing and compiled longer)
            out = jax.lax.cond(jnp.sum(rest[2]) <= small, lambda r: pass_(r, small), lambda r: pass_(r, capacity),
                               rest)
        else:
            out = pass_(rest, capacity)
        return out[:-1] + (unres_acc | out[-1],)

    init = (z_new, v_new, need, ncross, nmulti, ngraze, jnp.zeros((), jnp.int32), jnp.zeros(B, bool))
    z_new, v_new, left, ncross, nmulti, ngraze, passes, unres = jax.lax.while_loop(cond, body, init)
    code = (code | jnp.where(left, CODE_OVERFLOW, 0) | jnp.where(unres, CODE_UNRESOLVED, 0)
            | jnp.where(finite, 0, CODE_NONFINITE))
    nbuf = nbuf + jnp.sum(need).astype(nbuf.dtype)
    return (z_new, v_new, code, ncross, nmulti, ngraze, nbuf, jnp.maximum(pmax, passes))


def _run(z0, v0, eta, E, xs, max_passes, max_iterations, *, capacity, poincare_mask):
    """The step loop for one share of members (see :mod:`rattlejax._solver.member_devices`); the two scalar
    counters come back with a leading axis of size 1 (one per share)."""
    def step(carry, x):
        carry = advance(carry, eta, E[x["cycle"]], x, max_passes, max_iterations, capacity=capacity)
        return carry, (jnp.stack([carry[0], carry[1]], -1) if poincare_mask is not None else None)

    carry, ys = jax.lax.scan(step, init_carry(z0, v0), xs)
    z, v, code, ncross, nmulti, ngraze, nbuf, pmax = carry
    pc = None if poincare_mask is None else ys[np.asarray(poincare_mask)]
    return jnp.stack([z, v], -1), code, ncross, nmulti, ngraze, nbuf[None], pmax[None], pc


def _runner(n_dev: int, capacity: int, poincare_mask):
    return cached_sharded(("affine", capacity, poincare_mask),
                          lambda: functools.partial(_run, capacity=capacity, poincare_mask=poincare_mask), n_dev,
                          (0, 0, 0, 1, None, None, None),
                          (0, 0, 0, 0, 0, "sum", "max", None if poincare_mask is None else 1))


#: members per device in one call of the step loop (larger batches run in chunks of this size)
MAX_SHARE = 4096

#: largest table set kept by :func:`_grid_tables` (bytes): long horizons are built each call, not held
TABLE_CACHE_BYTES = 64 * 2 ** 20


def coefficients_of(key: tuple) -> dict:
    """:meth:`EngineSetup.key` read back into what the table builders take: ``stiffness`` (a scalar
    :class:`rattlejax.SatoStiffness` or :class:`rattlejax.ConstantStiffness`), the mesh ``period``, ``zeta``,
    ``mean`` (B0), the forcing ``amps``, ``omegas`` and ``phases``, ``gap_damping``, ``cylinders``, ``z1``."""
    (kind, kval), zeta, nu, mean, amps, phases, gap_damping, cylinders, z1 = key
    amps = np.asarray(amps, dtype=np.float64)
    w1 = 0.5 * cylinders * nu / z1
    return dict(stiffness=SatoStiffness(kval) if kind == "sato" else ConstantStiffness(kval), period=2.0 * np.pi / nu,
                zeta=zeta, mean=mean, amps=amps, omegas=w1 * np.arange(1, amps.size + 1),
                phases=np.asarray(phases, np.float64), gap_damping=gap_damping, cylinders=cylinders, z1=z1)


def branch_tables(c: dict, grid, nodes: int, detect_nodes: int):
    """The shared branch maps and crossing-search tables (:func:`affine_tables`) of coefficients ``c``
    (:func:`coefficients_of`) on ``grid``."""
    return affine_tables(grid, c["zeta"], c["mean"], c["amps"], c["omegas"], c["phases"], nodes=nodes,
                         detect_nodes=detect_nodes, gap_damping=c["gap_damping"])


def _build_grid_tables(key: tuple, t_end: float, steps_per_mesh: int, nodes: int, detect_nodes: int):
    c = coefficients_of(key)
    grid = step_grid(c["stiffness"], c["period"], t_end, steps_per_mesh)
    tab = branch_tables(c, grid, nodes, detect_nodes)
    xs = dict(cycle=jnp.asarray(grid.cycle, jnp.int32), h=jnp.asarray(grid.h), maps=jnp.asarray(tab.maps),
              detect=jnp.asarray(tab.detect), rho=jnp.asarray(tab.rho_coarse), nodes=jnp.asarray(tab.nodes),
              local=jnp.asarray(tab.local), rho_fine=jnp.asarray(tab.rho_fine))
    return grid, xs


_cached_grid_tables = functools.lru_cache(maxsize=8)(_build_grid_tables)


def _grid_tables(key: tuple, t_end: float, steps_per_mesh: int, nodes: int, detect_nodes: int):
    """The step grid and the device tables of one shared-coefficient set ``key`` (:meth:`EngineSetup.key`) up to
    ``t_end``: cached (the host build took 15-25 ms of a 150 ms run at N = 1000; a sweep over ``eta`` or pitch
    realisations reuses them) unless they would exceed ``TABLE_CACHE_BYTES``."""
    period = 2.0 * np.pi / key[2]
    steps = (t_end / period + 1.0) * (steps_per_mesh + 4)
    per_step = 8 * 2 * (nodes * 3 * 24 + 6 * (nodes + 1) + 3 * detect_nodes + 18)
    if steps * per_step > TABLE_CACHE_BYTES:
        return _build_grid_tables(key, t_end, steps_per_mesh, nodes, detect_nodes)
    return _cached_grid_tables(key, t_end, steps_per_mesh, nodes, detect_nodes)


#: buffers of at least this many slots get a second, quarter-size buffer for passes that hold few members (below
#: it the second compiled pass costs more compile time than it saves)
SMALL_BUFFER_FROM = 64


def small_capacity(capacity: int) -> int:
    """The buffer of a pass that holds few members: a quarter of ``capacity`` (a multiple of 8) when ``capacity``
    is at least ``SMALL_BUFFER_FROM``, else ``capacity`` itself (one buffer size)."""
    return capacity // 4 // 8 * 8 if capacity >= SMALL_BUFFER_FROM else capacity


def default_capacity(b: int, capacity: int | None = None) -> int:
    """Buffer slots per pass: ``capacity`` (default ``max(16, b // 4)``), at most ``b``, rounded up to 8."""
    if capacity is None:
        capacity = max(16, b // 4)
    return int(min(check_int("capacity", capacity, lower=1), b) + 7) // 8 * 8


def solve_affine(models: GearRattle1DOF, t1: float, *, unit: str = "excitation", steps_per_mesh: int = 48,
                 y0=None, nodes: int = 8, detect_nodes: int = 3, capacity: int | None = None,
                 max_passes: int = 8, max_iterations: int = 32, poincare: bool = False,
                 devices: int | None = None) -> AffineResult:
    """Final states of a batch of Eq. 7 members after ``t1`` from rest (or ``y0``), by exact affine maps.

    Args:
        models: a :class:`rattlejax.GearRattle1DOF` with a leading member axis ``(B, ...)`` on its array leaves
            (e.g. stacked pitch realisations), or a single model. ``eta`` and the pitch deviations may differ
            per member; ``zeta``, ``nu``, stiffness, ``mean_force``, ``amplitudes`` and ``phases`` must be shared.
        t1: end time in ``unit`` (``"excitation"`` or ``"mesh"`` periods, or ``"time"``, model time ``t*``).
        steps_per_mesh: grid steps per mesh period (kinks and cycle starts are added); accuracy does not depend
            on it (every step is exact), speed does (default 48: fastest of 24-64 with 8 nodes in
            ``benchmarks/peers.py``).
        y0: initial states ``(B, 2)`` (default rest).
        nodes: node intervals per step for the crossing search (``M``, default 8: measured faster than 4 and 16
            in ``benchmarks/peers.py``; a resolve iteration costs in proportion to ``M``, a coarser mesh flags
            more intervals); ``detect_nodes``: interior detection nodes of the safe test (``K``); ``M`` must be a
            multiple of ``K + 1``.
        capacity: buffer size for crossing members per pass (default ``max(16, B // 4)``, a multiple of 8);
            ``max_passes``: passes per step before the remaining members are flagged (code 1);
            ``max_iterations``: crossing/grazing iterations per member and step before code 2.
        poincare: also return the states at every mesh-cycle start ``n T_z`` in ``(0, t1]`` (and at ``t1``).
        devices: local devices to split the members across (default: all of them, while each keeps at least 64
            members; see :mod:`rattlejax._solver.member_devices`). On a CPU, one host device per core
            (``XLA_FLAGS=--xla_force_host_platform_device_count=2`` on two cores, set before jax is imported) ran
            the ``benchmarks/peers.py`` problem 2.3x faster than one device. ``buffered`` and the counters are
            summed over the shares (with any padding copies).

    Returns:
        :class:`AffineResult` (final states, result codes, crossing and grazing counters).
    """
    check_choice("unit", unit, ("excitation", "mesh", "time"))
    steps_per_mesh = check_int("steps_per_mesh", steps_per_mesh, lower=2)
    nodes = check_int("nodes", nodes, lower=2)
    detect_nodes = check_int("detect_nodes", detect_nodes, lower=0)
    max_passes = check_int("max_passes", max_passes, lower=1)
    max_iterations = check_int("max_iterations", max_iterations, lower=1)
    st = engine_setup(models)
    b, single, period = st.b, st.single, st.period
    scale = {"time": 1.0, "mesh": period, "excitation": 2.0 * np.pi / st.w1}[unit]
    t_end = finite_float("t1", t1) * scale
    check_positive("t1", t_end)
    grid, xs = _grid_tables(st.key(), float(t_end), steps_per_mesh, nodes, detect_nodes)
    E = st.errors(grid.n_cycles)
    eta_all = st.eta
    if y0 is None:
        y0 = np.zeros((b, 2))
    y0 = np.asarray(y0, dtype=np.float64).reshape((b, 2)) if single else np.asarray(y0, dtype=np.float64)
    if y0.shape != (b, 2):
        raise ValueError(f"y0 has shape {y0.shape}; expected ({b}, 2)")
    n_dev = member_devices(b, devices)
    # batches beyond MAX_SHARE members per device run as equal sequential chunks (the same members per chunk, so
    # one compilation): larger shares outgrow the caches (per member on two host devices: 59 us at N = 10^3 and
    # 58 us at 10^4 in one call; at 10^5, 95 us in one call, 73 us in chunks of 8192 per device, 70-73 us in
    # chunks of 2048-4096)
    n_chunks = max(1, -(-b // (MAX_SHARE * n_dev)))
    width = -(-b // (n_chunks * n_dev)) * n_dev
    b_pad = width * n_chunks
    capacity = default_capacity(width // n_dev, capacity)
    ends = grid.t0 + grid.h
    mask = None
    ptimes = None
    if poincare:
        k = np.round(ends / period)
        on = np.isclose(ends, k * period, rtol=0, atol=1e-9 * period) | (np.arange(ends.size) == ends.size - 1)
        mask, ptimes = tuple(np.flatnonzero(on).tolist()), tuple(ends[on].tolist())
    run, place = _runner(n_dev, capacity, mask)
    cols = [pad_members(y0[:, 0], b_pad), pad_members(y0[:, 1], b_pad), pad_members(eta_all, b_pad),
            pad_members(E, b_pad, axis=1)]
    parts = []
    for c in range(n_chunks):
        sl = slice(c * width, (c + 1) * width)
        args = place((cols[0][sl], cols[1][sl], cols[2][sl], cols[3][:, sl], xs, np.int32(max_passes),
                      np.int32(max_iterations)))
        parts.append(run(*args))
    ys, code, nc, nm, ng = (jnp.concatenate([p[i] for p in parts]) for i in range(5))
    nbuf = sum(p[5].reshape(()) for p in parts)
    pmax = jnp.max(jnp.stack([p[6].reshape(()) for p in parts]))
    pc = None if mask is None else jnp.concatenate([p[7] for p in parts], axis=1)
    if b_pad != b:
        ys, code, nc, nm, ng = ys[:b], code[:b], nc[:b], nm[:b], ng[:b]
        pc = None if pc is None else pc[:, :b]
    nbuf, pmax = nbuf.reshape(()), pmax.reshape(())
    if single:
        ys, code, nc, nm, ng = ys[0], code[0], nc[0], nm[0], ng[0]
        pc = None if pc is None else pc[:, 0]
    return AffineResult(ys, code, nc, nm, ng, nbuf, pmax, pc, ptimes, int(grid.h.size))


__all__ = ["AffineResult", "EngineSetup", "advance", "affine_unsupported", "engine_setup", "resolve_engine",
           "shared_groups", "solve_affine"]
