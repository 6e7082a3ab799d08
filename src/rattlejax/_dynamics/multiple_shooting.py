"""Multiple shooting for periodic orbits whose one-period map is too nonlinear for single shooting.

Why: Newton on the one-period stroboscopic map converges only within the ball where the map is close to its
linearisation. Along a rattle orbit the tangent is stretched by impacts and compressed again within one
period; measured on the paper's stable orbit at zeta = 1e-2 (12 mesh periods, ~64 contact changes), the
monodromy's entries are ~7 while its eigenvalues are -0.47 and 5e-6, its finite-difference Jacobian changes by
O(1) over 1e-4 in the state, and single shooting from the zeta = 1e-2 orbit fails at zeta = 1e-2 + 1e-5.
Splitting the period into ``N`` segments (Seydel, *Practical Bifurcation and Stability Analysis*, 3rd ed.
2010, sec. 7.3; Keller 1968) makes every segment's map mildly nonlinear: the unknowns are the states
``Y_0 .. Y_{N-1}`` at ``t_i = t0 + i T / N`` and Newton solves

    r_i = phi(t_i; t_{i-1}, Y_{i-1}) - Y_i = 0   (indices mod N; the ``i = 0`` condition closes the orbit),

whose Jacobian is block-cyclic with ``-I`` on the diagonal and the segment monodromies ``M_{i-1}`` below it.
The segments are integrated in one vmapped call (the variational equation with the state, as
:func:`rattlejax._dynamics.periodic_orbit.variational_flow`); the orbit's monodromy is the product
``M_{N-1} ... M_0``, whose eigenvalues are the Floquet multipliers. With one segment per mesh period the
unknowns are the orbit's Poincare samples of the bifurcation diagram (once per mesh period).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .periodic_orbit import variational_flow


def segment_flows(model, ys, t0, period, rtol, atol, config):
    """Traced: each segment's end state, monodromy and success, ``(n_seg, n)``, ``(n_seg, n, n)``, ``(n_seg,)``
    for segment starts ``ys`` (shape ``(n_seg, n)``) at ``t0 + i period / n_seg``."""
    n_seg = ys.shape[0]
    h = period / n_seg
    starts = t0 + h * jnp.arange(n_seg, dtype=ys.dtype)
    return jax.vmap(lambda y, a: variational_flow(model, y, a, a + h, rtol, atol, config))(ys, starts)


def cyclic_jacobian(ms):
    """The Jacobian of ``r_i = phi_{i-1}(Y_{i-1}) - Y_i`` (indices mod ``N``) for segment monodromies ``ms``
    (shape ``(N, n, n)``), as an ``(N n, N n)`` matrix."""
    n_seg, n = ms.shape[0], ms.shape[1]
    i = jnp.arange(n_seg)
    blocks = jnp.zeros((n_seg, n_seg, n, n), dtype=ms.dtype).at[i, (i - 1) % n_seg].add(ms[(i - 1) % n_seg])
    return blocks.transpose(0, 2, 1, 3).reshape(n_seg * n, n_seg * n) - jnp.eye(n_seg * n, dtype=ms.dtype)


def monodromy_product(ms):
    """``M_{N-1} ... M_0`` for segment monodromies ``ms`` of shape ``(N, n, n)``."""
    return jax.lax.fori_loop(1, ms.shape[0], lambda k, acc: ms[k] @ acc, ms[0])


def multiple_shooting_traced(model, ys_guess, t0, period, rtol, atol, tol, *, max_iter: int, config):
    """Traced: Newton on the multiple-shooting system from segment starts ``ys_guess`` (shape ``(n_seg, n)``).

    ``config`` must have ``save_final=True`` and ``n_cycles`` covering one segment. Returns ``(ys, monodromy,
    residual, converged, iterations, success)``: ``ys`` the segment starts where the residual (``max |r_i|``) and
    the monodromy were last evaluated; converged when ``max |r| <= tol (1 + max |ys|)``.
    """
    n_seg, n = ys_guess.shape

    def size(r, ys):
        return jnp.max(jnp.abs(r)) / (1.0 + jnp.max(jnp.abs(ys)))

    def cond(c):
        ys, _, k, r, _, ok = c
        going = (size(r, ys) > tol) & (k <= max_iter) & ok & jnp.all(jnp.isfinite(r))
        return (k == 0) | going

    def body(c):
        ys, dys, k, _, _, ok = c
        ys = ys + dys
        phi, ms, good = segment_flows(model, ys, t0, period, rtol, atol, config)
        r = jnp.roll(phi, 1, axis=0) - ys
        step = jnp.linalg.solve(cyclic_jacobian(ms), -r.reshape(-1)).reshape(n_seg, n)
        return ys, step, k + 1, r, ms, ok & jnp.all(good)

    eye = jnp.broadcast_to(jnp.eye(n, dtype=ys_guess.dtype), (n_seg, n, n))
    init = (ys_guess, jnp.zeros_like(ys_guess), jnp.asarray(0), jnp.full_like(ys_guess, jnp.inf), eye,
            jnp.asarray(True))
    ys, _, k, r, ms, ok = jax.lax.while_loop(cond, body, init)
    mono = monodromy_product(ms)
    ok = ok & jnp.all(jnp.isfinite(mono)) & jnp.all(jnp.isfinite(r))
    return ys, mono, jnp.max(jnp.abs(r)), ok & (size(r, ys) <= tol), k - 1, ok


__all__ = ["cyclic_jacobian", "monodromy_product", "multiple_shooting_traced", "segment_flows"]
