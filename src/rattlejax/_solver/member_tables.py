"""Per-member exact step maps of Eq. 7 on a common mesh-cycle grid: each member with its own ``zeta`` and ``nu``.

Why one grid serves every member: measured in its own mesh cycles (``s = t / T_z``, ``T_z = 2 pi / nu``) every
member with the same contact ratio (Eq. 8 kinks at the same phases) and tooth count has its kinks and cycle starts
at the same ``s``, and its forcing harmonics at the same frequencies ``l Omega`` per cycle (``Omega = pi N_e / z1``,
:attr:`rattlejax.GearRattle1DOF.excitation_period`). So one cycle's steps (fractions ``s0_j``, lengths
``sigma_j``) are the same for all members and all cycles; a member's step ``j`` spans ``sigma_j T_z`` of its own
time ``t*``.

Inside a step, in a fixed backlash flow (contact: ``w'' + 2 zeta w' + k(t) w = f``; gap: ``w'' + 2 zeta_g w' =
f``, ``zeta_g = zeta`` or 0 for ``damping_mode = "contact"``), the trajectory is

    w(theta) = A(theta) w0 + B(theta) w0' + Q_0(theta) B0 + sum_l B_l [cos(psi_ln) Q_sl(theta) + sin(psi_ln) Q_cl(theta)]

where ``A``, ``B`` are the fundamental solutions, ``Q_0`` the zero-state response to a unit load and ``Q_sl``,
``Q_cl`` those to ``sin(w_l tau)``, ``cos(w_l tau)`` (``tau`` the time since the cycle start, ``w_l = l Omega / T_z``)
and ``psi_ln = l Omega n + phi_l`` the phase of harmonic ``l`` at the start of cycle ``n``. The series ``A, B, Q``
depend on the member only through ``(zeta, nu)`` and on the step only through its position ``j`` in the cycle:
they are a per-member table of ``J`` steps, built once per run. The cycle dependence is the weights
``B_l cos(psi_ln)``, ``B_l sin(psi_ln)`` (periodic in ``n`` with the forcing period ``p`` in cycles).

Built in JAX (vectorised over steps, members and both flows): each step is cut into ``M`` node intervals; on each
the series are Taylor polynomials in the local variable, from the recurrence of the linear ODE (the method of
:mod:`rattlejax._solver.affine_maps`, per member), chained interval by interval; the degree ``D`` makes the
truncation < 1e-18 relative. The recurrence runs as a loop over the order that makes the forcing's coefficients as
it goes and sums each series' node value, derivative and error bound on the way: no coefficient array is stored
(storing it, with the forcing's broadcast to every series, took 1.5x the time at N = 1000). Also the
interpolation bounds: how far each series can depart from its piecewise-linear interpolant through the ``M``
nodes (``rho_fine``) and through the ``K`` detection nodes (``rho_coarse``). They are bounds, not samples: on a
node interval ``w(phi) - [(1 - phi) w(0) + phi w(1)] = sum_{n >= 2} c_n (phi^n - phi)``, so ``sum_n |c_n| mu_n``
with ``mu_n = max (phi - phi^n) = (n - 1) n^(-n / (n - 1))`` bounds it (exact for a parabola); a coarse interval's
bound adds the largest of its node intervals' bounds to the largest departure of its nodes from the coarse line
(the difference of the two interpolants is linear between nodes). Summing ``|c_n| mu_n`` costs one array per
order where six samples per interval cost six, and the build took 0.55-0.6x the time (N = 1000, 16 steps/mesh).

Shapes (``J`` steps per cycle, ``N`` members, flow 0 = contact, 1 = gap, ``S = 3 + 2 L`` series
``A, B, Q_0, Q_s1, Q_c1, ...``): ``nodes`` ``(J, N, 2, S, M + 1, 2)`` (value, ``t*``-derivative at ``theta = m /
M``), ``rho_coarse``, ``rho_fine`` ``(J, N, 2, S)``.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from .affine_maps import grid_from_points, interpolation_weights, kink_phases, taylor_degree


@dataclasses.dataclass(frozen=True)
class CyclePattern:
    """One mesh cycle's steps in cycle units: ``s0``, ``sigma`` ``(J,)`` (start, length), ``k0``, ``k1`` ``(J,)`` (the
    stiffness ``k0 + k1 (s - s0)``, per cycle unit), ``ends`` ``(J,)`` the step-end fractions."""

    s0: np.ndarray
    sigma: np.ndarray
    k0: np.ndarray
    k1: np.ndarray

    @property
    def steps(self) -> int:
        return int(self.s0.size)

    @property
    def ends(self) -> np.ndarray:
        return self.s0 + self.sigma


def cycle_pattern(stiffness, steps_per_mesh: int, extra=()) -> CyclePattern:
    """The steps of one cycle: ``steps_per_mesh`` equal steps, cut at every Eq. 8 kink and at the fractions ``extra``
    (in ``(0, 1)``); a kink within 1e-12 of another cut is that cut (no sliver steps)."""
    cuts = np.concatenate([np.arange(steps_per_mesh + 1) / steps_per_mesh, kink_phases(stiffness),
                           np.asarray(extra, dtype=np.float64)])
    cuts = np.unique(cuts[(cuts >= 0) & (cuts <= 1)])
    keep = np.concatenate([[True], np.diff(cuts) > 1e-12])
    cuts = cuts[keep]
    cuts[-1] = 1.0
    g = grid_from_points(stiffness, 1.0, cuts)
    return CyclePattern(g.t0, g.h, g.k0, g.k1)


def series_degree(pattern: CyclePattern, zeta, nu, omega_cycle, nodes: int) -> int:
    """Taylor degree for the node intervals of every member (the fastest rate over members and steps)."""
    period = 2.0 * np.pi / np.asarray(nu, dtype=np.float64)
    kmax = float(np.max(np.abs(pattern.k0) + np.abs(pattern.k1) * pattern.sigma))
    wmax = float(np.max(np.abs(omega_cycle), initial=0.0)) / float(np.min(period))
    rate = math.sqrt(kmax) + 2.0 * float(np.max(zeta)) + wmax
    return taylor_degree(rate, float(np.max(pattern.sigma)) * float(np.max(period)) / nodes)


def forcing_taylor(amp, alpha, om, H, degree):
    """Taylor coefficients in ``phi`` of ``amp sin(alpha + om H phi)``: ``amp (om H)^n / n! sin(alpha + n pi / 2)``;
    broadcasting arrays, the coefficient index last. One ``sin`` and one ``cos`` per entry (``sin(alpha + n pi /
    2)`` cycles through ``s, c, -s, -c``)."""
    fact = np.array([math.factorial(int(i)) for i in range(degree + 1)], dtype=np.float64)
    x = om * H
    s, c = amp * jnp.sin(alpha), amp * jnp.cos(alpha)
    # the powers stacked first and the signs as constant vectors: written as one product per order, XLA:CPU
    # fused sin and cos into every order's kernel (16 of each per entry, most of a crossing search's time)
    pw = [jnp.ones_like(x)]
    for _ in range(degree):
        pw.append(pw[-1] * x)
    scaled = jnp.stack(pw, -1) / fact
    n = np.arange(degree + 1) % 4
    sel_s = np.where(n == 0, 1.0, np.where(n == 2, -1.0, 0.0))
    sel_c = np.where(n == 1, 1.0, np.where(n == 3, -1.0, 0.0))
    return (s[..., None] * sel_s + c[..., None] * sel_c) * scaled


#: members per block of the table build: the recurrence's dozen arrays of a block stay in cache (all members at
#: once streamed them through memory at every order: 1000 members took 1.5x the time)
TABLE_BLOCK = 32


@functools.partial(jax.jit, static_argnames=("nodes", "detect_nodes", "degree"))
def build_tables(zeta, zgap, period, s0, sigma, k0, k1, omega_cycle, *, nodes: int, detect_nodes: int, degree: int):
    """The tables ``(nodes, rho_coarse, rho_fine)`` (shapes in the module docstring) from :func:`table_inputs`,
    built in blocks of :data:`TABLE_BLOCK` members (a ``lax.map``; the last block padded with copies of the last
    member)."""
    N = zeta.shape[0]
    block = TABLE_BLOCK
    if N <= block:
        return _build_block(zeta, zgap, period, s0, sigma, k0, k1, omega_cycle, nodes=nodes,
                            detect_nodes=detect_nodes, degree=degree)
    nb = -(-N // block)
    pad = nb * block - N
    per = [jnp.concatenate([a, jnp.broadcast_to(a[-1:], (pad,))]).reshape((nb, block)) for a in (zeta, zgap, period)]

    def one(args):
        return _build_block(*args, s0, sigma, k0, k1, omega_cycle, nodes=nodes, detect_nodes=detect_nodes,
                            degree=degree)

    outs = jax.lax.map(one, tuple(per))
    # (nb, J, block, ...) -> (J, nb * block, ...), the padding sliced off
    return tuple(jnp.moveaxis(o, 0, 1).reshape((o.shape[1], nb * block) + o.shape[3:])[:, :N] for o in outs)


def _build_block(zeta, zgap, period, s0, sigma, k0, k1, omega_cycle, *, nodes: int, detect_nodes: int, degree: int):
    """:func:`build_tables` for one block of members."""
    M, K, D = nodes, detect_nodes, degree
    vs, ds, bs = _node_series(zeta, zgap, period, s0, sigma, k0, k1, omega_cycle, M=M, D=D)
    bm = jnp.moveaxis(bs, 0, -1)  # (J, N, 2, S, M): each node interval's bound on |w - its linear interpolant|
    nv = jnp.moveaxis(vs, 0, -1)  # (J, N, 2, S, M+1)
    nd = jnp.moveaxis(ds, 0, -1)
    # (1 + 1e-9) and 1e-15 for the rounding of the sums, which the bound does not cover
    rho_fine = jnp.max(bm, axis=-1) * (1 + 1e-9) + 1e-15
    stride = M // (K + 1)
    # the coarse line through every stride-th node: the node intervals grouped by coarse interval
    psi = np.arange(stride + 1) / stride
    g = nv[..., :M].reshape(nv.shape[:-1] + (K + 1, stride))
    ends = nv[..., stride::stride]  # (..., K+1)
    grid = jnp.concatenate([g, ends[..., None]], -1)  # (..., K+1, stride+1) node values of each coarse interval
    lin = (1 - psi) * grid[..., :1] + psi * grid[..., -1:]
    dev = jnp.max(jnp.abs(grid - lin), -1) + jnp.max(bm.reshape(bm.shape[:-1] + (K + 1, stride)), -1)
    rho_coarse = jnp.max(dev, -1) * (1 + 1e-9) + 1e-15
    return jnp.stack([nv, nd], -1), rho_coarse, rho_fine


def _node_series(zeta, zgap, period, s0, sigma, k0, k1, omega_cycle, *, M: int, D: int):
    """Each series' value and ``t*``-derivative at the ``M + 1`` nodes, ``(M + 1, J, N, 2, S)`` (the start values
    the identity: ``A = 1``, ``B' = 1``), and each node interval's chord bound ``(M, J, N, 2, S)``: the Taylor
    recurrence chained over the ``M`` node intervals.

    Computed with the member axis minor, ``(J, 2, S, N)``: with ``S = 7`` series minor, XLA:CPU's vectors of eight
    straddled the series and the flows' broadcasts (the build took 1.8x the time)."""
    L = omega_cycle.shape[0]
    S = 3 + 2 * L
    J, N = s0.shape[0], zeta.shape[0]
    T = period  # (N,)
    H = (sigma[:, None] * T[None, :] / M)[:, None, None, :]  # (J, 1, 1, N)
    zf = jnp.stack([zeta, zgap], 0)[None, :, None, :]  # (1, 2, 1, N)
    contact = jnp.array([1.0, 0.0])[None, :, None, None]
    k1t = (k1[:, None] / T[None, :])[:, None, None, :] * contact  # (J, 2, 1, N)
    om = omega_cycle[:, None] / T[None, :]  # (L, N)
    mu = jnp.asarray(interpolation_weights(D))
    recip = jnp.asarray(1.0 / ((np.arange(D - 1) + 2.0) * (np.arange(D - 1) + 1.0)))
    H2 = H * H
    z2 = 2.0 * zf * H
    Hk1 = H2 * H * k1t
    x = om[None] * H[:, 0]  # (J, L, N)

    def interval(carry, m):
        val, der = carry  # (J, 2, S, N)
        # the Taylor coefficients in phi (t = H phi) of w'' + 2 zf w' + (k0 + k1 t) w = f, with w(0) = val and
        # H w'(0) = H der: (n + 2)(n + 1) c_{n+2} = -2 zf H (n + 1) c_{n+1} - H^2 k0 c_n - H^3 k1 c_{n-1} + H^2 f_n.
        # The series 3 + 2 l and 4 + 2 l are forced by sin and cos of w_l tau, whose n-th coefficients are
        # (x^n / n!) sin and cos of (alpha + n pi / 2) (pa, pb, made as the orders come); each series' end value,
        # end derivative and chord bound (sum of |c_n| mu_n) are summed on the way
        tau = (s0 + m * sigma / M)[:, None] * T[None, :]  # (J, N)
        k0n = (k0 + k1 * m * sigma / M)[:, None, None, None] * contact
        alpha = om[None] * tau[:, None, :]  # (J, L, N)
        Hk0 = H2 * k0n
        zeros2 = jnp.zeros((J, 2, N))

        def order(n, c):
            cm1, cn, cn1, v, dv, pa, pb, bnd = c
            f = jnp.concatenate([zeros2, jnp.ones((J, 1, N)) * (n == 0),
                                 jnp.stack([pa, pb], 2).reshape((J, 2 * L, N))], 1)  # (J, S, N)
            c2 = (-z2 * (n + 1) * cn1 - Hk0 * cn - Hk1 * cm1 + H2 * f[:, None]) * recip[n]
            # materialised once: XLA:CPU otherwise recomputed it in each of its four consumers' kernels
            c2 = jax.lax.optimization_barrier(c2)
            xn = x / (n + 1)
            return cn, cn1, c2, v + c2, dv + (n + 2) * c2, xn * pb, -xn * pa, bnd + jnp.abs(c2) * mu[n]

        c1 = H * der
        init = (jnp.zeros_like(val), val, c1, val + c1, c1, jnp.sin(alpha), jnp.cos(alpha), jnp.zeros_like(val))
        # unrolled by the length of the window (c_{n-1}, c_n, c_{n+1}): rolled, XLA:CPU copied the window's three
        # arrays on every order to rotate them in the loop's buffers
        out = jax.lax.fori_loop(0, D - 1, order, init, unroll=3)
        v1, d1 = out[3], out[4] / H
        return (v1, d1), (v1, d1, out[7])

    val = jnp.zeros((J, 2, S, N)).at[:, :, 0].set(1.0)
    der = jnp.zeros((J, 2, S, N)).at[:, :, 1].set(1.0)
    _, (vs, ds, bs) = jax.lax.scan(interval, (val, der), jnp.arange(M, dtype=jnp.float64))
    vs, ds = jnp.concatenate([val[None], vs], 0), jnp.concatenate([der[None], ds], 0)
    return tuple(jnp.transpose(o, (0, 1, 4, 2, 3)) for o in (vs, ds, bs))


@dataclasses.dataclass(frozen=True)
class MemberTables:
    """Device tables of :func:`member_tables` (shapes in the module docstring) and their sizes."""

    nodes: jax.Array
    rho_coarse: jax.Array
    rho_fine: jax.Array
    M: int
    K: int
    degree: int


def table_inputs(pattern: CyclePattern, zeta, zeta_gap, nu, omega_cycle, *, nodes: int = 8,
                 detect_nodes: int = 3):
    """The arguments of :func:`build_tables` for members ``(N,)`` with damping ``zeta`` (contact), ``zeta_gap``
    (gap), mesh frequency ``nu`` and harmonic frequencies ``omega_cycle`` ``(L,)`` in rad per mesh cycle (shared):
    ``(arrays, statics)``, float64 numpy arrays ``(zeta, zeta_gap, period, s0, sigma, k0, k1, omega_cycle)`` and
    ``dict(nodes=M, detect_nodes=K, degree=D)``, the degree for the fastest of all the members (so every share of a
    batch split across devices builds with the same program)."""
    M, K = int(nodes), int(detect_nodes)
    if M % (K + 1):
        raise ValueError(f"nodes = {M} must be a multiple of detect_nodes + 1 = {K + 1}")
    f64 = lambda a: np.asarray(a, dtype=np.float64)  # noqa: E731
    zeta = f64(zeta)
    D = series_degree(pattern, zeta, nu, omega_cycle, M)
    arrays = (zeta, f64(zeta_gap), 2.0 * np.pi / f64(nu), f64(pattern.s0), f64(pattern.sigma), f64(pattern.k0),
              f64(pattern.k1), f64(omega_cycle))
    return arrays, dict(nodes=M, detect_nodes=K, degree=D)


def member_tables(pattern: CyclePattern, zeta, zeta_gap, nu, omega_cycle, *, nodes: int = 8,
                  detect_nodes: int = 3) -> MemberTables:
    """Build the per-member tables (arguments as :func:`table_inputs`)."""
    arrays, statics = table_inputs(pattern, zeta, zeta_gap, nu, omega_cycle, nodes=nodes, detect_nodes=detect_nodes)
    nv, rc, rf = build_tables(*arrays, **statics)
    return MemberTables(nv, rc, rf, statics["nodes"], statics["detect_nodes"], statics["degree"])


__all__ = ["CyclePattern", "MemberTables", "build_tables", "cycle_pattern", "forcing_taylor", "interpolation_weights",
           "member_tables", "series_degree", "table_inputs"]
