"""Tangent vectors through the driveline engine, for Lyapunov exponents of Eq. 3 ensembles.

Method (issue 16; Benettin et al. 1980 for the QR scheme). Every member carries ``k`` tangent vectors with its
state through the driveline engine (:func:`rattlejax._solver.driveline_engine.stepper` with ``tangents = k``):

- the fixed-grid step applies the same explicit Runge-Kutta step to the variational equation ``dQ/dt = J(t, y)
  Q`` (``jax.jvp`` of the step with its step size fixed; linearisation commutes with the method);
- the step's error test covers the tangents too (each column relative to its own size in units of the state
  scale), and the adaptive redo integrates state and tangents together under one error control. This matters:
  with the state alone controlling the steps, a member that sticks in the clutch's friction band (a stiff
  direction, ``|lambda| ~ 1e4 / s``) took steps near the explicit method's stability limit, where the step's
  derivative ``R(h lambda)`` has modulus ~1 instead of ``exp(h lambda) << 1``: from rest, the sum of the six
  exponents came out -1010 / s against Liouville's -1567 / s, while the state itself agreed to 1e-12;
- the backlash and the clutch stage are continuous in the state and the friction sign is smoothed
  (``rate_width > 0``; the exact sign has zero derivative and is refused upstream), so no saltation term is
  needed at contact and stage changes; the redo's adaptive steps resolve the Jacobian's kinks to its tolerance,
  as the diffrax tangent flow does.

The tangents are re-orthonormalised by a QR decomposition at every mesh-cycle start (interval = one mesh period,
the default of :func:`rattlejax.lyapunov_spectrum` for a model) and ``log R_ii`` is returned per cycle and
member. The cycle is the streamed engine's (:mod:`rattlejax._solver.driveline_stream`: the same step template,
stage tables and step function).

Validated in ``tests/test_lyapunov_driveline.py`` against Liouville's formula (the sum of the six exponents times
the time equals the integral of the Jacobian's trace, from an independent diffrax integration) and against the
diffrax tangent flow of :func:`rattlejax.lyapunov_spectrum`.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .driveline_engine import init_carry, pair_error
from .driveline_stream import cycle_setup, stream_settings
from .member_devices import cached_sharded
from .._validation import check_int


def _orthonormalise(q, k: int):
    """QR of each member's ``(6, k)`` tangent matrix (``q``: the ``6 k`` tangent components, ``(B,)`` each): the
    orthonormal columns (signs fixed so that ``R_ii > 0``) in the same layout, and ``log R_ii`` ``(B, k)``."""
    mat = jnp.moveaxis(jnp.stack(q).reshape(6, k, -1), -1, 0)
    qn, r = jnp.linalg.qr(mat)
    d = jnp.diagonal(r, axis1=-2, axis2=-1)
    qn = qn * jnp.sign(d)[:, None, :]
    return tuple(jnp.moveaxis(qn, 0, -1).reshape(6 * k, -1)), jnp.log(jnp.abs(d))


def _tangent_stream(model, y0, q0, tmpl, shared, atol_rel, rtol, redo_rtol, first, *, n_cycles: int, capacity: int,
                    max_redo_steps: int, max_passes: int, smooth, method: str, spc: int, time_poly=None,
                    quadrature: bool = False):
    del spc, quadrature  # the template's sample marks are not used here, nor force integrals (stream_settings)
    k = q0.shape[-1]
    s = cycle_setup(model, tmpl, shared, atol_rel, rtol, redo_rtol, capacity=capacity, max_redo_steps=max_redo_steps,
                    max_passes=max_passes, smooth=smooth, method=method, time_poly=time_poly, tangents=k)
    B = y0.shape[0]
    pitch = model.params.pitch

    def cycle(eng, n):
        start = n * s.period
        te_tab, e = s.torque_at(start), pair_error(pitch, n, B)

        def step(eng, x):
            return s.advance(eng, start + x["t0"], x["h"], e, x["k"], x["te"]), None

        xs = dict(t0=tmpl["t0"], h=tmpl["h"], k=s.k_tab, te=te_tab)
        eng, _ = jax.lax.scan(step, eng, xs)
        q, logs = _orthonormalise(eng[0][6:], k)
        return (eng[0][:6] + q,) + eng[1:], logs

    # state, then tangent component i of column j at 6 + i k + j
    y = tuple(y0[:, c] for c in range(6)) + tuple(jnp.moveaxis(q0, 0, -1).reshape(6 * k, B))
    eng, logs = jax.lax.scan(cycle, (y,) + init_carry(y0)[1:], first + jnp.arange(n_cycles))
    y, code, redone, nsub, grazed, pmax = eng
    return jnp.stack(y[:6], axis=-1), code, redone, nsub, grazed, pmax[None], logs


_tangent_stream_jit = eqx.filter_jit(_tangent_stream)


def stream_driveline_tangents(model, y0, k: int, n_cycles: int, *, first_cycle: int = 0, **engine):
    """Run the ``B`` members of a stacked :class:`rattlejax.Driveline3DOF` from the start of mesh cycle
    ``first_cycle`` over ``n_cycles`` mesh cycles with ``k`` tangent vectors per member (the first ``k`` unit
    vectors at the start), re-orthonormalised at every cycle start.

    Args:
        model: stacked members (as :func:`rattlejax.solve_driveline_ensemble`); y0: states ``(B, 6)``.
        k: tangents per member (1 to 6).
        engine: the engine's settings (``steps_per_mesh``, ``rtol``, ``redo_rtol``, ``atol``, ``capacity``,
            ``max_redo_steps``, ``method``, ``devices``), as :func:`rattlejax._solver.driveline_stream.stream_driveline`.

    Returns:
        ``(ys, code, redone, redo_steps, grazed, passes_max, logs)``: as ``stream_driveline`` (no observer), and
        ``logs`` ``(n_cycles, B, k)``, the ``log R_ii`` of each cycle's QR decomposition.
    """
    b, n_dev, statics, tmpl, shared, tol = stream_settings(model, n_cycles, 1, engine, member_split=True)
    statics = (("n_cycles", int(n_cycles)),) + statics  # static: the logs have one row per cycle
    y0 = jnp.broadcast_to(jnp.asarray(y0, dtype=float), (b, 6))
    k = check_int("k", k, lower=1, upper=6)
    q0 = jnp.broadcast_to(jnp.eye(6, k), (b, 6, k))
    args = (y0, q0, tmpl, shared) + tol + (jnp.asarray(first_cycle),)
    if n_dev == 1:
        out = _tangent_stream_jit(model, *args, **dict(statics))
    else:
        model_arrays, model_static = eqx.partition(model, eqx.is_array)

        def make():
            def share(model_arrays, *rest):
                return _tangent_stream(eqx.combine(model_arrays, model_static), *rest, **dict(statics))
            return share

        run, place = cached_sharded(("driveline_tangents", statics, model_static), make, n_dev,
                                    (0, 0, 0, None, None, None, None, None, None), (0, 0, 0, 0, 0, "max", 1))
        out = run(*place((model_arrays,) + args))
    ys, code, redone, nsub, grazed, pmax, logs = out
    return ys, code, redone, nsub, grazed, pmax.reshape(()), logs


__all__ = ["stream_driveline_tangents"]
