"""The shared affine engine's step tables (``rattlejax._solver.affine_maps``) against an independent integration.

In a fixed backlash flow a step's series are solutions of a linear ODE: contact ``w'' + 2 zeta w' + (k0 + k1 t) w =
f(t)``, gap ``w'' + 2 zeta_g w' = f(t)``, from ``w = 1`` (``A``), ``w' = 1`` (``B``) or rest under the model's
forcing (``P``). scipy's DOP853 at rtol 1e-13 integrates each on its own; the tables' nodes must match it, and the
interpolation bounds (from the Taylor coefficients, :func:`rattlejax._solver.affine_maps.chord_bounds`) must cover
the residuals of the piecewise-linear interpolants of the values and of the time derivatives on a dense sample,
and exceed them by at most ``TIGHTNESS``.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import rattlejax as rj
from rattlejax._solver.affine_engine import branch_tables, coefficients_of, engine_setup
from rattlejax._solver.affine_maps import step_grid

#: the chord bound sum |c_n| mu_n is exact for a parabola (a short node interval's residual is nearly one); the
#: coarse bound adds the node intervals' bound to the nodes' departure from the coarse line (1.25x for a parabola
#: over two node intervals)
TIGHTNESS = 1.5


@pytest.mark.parametrize("damping_mode", ["always", "contact"])
def test_tables_match_an_independent_integration_and_their_bounds_cover_it(damping_mode):
    base = rj.GearRattle1DOF.paper_fig4(zeta=0.05, pitch_errors=False)
    model = rj.GearRattle1DOF(zeta=0.05, eta=float(base.eta), nu=float(base.nu), amplitudes=base.amplitudes,
                              z1=base.z1, stiffness=base.stiffness, damping_mode=damping_mode)
    c = coefficients_of(engine_setup(model).key())
    grid = step_grid(c["stiffness"], c["period"], 2.0 * c["period"], 8)
    tab = branch_tables(c, grid, 8, 3)
    M, K = 8, 3
    stride = M // (K + 1)
    dense = 40
    zgap = c["zeta"] if c["gap_damping"] else 0.0

    def forcing(t):
        return c["mean"] + np.sum(c["amps"] * np.sin(c["omegas"] * t + c["phases"]))

    kinked = int(np.argmax(np.abs(grid.k1) > 0))
    for j in sorted({0, kinked, grid.h.size - 1}):
        h, t0 = grid.h[j], grid.t0[j]
        t_dense = np.linspace(0.0, h, M * dense + 1)
        theta = t_dense / h
        for f, (zf, k0, k1) in enumerate(((c["zeta"], grid.k0[j], grid.k1[j]), (zgap, 0.0, 0.0))):
            for s, (start, load) in enumerate((([1.0, 0.0], False), ([0.0, 1.0], False), ([0.0, 0.0], True))):
                def rhs(t, y, zf=zf, k0=k0, k1=k1, load=load):
                    return [y[1], (forcing(t0 + t) if load else 0.0) - 2.0 * zf * y[1] - (k0 + k1 * t) * y[0]]

                sol = solve_ivp(rhs, (0.0, h), start, method="DOP853", rtol=1e-13, atol=1e-15, t_eval=t_dense)
                assert sol.success
                y = sol.y
                scale = max(1.0, np.max(np.abs(y[0])))
                dscale = max(1.0, np.max(np.abs(y[1])))
                nodes = tab.nodes[j, f]  # (6, M + 1): A, A_t, B, B_t, P, P_t
                np.testing.assert_allclose(nodes[2 * s], y[0, ::dense], rtol=0, atol=1e-11 * scale)
                np.testing.assert_allclose(nodes[2 * s + 1], y[1, ::dense], rtol=0, atol=1e-11 * dscale)
                at = np.arange(M + 1) / M
                coarse_at = np.arange(0, M + 1, stride)
                residuals = (
                    ("fine", tab.rho_fine[j, f, s], np.abs(y[0] - np.interp(theta, at, y[0, ::dense])).max(), scale),
                    ("derivative", tab.rho_fine[j, f, 3 + s],
                     np.abs(y[1] - np.interp(theta, at, y[1, ::dense])).max(), dscale),
                    ("coarse", tab.rho_coarse[j, f, s],
                     np.abs(y[0] - np.interp(theta, coarse_at / M, y[0, ::dense][coarse_at])).max(), scale),
                )
                for name, rho, true, sc in residuals:
                    # (to the integration's rounding: a straight series, B of an undamped gap, has none)
                    assert true <= rho + 1e-13 * sc, (name, j, f, s, true, rho)
                    assert rho <= TIGHTNESS * true * 1.001 + 1e-13 * sc, (name, j, f, s, true, rho)
