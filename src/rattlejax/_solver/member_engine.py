"""The per-member affine engine for Eq. 7: every member with its own ``zeta``, ``nu``, forcing, ``eta`` and pitch.

Method (issue 16). Measured in its own mesh cycles every member runs on one common step grid
(:mod:`rattlejax._solver.member_tables`): the steps of one cycle repeat in every cycle, so each member's exact
step maps are a small table over the ``J`` steps of one cycle, built once per run from the member's ``(zeta, nu)``;
its forcing offsets are those tables' forced responses weighted by ``B_l cos``/``sin`` of the harmonic phase at the
cycle start (periodic over the forcing period, ``p`` cycles). All members advance together in one ``lax.scan``:

1. the branch from ``u = z + e_n``; the member's map of that flow applied to the branch coordinate
   ``w = z + c`` (12 flops and a table read);
2. the *safe* test of :mod:`rattlejax._solver.affine_engine` with the member's own detection nodes and
   interpolation bounds: inside its branch by more than the bound at every node, so the map's result is exact;
3. members that are not safe are compacted into a fixed-capacity buffer
   (:func:`rattlejax._solver.compaction.compact`, gather, scatter, more passes while any remain) and the step is
   resolved by :func:`rattlejax._solver.affine_crossing.resolve_step` on the whole buffer, each slot with its own
   tables: every crossing located on the exact local series, double crossings and grazing excursions found and
   counted. The local Taylor series are generated on demand, for the node interval a search iteration looks at, from
   the member's node values and forcing (:func:`_local_series`; the trajectory's series as one recurrence). A
   buffer of 64 slots or more runs the iterations with few slots still active on a quarter buffer
   (:func:`rattlejax._solver.affine_crossing.tail_sizes`).

Every step is exact up to the series' truncation and the root search's tolerance, so ``steps_per_mesh`` trades
speed only: over one excitation period of ``benchmarks/peers_members.py`` (81 crossings per member, 200 members)
the worst relative error against the 1e-12 event-located reference is 7.1e-11 at 6, 8, 12 and 16 steps/mesh alike
(the reference's own level), and with ``nodes`` 4, 6, 8 or 12 alike. Result codes as
:class:`rattlejax.AffineResult` (1 buffer overflow, 2 unresolved, 4 non-finite; a failed member never touches
another: every operation is per member, the buffer skips non-finite members).
"""

from __future__ import annotations

import dataclasses
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .affine_crossing import resolve_step, tail_sizes
from .affine_engine import (CODE_NONFINITE, CODE_OVERFLOW, CODE_UNRESOLVED, AffineResult, branch_coordinates,
                            default_capacity)
from .affine_maps import stiffness_values
from .compaction import compact, left_after
from .member_devices import cached_sharded, member_devices, pad_members
from .member_setup import MemberSetup, member_setup, pad_setup
from .member_tables import CyclePattern, build_tables, cycle_pattern, forcing_taylor, table_inputs
from .._validation import check_choice, check_int, check_positive, finite_float


class MemberArrays(eqx.Module):
    """Device arrays of a run (``J`` steps per cycle, ``p`` cycles of forcing, ``N`` members, ``K`` detection nodes,
    ``M`` node intervals, ``Sq = 1 + 2 L`` forced series):

    ``ab`` ``(J, N, 2, 2, 2 + K)`` (flow, series A/B, [end value, end derivative, detection values]),
    ``pm`` ``(p J, N, 2, 2 + K)`` the forced offset of each step of the forcing period, ``rho_ab`` ``(J, N, 2, 2)``,
    ``rho_p`` ``(p J, N, 2)``; for the buffer: ``nodes_ab`` ``(J, N, 2, 2, M + 1, 2)``, ``nodes_q`` ``(J, N, 2, Sq,
    M + 1, 2)``, ``fine_ab`` ``(J, N, 2, 2)``, ``fine_q`` ``(J, N, 2, Sq)``, ``weights`` ``(p, N, Sq)``; per member
    ``eta``, ``zeta``, ``zeta_gap``, ``period``, ``mean`` ``(N,)``, ``amps``, ``phases`` ``(N, L)``; shared ``s0``,
    ``sigma``, ``k0``, ``k1`` ``(J,)`` and ``omega_cycle`` ``(L,)``."""

    ab: jax.Array
    pm: jax.Array
    rho_ab: jax.Array
    rho_p: jax.Array
    nodes_ab: jax.Array
    nodes_q: jax.Array
    fine_ab: jax.Array
    fine_q: jax.Array
    weights: jax.Array
    eta: jax.Array
    zeta: jax.Array
    zeta_gap: jax.Array
    period: jax.Array
    mean: jax.Array
    amps: jax.Array
    phases: jax.Array
    s0: jax.Array
    sigma: jax.Array
    k0: jax.Array
    k1: jax.Array
    omega_cycle: jax.Array
    degree: int = eqx.field(static=True)

    def member_axes(self) -> "MemberArrays":
        """The member axis ``N`` of every leaf (None: shared), for splitting a run across devices."""
        step = ("ab", "pm", "rho_ab", "rho_p", "nodes_ab", "nodes_q", "fine_ab", "fine_q", "weights")
        member = ("eta", "zeta", "zeta_gap", "period", "mean", "amps", "phases")
        return dataclasses.replace(self, **{n: 1 for n in step}, **{n: 0 for n in member},
                                   **{n: None for n in ("s0", "sigma", "k0", "k1", "omega_cycle")})


def member_arrays(st: MemberSetup, pattern: CyclePattern, *, nodes: int = 8, detect_nodes: int = 3,
                  n_dev: int = 1) -> MemberArrays:
    """Build the per-member tables of ``st`` on ``pattern`` and combine the forced responses per cycle. With ``n_dev
    > 1`` each device builds the tables of its share of the members (``st.b`` divisible by ``n_dev``), and the
    tables stay on the mesh, split as :func:`_sharded_members` takes them."""
    zgap = st.zeta if st.gap_damping else np.zeros_like(st.zeta)
    arrays, statics = table_inputs(pattern, st.zeta, zgap, st.nu, st.omega_cycle, nodes=nodes,
                                   detect_nodes=detect_nodes)
    args = arrays + (np.asarray(st.weights(), dtype=np.float64),)
    run, place = cached_sharded(("member_tables", tuple(sorted(statics.items())), tuple(a.shape for a in args)),
                                lambda: functools.partial(_step_tables, **statics), n_dev,
                                (0, 0, 0, None, None, None, None, None, 1), (1,) * 8, keep_sharded=True)
    tables = run(*place(args))
    f64 = lambda a: jnp.asarray(a, dtype=jnp.float64)  # noqa: E731
    return MemberArrays(*tables, f64(args[-1]), f64(st.eta), f64(st.zeta), f64(zgap), f64(st.period), f64(st.mean),
                        f64(st.amps), f64(st.phases), f64(pattern.s0), f64(pattern.sigma), f64(pattern.k0),
                        f64(pattern.k1), f64(st.omega_cycle), int(statics["degree"]))


def _step_tables(zeta, zgap, period, s0, sigma, k0, k1, omega_cycle, W, *, nodes, detect_nodes, degree):
    """The step tables of :class:`MemberArrays` (its first eight leaves, member axis 1) for members ``(N,)``: the
    series of :func:`rattlejax._solver.member_tables.build_tables`, and the forced offsets combined per cycle of the
    forcing period by the weights ``W`` ``(p, N, Sq)``."""
    M, K = nodes, detect_nodes
    nv, rho_coarse, rho_fine = build_tables(zeta, zgap, period, s0, sigma, k0, k1, omega_cycle, nodes=M,
                                            detect_nodes=K, degree=degree)
    stride = M // (K + 1)
    main = jnp.concatenate([nv[..., M, :], nv[..., stride:M:stride, 0]], -1)  # (J, N, 2, S, 2 + K)
    ab, q = main[:, :, :, :2], main[:, :, :, 2:]
    N = ab.shape[1]
    pm = jnp.einsum("pns,jnfsx->pjnfx", W, q).reshape((-1, N, 2, 2 + K))
    rho_p = jnp.einsum("pns,jnfs->pjnf", jnp.abs(W), rho_coarse[..., 2:]).reshape((-1, N, 2))
    return (ab, pm, rho_coarse[..., :2], rho_p, nv[:, :, :, :2], nv[:, :, :, 2:], rho_fine[..., :2],
            rho_fine[..., 2:])


#: the leading entries of ``_buffer_tables``' ``series`` that have a slot axis (the rest are the step's shared ones)
PER_SLOT_SERIES = 6


def _buffer_tables(arr: MemberArrays, idx, j, cyc):
    """``resolve_step``'s tables for the members ``idx`` ``(C,)`` at step ``j`` of a cycle with forcing residue
    ``cyc``: ``nodes`` ``(C, 2, 6, M + 1)``, ``rho_fine`` ``(C, 2, 3)``, ``h`` ``(C,)``, and ``series``, what
    :func:`_local_series` needs to generate a node interval's Taylor series on demand (per slot)."""
    J, N = arr.nodes_ab.shape[:2]
    # one gather per table at the flat (step, member) index: indexing the step first copied its whole slab
    row = j * N + jnp.minimum(idx, N - 1)
    take = lambda a: jnp.take(a.reshape((J * N,) + a.shape[2:]), row, axis=0)  # noqa: E731
    takem = lambda a: jnp.take(a, idx, axis=0, mode="clip")  # noqa: E731
    nab = take(arr.nodes_ab)  # (C, 2, 2, M+1, 2)
    nq = take(arr.nodes_q)  # (C, 2, Sq, M+1, 2)
    w = takem(arr.weights[cyc])  # (C, Sq)
    npf = jnp.einsum("cs,cfsmx->cfmx", w, nq)  # (C, 2, M+1, 2)
    allv = jnp.concatenate([nab, npf[:, :, None]], 2)  # (C, 2, 3, M+1, 2): A, B, P
    M = allv.shape[3] - 1
    nodes = jnp.moveaxis(allv, -1, 3).reshape((allv.shape[0], 2, 6, M + 1))  # A, A_t, B, B_t, P, P_t
    fine = jnp.concatenate([take(arr.fine_ab), jnp.einsum("cs,cfs->cf", jnp.abs(w), take(arr.fine_q))[..., None]], -1)
    T = takem(arr.period)
    h = arr.sigma[j] * T
    psi = arr.omega_cycle[None, :] * cyc + takem(arr.phases)  # (C, L): harmonic phases at the cycle start
    # per slot (C,) or (C, L), and the step's shared scalars and (L,) frequencies
    series = (takem(arr.zeta), takem(arr.zeta_gap), T, takem(arr.mean), takem(arr.amps), psi,
              arr.k0[j], arr.k1[j], arr.s0[j], arr.sigma[j], arr.omega_cycle)
    return nodes, series, fine, h


def _local_series(nodes, series, M: int, D: int):
    """``local(f, q)`` for buffer slots: the Taylor series ``(C, 3, D + 1)`` (``A``, ``B``, ``P`` in the node
    interval's local variable) of flows ``f`` on node intervals ``q`` ``(C,)``, from the node values ``nodes`` ``(C,
    2, 6, M + 1)`` and the members' coefficients ``series`` (the recurrence of
    :func:`rattlejax._solver.member_tables.build_tables`, unrolled; the forcing's coefficients from
    :func:`rattlejax._solver.member_tables.forcing_taylor`).

    Generated for the interval a search iteration looks at, not tabled: a table holds ``2 M`` intervals' series
    per slot and pass, of which a search reads one or two. ``weights = (yw, yv)``: the trajectory's series ``yw A
    + yv B + P`` ``(C, D + 1)`` (one recurrence); ``at = phi`` ``(C,)``: the three series' values and
    ``phi``-derivatives at ``phi``, ``(C, 3)`` each, without the coefficients."""
    zeta, zgap, T, mean, amps, psi, k0, k1, s0, sigma, om_cycle = series

    flat = jnp.moveaxis(nodes, 2, 1).reshape((nodes.shape[0], 6, 2 * (M + 1)))  # (C, 6, flow-major node)

    def local(f, q, weights=None, at=None):
        col = jnp.take_along_axis(flat, (f * (M + 1) + q)[:, None, None], axis=2)[..., 0]  # (C, 6)
        v0, d0 = col[:, 0::2], col[:, 1::2]  # (C, 3)
        forced = jnp.array([0.0, 0.0, 1.0])
        if weights is not None:
            # the series are linear in their start values and the forcing, with one recurrence per flow: their
            # combination yw A + yv B + P is one chain, a third of the work
            yw, yv = weights
            v0 = (yw * v0[:, 0] + yv * v0[:, 1] + v0[:, 2])[:, None]
            d0 = (yw * d0[:, 0] + yv * d0[:, 1] + d0[:, 2])[:, None]
            forced = jnp.ones(1)
        contact = f == 0
        hl = sigma * T / M
        frac = q.astype(sigma.dtype) / M * sigma  # (jax divides int32 by an int in float32: 6e-8 off at M = 6)
        zf = jnp.where(contact, zeta, zgap)
        k0n = jnp.where(contact, k0 + k1 * frac, 0.0)
        k1t = jnp.where(contact, k1 / T, 0.0)
        om = om_cycle / T[:, None]
        alpha = psi + om * ((s0 + frac) * T)[:, None]  # (C, L)
        # the forcing's Taylor coefficients summed over the harmonics, plus B0: (D - 1, C), the orders the
        # recurrence reads
        fl = forcing_taylor(amps, alpha, om, hl[:, None], D - 2).sum(-2).T
        fl = fl.at[0].add(mean)
        H = hl[:, None]
        z2, k0c, k1c = 2.0 * zf[:, None], k0n[:, None], k1t[:, None]

        def coefficient(n, cm1, cn, cn1):  # c_{n+2} from c_{n-1}, c_n, c_{n+1} (the tables' recurrence)
            return (-z2 * H * (n + 1) * cn1 - H * H * k0c * cn - H**3 * k1c * cm1
                    + H * H * fl[n][:, None] * forced) / ((n + 2) * (n + 1))

        c1 = H * d0
        if at is not None:
            # only the values and phi-derivatives at phi = at: summed in a loop as the coefficients come (no
            # coefficient array, whose unrolled chain XLA split into several kernels that each recompute it)
            x1 = at[:, None]

            def order(n, carry):
                cm1, cn, cn1, pw, val, der = carry  # c_{n-1}, c_n, c_{n+1}, phi^n
                c2 = coefficient(n, cm1, cn, cn1)
                return cn, cn1, c2, pw * x1, val + c2 * pw * x1 * x1, der + (n + 2) * c2 * pw * x1

            init = (jnp.zeros_like(v0), v0, c1, jnp.ones_like(x1), v0 + c1 * x1, c1 + jnp.zeros_like(v0))
            # unrolled by four: rolled, each order was a loop iteration of six small kernels, which on a buffer of
            # a hundred slots cost more than their arithmetic (a quarter of the crossing passes' time)
            out = jax.lax.fori_loop(0, D - 1, order, init, unroll=4)
            return out[4], out[5]
        c = [jnp.zeros_like(v0), v0, c1]  # c_{-1} = 0, c_0, c_1
        for n in range(D - 1):
            c.append(coefficient(n, c[-3], c[-2], c[-1]))
        out = jnp.stack(c[1:], -1)  # (C, 3, D + 1)
        return out[:, 0] if weights is not None else out

    return local


def init_carry(z0, v0):
    """Per-run carry ``(z, v, code, crossings, multi, grazing, buffered, passes_max)``."""
    zi = jnp.zeros(z0.shape, jnp.int32)
    return (z0, v0, zi, zi, zi, zi, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def advance_members(carry, arr: MemberArrays, e, j, r, cyc, max_passes, max_iterations, *, capacity: int):
    """One grid step (step ``j`` of a cycle; ``r = (n mod p) J + j``; ``cyc = n mod p``) for all members."""
    z, v, code, ncross, nmulti, ngraze, nbuf, pmax = carry
    B = z.shape[0]
    eta = arr.eta
    drive, back, gap, c, w = branch_coordinates(z, v, e, eta)
    ab = jax.lax.dynamic_index_in_dim(arr.ab, j, keepdims=False)  # (N, 2, 2, 2+K)
    pm = jax.lax.dynamic_index_in_dim(arr.pm, r, keepdims=False)  # (N, 2, 2+K)
    rab = jax.lax.dynamic_index_in_dim(arr.rho_ab, j, keepdims=False)  # (N, 2, 2)
    rp = jax.lax.dynamic_index_in_dim(arr.rho_p, r, keepdims=False)  # (N, 2)
    out_k = ab[:, 0, 0] * w[:, None] + ab[:, 0, 1] * v[:, None] + pm[:, 0]
    out_g = ab[:, 1, 0] * w[:, None] + ab[:, 1, 1] * v[:, None] + pm[:, 1]
    out = jnp.where(gap[:, None], out_g, out_k)  # (N, 2 + K)
    w1, v1, nodes = out[:, 0], out[:, 1], out[:, 2:]
    lo = jnp.minimum(jnp.minimum(jnp.min(nodes, axis=1), w1), w)
    hi = jnp.maximum(jnp.maximum(jnp.max(nodes, axis=1), w1), w)
    rho = jnp.where(gap, rab[:, 1, 0] * jnp.abs(w) + rab[:, 1, 1] * jnp.abs(v) + rp[:, 1],
                    rab[:, 0, 0] * jnp.abs(w) + rab[:, 0, 1] * jnp.abs(v) + rp[:, 0])
    safe = jnp.where(drive, lo - rho > 0, jnp.where(back, hi + rho < 0, (hi + rho < 0) & (lo - rho > -eta)))
    finite = jnp.isfinite(z) & jnp.isfinite(v)
    need = ~safe & finite
    z_new, v_new = w1 - c, v1

    def body(s):
        zn, vn, remaining, nc, nm, ng, p, unres_acc = s
        idx = compact(remaining, capacity)
        slot = idx < B
        takef = lambda a, fill: jnp.take(a, idx, mode="fill", fill_value=fill)  # noqa: E731
        nodes_b, series_b, fine_b, h_b = _buffer_tables(arr, idx, j, cyc)
        # one search for the whole buffer, each slot with its own tables (vmapped per slot, the search's
        # conditional branches would run for every slot)
        per_slot, shared = series_b[:PER_SLOT_SERIES], series_b[PER_SLOT_SERIES:]
        M = nodes_b.shape[-1] - 1
        local = (lambda nodes, per: _local_series(nodes, per + shared, M, arr.degree), per_slot)
        zb, vb, cb, gb, unres = resolve_step(takef(z, 0.0), takef(v, 0.0), takef(e, 0.0), takef(eta, 1.0), nodes_b,
                                             local, fine_b, h_b, slot, max_iterations=max_iterations,
                                             sizes=tail_sizes(capacity))
        put = lambda a, val: a.at[idx].set(val, mode="drop")  # noqa: E731
        zn, vn = put(zn, zb), put(vn, vb)
        nc = nc.at[idx].add(cb, mode="drop")
        nm = nm.at[idx].add((cb >= 2).astype(nm.dtype), mode="drop")
        ng = ng.at[idx].add(gb, mode="drop")
        remaining = left_after(remaining, idx)
        unres_acc = unres_acc | jnp.zeros(B, bool).at[idx].set(unres, mode="drop")
        return zn, vn, remaining, nc, nm, ng, p + 1, unres_acc

    init = (z_new, v_new, need, ncross, nmulti, ngraze, jnp.zeros((), jnp.int32), jnp.zeros(B, bool))
    z_new, v_new, left, ncross, nmulti, ngraze, passes, unres = jax.lax.while_loop(
        lambda s: jnp.any(s[2]) & (s[6] < max_passes), body, init)
    code = (code | jnp.where(left, CODE_OVERFLOW, 0) | jnp.where(unres, CODE_UNRESOLVED, 0)
            | jnp.where(finite, 0, CODE_NONFINITE))
    nbuf = nbuf + jnp.sum(need).astype(nbuf.dtype)
    return (z_new, v_new, code, ncross, nmulti, ngraze, nbuf, jnp.maximum(pmax, passes))


def _stream_members(z0, v0, arr: MemberArrays, pinion, wheel, observer, obs0, sample, k_end, max_passes,
                    max_iterations, first, n_steps, *, steps: int, p: int, spc: int, capacity: int):
    """Run ``n_steps`` grid steps from the start of cycle ``first``, calling ``observer`` after every step as
    :func:`rattlejax._solver.affine_stream.stream_affine` does (``observer`` may be None)."""
    z1, z2 = pinion.shape[1], wheel.shape[1]

    def error(n):
        return (jax.lax.dynamic_index_in_dim(pinion, n % z1, axis=1, keepdims=False)
                - jax.lax.dynamic_index_in_dim(wheel, n % z2, axis=1, keepdims=False))

    def step(carry, g):
        eng, obs = carry
        n = first + g // steps
        s = g % steps
        cyc = n % p
        e = error(n)
        eng = advance_members(eng, arr, e, s, cyc * steps + s, cyc, max_passes, max_iterations, capacity=capacity)
        if observer is not None:
            js = sample[s]
            e_end = jnp.where(js == spc, error(n + 1), e)  # the end of the cycle is the next cycle's start
            obs = observer(obs, eng[0], eng[1], e_end, k_end[s], n * spc + js, js > 0)
        return (eng, obs), None

    # the horizon is traced (a loop of dynamic length): a run of another length does not recompile
    eng, obs = jax.lax.fori_loop(0, n_steps, lambda g, carry: step(carry, g)[0], (init_carry(z0, v0), obs0))
    return eng[:6] + (eng[6][None], eng[7][None]), obs


stream_members = eqx.filter_jit(_stream_members)


def _sharded_members(n_dev, arr, observer, obs0, statics):
    """``_stream_members`` over ``n_dev`` device shares (cached per structure and static sizes)."""
    obs_axes, acc_axes = observer.member_axes(obs0) if observer is not None else (None, None)
    arr_axes = arr.member_axes()
    key = (jax.tree_util.tree_structure(arr), jax.tree_util.tree_structure(observer),
           jax.tree_util.tree_structure(obs0), str(jax.tree_util.tree_leaves(acc_axes, is_leaf=lambda x: x is None)),
           str(jax.tree_util.tree_leaves(obs_axes, is_leaf=lambda x: x is None)), statics)
    return cached_sharded(("members",) + key, lambda: functools.partial(_stream_members, **dict(statics)), n_dev,
                          (0, 0, arr_axes, 0, 0, obs_axes, acc_axes, None, None, None, None, None, None),
                          ((0, 0, 0, 0, 0, 0, "sum", "max"), acc_axes))


def run_members(st: MemberSetup, y0, n_cycles, *, steps_per_mesh: int = 16, samples_per_cycle: int = 0,
                observer=None, obs0=None, first_cycle: int = 0, end_fraction: float = 0.0, nodes: int = 8,
                detect_nodes: int = 3, capacity: int | None = None, max_passes: int = 8, max_iterations: int = 32,
                devices: int | None = None):
    """Run ``st``'s members from the start of cycle ``first_cycle`` over ``n_cycles`` whole mesh cycles (each
    member's own) and then ``end_fraction`` of one more; ``observer`` as in ``stream_members`` (its sample index
    counts ``samples_per_cycle`` samples per cycle, which are step ends). The step loop is split across
    ``devices`` local devices (:mod:`rattlejax._solver.member_devices`; default all, at least 64 members each;
    without an observer a batch that does not divide is padded by copies of its last member, which are not
    returned but are counted in ``buffered``; an observer must name its member axes, ``member_axes``, and its
    batch must divide). Returns ``(carry, obs)``."""
    spc = int(samples_per_cycle)
    extra = list(np.arange(1, spc) / spc) if spc else []
    if end_fraction > 0:
        extra.append(float(end_fraction))
    pattern = cycle_pattern(st.stiffness, steps_per_mesh, extra)
    J = pattern.steps
    ends = pattern.ends
    sample = np.zeros(J, np.int64)
    if spc:
        jj = np.rint(ends * spc)
        sample = np.where(np.abs(ends * spc - jj) < 1e-9, jj, 0).astype(np.int64)
    k_end = stiffness_values(st.stiffness, ends - 1e-12, 1.0)
    n_steps = int(n_cycles) * J
    if end_fraction > 0:
        n_steps += int(np.sum(ends <= end_fraction + 1e-12))
    b = st.b
    y0 = np.asarray(y0, dtype=np.float64)
    if observer is None:
        # a batch that does not split into equal shares is padded by copies of its last member (sliced off below)
        n_dev = member_devices(b, devices)
        b_pad = -(-b // n_dev) * n_dev
        if b_pad != b:
            st, y0 = pad_setup(st, b_pad), pad_members(y0, b_pad)
    else:
        # an observer's accumulators come in the batch's width: one that does not split runs on one device
        n_dev = member_devices(b, devices, equal_shares=True) if hasattr(observer, "member_axes") else 1
    arr = member_arrays(st, pattern, nodes=nodes, detect_nodes=detect_nodes, n_dev=n_dev)
    pin = np.zeros((st.b, 1)) if st.pinion is None else st.pinion
    whe = np.zeros((st.b, 1)) if st.wheel is None else st.wheel
    statics = (("steps", J), ("p", st.p), ("spc", max(spc, 1)),
               ("capacity", default_capacity(st.b // n_dev, capacity)))
    args = (y0[:, 0], y0[:, 1], arr, np.asarray(pin), np.asarray(whe), observer, obs0, np.asarray(sample, np.int32),
            np.asarray(k_end), np.int32(max_passes), np.int32(max_iterations), np.int32(first_cycle),
            np.int32(n_steps))
    if n_dev == 1:
        eng, obs = stream_members(*(jnp.asarray(a) if isinstance(a, (np.ndarray, np.generic)) else a for a in args),
                                  **dict(statics))
    else:
        run, place = _sharded_members(n_dev, arr, observer, obs0, statics)
        eng, obs = run(*place(args))
    return tuple(a[:b] for a in eng[:6]) + (eng[6].reshape(()), eng[7].reshape(())), obs


def solve_affine_members(models, t1: float, *, unit: str = "excitation", steps_per_mesh: int = 16, y0=None,
                         nodes: int = 8, detect_nodes: int = 3, capacity: int | None = None, max_passes: int = 8,
                         max_iterations: int = 32, devices: int | None = None) -> AffineResult:
    """Final states of a batch of Eq. 7 members after ``t1`` from rest (or ``y0``), each with its own coefficients.

    Args:
        models: a :class:`rattlejax.GearRattle1DOF` with a leading member axis ``(B, ...)`` (e.g.
            :func:`rattlejax.stack_models`), or a single model. ``zeta``, ``nu``, ``eta``, ``mean_force``,
            ``amplitudes``, ``phases``, the pitch deviations and ``y0`` may differ per member; the stiffness (contact
            ratio), ``z1``, ``cylinders`` and ``damping_mode`` are shared. Same scope otherwise as
            :func:`rattlejax.solve_affine` (exact backlash and pitch jumps, piecewise-linear stiffness).
        t1: end time in ``unit``: ``"excitation"`` or ``"mesh"`` periods, each member's own (so every member ends
            at the same point of its own cycle); ``"time"`` (model time ``t*``) only when all members share ``nu``.
        steps_per_mesh: grid steps per mesh period (Eq. 8 kinks added); speed only, every step is exact (to the
            reference's 7e-11 from 6 to 16 steps/mesh, module docstring).
        nodes (``M``), detect_nodes (``K``): node intervals per step for the crossing search and interior nodes of
            the safe test (``M`` a multiple of ``K + 1``); capacity, max_passes, max_iterations: the crossing
            buffer as in :func:`rattlejax.solve_affine`; devices: local devices the step loop is split across
            (as :func:`rattlejax.solve_affine`; each device builds the tables of its own share).

    Returns:
        :class:`rattlejax.AffineResult` (``ys`` ``(B, 2)``, per-member ``code``, ``crossings``,
        ``multi_crossing_steps``, ``grazing``; ``poincare`` None).
    """
    check_choice("unit", unit, ("excitation", "mesh", "time"))
    steps_per_mesh = check_int("steps_per_mesh", steps_per_mesh, lower=2)
    nodes = check_int("nodes", nodes, lower=2)
    detect_nodes = check_int("detect_nodes", detect_nodes, lower=0)
    max_passes = check_int("max_passes", max_passes, lower=1)
    max_iterations = check_int("max_iterations", max_iterations, lower=1)
    if nodes % (detect_nodes + 1):
        raise ValueError(f"nodes = {nodes} must be a multiple of detect_nodes + 1 = {detect_nodes + 1}")
    st = member_setup(models)
    t1 = finite_float("t1", t1)
    check_positive("t1", t1)
    if unit == "time":
        if not np.all(st.nu == st.nu[0]):
            raise ValueError(f"unit = 'time' needs one nu for all members (got nu from {st.nu.min()} to "
                             f"{st.nu.max()}): use unit = 'mesh' or 'excitation' (each member's own periods)")
        cycles = t1 / float(st.period[0])
    else:
        cycles = t1 * (2.0 * st.z1 / st.cylinders if unit == "excitation" else 1.0)
    whole = int(np.floor(cycles + 1e-12))
    frac = cycles - whole
    if frac < 1e-12:
        frac = 0.0
    b, single = st.b, st.single
    y0 = np.zeros((b, 2)) if y0 is None else np.asarray(y0, dtype=np.float64).reshape((b, 2))
    eng, _ = run_members(st, y0, whole, steps_per_mesh=steps_per_mesh, end_fraction=frac, nodes=nodes,
                         detect_nodes=detect_nodes, capacity=capacity, max_passes=max_passes,
                         max_iterations=max_iterations, devices=devices)
    z, v, code, nc, nm, ng, nbuf, pmax = eng
    ys = jnp.stack([z, v], -1)
    if single:
        ys, code, nc, nm, ng = ys[0], code[0], nc[0], nm[0], ng[0]
    steps = whole * cycle_pattern(st.stiffness, steps_per_mesh, [frac] if frac else []).steps
    return AffineResult(ys, code, nc, nm, ng, nbuf, pmax, None, None, int(steps))


__all__ = ["MemberArrays", "advance_members", "member_arrays", "run_members", "solve_affine_members",
           "stream_members"]
