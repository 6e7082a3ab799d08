"""The per-member step tables (``rattlejax._solver.member_tables``) against an independent integration.

Each tabled series is the solution of a linear ODE over one step of the member's own cycle: contact ``w'' + 2 zeta
w' + (k0 + k1 t / T) w = f``, gap ``w'' + 2 zeta_g w' = f``, from unit start values (``A``: w = 1, ``B``: w' = 1) or
from rest under a unit load (``Q_0``) and ``sin`` / ``cos`` of each harmonic (``Q_sl``, ``Q_cl``). scipy's DOP853 at
rtol 1e-13 integrates every one of them on its own; the table's node values and time derivatives must match it,
and its interpolation bounds must cover the residual of the piecewise-linear interpolant on a dense sample
(and not exceed it by more than ``TIGHTNESS``).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import rattlejax as rj
from rattlejax._solver.member_setup import member_setup
from rattlejax._solver.member_tables import cycle_pattern, member_tables

#: how much the interpolation bounds may exceed the true residual: the chord bound sum |c_n| mu_n is exact for a
#: parabola (the residual of a short node interval is nearly one) and the coarse bound adds the node intervals' bound
#: to the nodes' departure from the coarse line (1.25x for a parabola over two node intervals)
TIGHTNESS = 1.5

GEAR = rj.default_gear_pair()


def _members(damping_mode):
    base = rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False)
    out = []
    for zeta, nu_f, amp_f in ((0.03, 0.95, 1.2), (0.07, 1.05, 0.8), (0.05, 1.0, 1.0)):
        out.append(rj.GearRattle1DOF(zeta=zeta, eta=float(base.eta), nu=float(base.nu) * nu_f,
                                     amplitudes=np.asarray(base.amplitudes) * amp_f, z1=base.z1,
                                     stiffness=base.stiffness, damping_mode=damping_mode))
    return out


def _integrate(zf, k0, k1t, forcing, start, h, t_eval):
    def rhs(t, y):
        return [y[1], forcing(t) - 2.0 * zf * y[1] - (k0 + k1t * t) * y[0]]

    sol = solve_ivp(rhs, (0.0, h), start, method="DOP853", rtol=1e-13, atol=1e-15, t_eval=t_eval)
    assert sol.success
    return sol.y


@pytest.mark.parametrize("damping_mode", ["always", "contact"])
def test_tabled_series_match_an_independent_integration_and_their_bounds_cover_it(damping_mode):
    st = member_setup(rj.stack_models(_members(damping_mode)))
    pattern = cycle_pattern(st.stiffness, 8)
    zgap = st.zeta if st.gap_damping else np.zeros_like(st.zeta)
    tab = member_tables(pattern, st.zeta, zgap, st.nu, st.omega_cycle)
    nodes, rho_c, rho_f = (np.asarray(a) for a in (tab.nodes, tab.rho_coarse, tab.rho_fine))
    M, K = tab.M, tab.K
    stride = M // (K + 1)
    L = st.omega_cycle.size
    dense = 40  # samples per node interval
    kinked = int(np.argmax(np.abs(pattern.k1) > 0))  # a step on a stiffness ramp
    for j in sorted({0, kinked, pattern.steps - 1}):
        for n in range(st.b):
            T = 2.0 * np.pi / st.nu[n]
            h, tau0 = pattern.sigma[j] * T, pattern.s0[j] * T
            t_dense = np.linspace(0.0, h, M * dense + 1)
            om = st.omega_cycle / T
            loads = [lambda t: 0.0, lambda t: 0.0, lambda t: 1.0]
            for ll in range(L):
                loads += [lambda t, w=om[ll]: np.sin(w * (tau0 + t)), lambda t, w=om[ll]: np.cos(w * (tau0 + t))]
            for f, (zf, k0, k1t) in enumerate(((st.zeta[n], pattern.k0[j], pattern.k1[j] / T), (zgap[n], 0.0, 0.0))):
                for s in range(3 + 2 * L):
                    start = [1.0, 0.0] if s == 0 else ([0.0, 1.0] if s == 1 else [0.0, 0.0])
                    y = _integrate(zf, k0, k1t, loads[s], start, h, t_dense)
                    at_nodes = y[:, ::dense]  # (2, M + 1)
                    scale = max(1.0, np.max(np.abs(y[0])))
                    np.testing.assert_allclose(nodes[j, n, f, s, :, 0], at_nodes[0], rtol=0, atol=1e-11 * scale,
                                               err_msg=f"value j={j} n={n} flow={f} series={s}")
                    dscale = max(1.0, np.max(np.abs(y[1])))
                    np.testing.assert_allclose(nodes[j, n, f, s, :, 1], at_nodes[1], rtol=0, atol=1e-11 * dscale,
                                               err_msg=f"derivative j={j} n={n} flow={f} series={s}")
                    # the residuals of the fine (every node) and coarse (every stride-th node) interpolants
                    theta = t_dense / h
                    fine = np.abs(y[0] - np.interp(theta, np.arange(M + 1) / M, at_nodes[0])).max()
                    coarse_at = np.arange(0, M + 1, stride)
                    coarse = np.abs(y[0] - np.interp(theta, coarse_at / M, at_nodes[0, coarse_at])).max()
                    for name, rho, true in (("fine", rho_f, fine), ("coarse", rho_c, coarse)):
                        r = rho[j, n, f, s]
                        # (to the integration's rounding: a straight series, B of an undamped gap, has none)
                        assert true <= r + 1e-13 * scale, (name, j, n, f, s, true, r)
                        assert r <= TIGHTNESS * true * 1.001 + 1e-13 * scale, (name, j, n, f, s, true, r)


def test_a_member_s_tables_do_not_depend_on_its_block_or_its_neighbours():
    """The build runs in blocks of ``TABLE_BLOCK`` members (the last one padded): 2.5 blocks of members with their
    own zeta and nu must give each member the tables it gets alone (a block or axis mixed up in the reshapes
    hands a member another's series or bounds)."""
    from rattlejax._solver.member_tables import TABLE_BLOCK, build_tables, table_inputs

    n = 2 * TABLE_BLOCK + TABLE_BLOCK // 2
    rng = np.random.default_rng(3)
    base = rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False)
    ms = [rj.GearRattle1DOF(zeta=float(rng.uniform(0.03, 0.07)), eta=float(base.eta),
                            nu=float(base.nu) * float(rng.uniform(0.9, 1.1)), amplitudes=np.asarray(base.amplitudes),
                            z1=base.z1, stiffness=base.stiffness) for _ in range(n)]
    st = member_setup(rj.stack_models(ms))
    pattern = cycle_pattern(st.stiffness, 8)
    arrays, statics = table_inputs(pattern, st.zeta, st.zeta, st.nu, st.omega_cycle)
    full = build_tables(*arrays, **statics)
    for i in (0, TABLE_BLOCK - 1, TABLE_BLOCK, 2 * TABLE_BLOCK + 3, n - 1):
        alone = build_tables(*(a[i:i + 1] for a in arrays[:3]), *arrays[3:], **statics)  # at the full build's degree
        for a, b in zip(full, alone):
            np.testing.assert_allclose(np.asarray(a)[:, i], np.asarray(b)[:, 0], rtol=1e-13, atol=1e-15)
