"""Samples of the driveline engine for the analysis entry points: Poincare samples at the cycle starts
(:func:`rattlejax.bifurcation_diagram`) and the mesh deflection, its rate and the mesh force at every sample
(:func:`rattlejax.regime_map`), each an observer of :func:`rattlejax._solver.driveline_stream.stream_driveline`.

The samples are the engine's step-end states (every sample time ``j T_z / samples_per_cycle`` is a step end);
the deflection ``r3 psi3 + e_n`` takes the error of the cycle starting at the sample's time, and the force is the
model's :meth:`rattlejax.Driveline3DOF.mesh_force` (the same backlash and contact kernels), as in the diffrax paths.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .driveline_stream import stream_driveline
from .member_devices import leaf_member_axes
from .._kernels.backlash import backlash, damping_factor


def deflection_and_force(c, y, e, k):
    """Mesh deflection ``r3 psi3 + e`` and force ``k_gl k F(d) + c_g r3 psi3' chi`` ``(B,)`` of the states ``y`` (six
    ``(B,)`` arrays) for an observer ``c`` holding the :func:`observer_coefficients` as fields; the model's
    :meth:`rattlejax.Driveline3DOF.mesh_force`, with its kernels."""
    d = c.r3 * y[2] + e
    f = c.kgl * k * backlash(d, c.eta, c.width) + c.cg * c.r3 * y[5] * damping_factor(c.damping_mode, d, c.eta, c.width)
    return d, f


class PoincareObserver(eqx.Module):
    """Keeps the states at the cycle starts ``first, first + 1, ..., first + n - 1`` (samples ``first * spc``,
    ``(first + 1) * spc``, ...): ``acc["samples"]`` ``(n, B, 6)``."""

    first: jax.Array  # scalar int, traced: a run after another transient shares the compilation
    n: int = eqx.field(static=True)
    spc: int = eqx.field(static=True)

    def init(self, b: int) -> dict:
        return dict(samples=jnp.full((self.n, b, 6), jnp.nan))

    def member_axes(self, acc: dict):
        return leaf_member_axes(self), {"samples": 1}

    def __call__(self, acc, y, e, k, index, is_sample):
        m = index - self.first * self.spc
        slot = jnp.where(is_sample & (m >= 0) & (m % self.spc == 0), m // self.spc, self.n)  # out of range: dropped
        return dict(samples=acc["samples"].at[slot].set(jnp.stack(y, -1), mode="drop"))


def driveline_sample_cycles(models, y0, first_cycle: int, transient_cycles: int, n_cycles: int, *,
                            samples_per_cycle: int, rtol: float, devices: int | None = None) -> dict:
    """The driveline engine's :func:`rattlejax.sample_cycles` at the cycle starts: from the start of cycle
    ``first_cycle``, ``transient_cycles`` unsaved, then the states at the next ``n_cycles`` cycle starts and the
    final state. Returns host arrays ``samples`` ``(B, n_cycles, 6)``, ``final`` ``(B, 6)`` (NaN for a failed
    member) and the engine's bit flags ``code`` ``(B,)``."""
    b = int(np.shape(models.params.inertia1)[0])
    y0 = np.broadcast_to(np.asarray(y0, dtype=float), (b, 6))
    obs = PoincareObserver(jnp.asarray(int(first_cycle) + int(transient_cycles), jnp.int32), int(n_cycles),
                           int(samples_per_cycle))
    ys, code, _, _, _, _, acc = stream_driveline(models, y0, transient_cycles + n_cycles, obs, obs.init(b),
                                                 samples_per_cycle=samples_per_cycle, first_cycle=first_cycle,
                                                 rtol=rtol, devices=devices)
    samples = np.moveaxis(np.array(acc["samples"]), 1, 0)
    if transient_cycles == 0:
        samples[:, 0] = y0  # the start itself is no step end
    code = np.asarray(code)
    bad = code != 0
    samples[bad] = np.nan
    final = np.where(bad[:, None], np.nan, np.asarray(ys))
    return dict(samples=samples, final=final, code=code)


class DrivelineSeries(eqx.Module):
    """Keeps the mesh deflection, its rate ``r3 psi3'`` and the mesh force at the samples ``first, ..., first + n -
    1`` (``(n, B)`` each) and the states at the cycle starts among them (``(n // spc + 1, B, 6)``)."""

    r3: jax.Array
    eta: jax.Array
    width: jax.Array
    kgl: jax.Array
    cg: jax.Array
    damping_mode: str = eqx.field(static=True)
    first: jax.Array  # scalar int, traced: a run after another transient shares the compilation
    n: int = eqx.field(static=True)
    spc: int = eqx.field(static=True)

    def init(self, b: int) -> dict:
        z = jnp.full((self.n, b), jnp.nan)
        return dict(d=z, rate=z, f=z, starts=jnp.full((self.n // self.spc + 1, b, 6), jnp.nan))

    def member_axes(self, acc: dict):
        return leaf_member_axes(self), {k: 1 for k in acc}

    def __call__(self, acc, y, e, k, index, is_sample):
        m = index - self.first
        slot = jnp.where(is_sample & (m >= 0) & (m < self.n), m, self.n)  # out of range: dropped
        d, f = deflection_and_force(self, y, e, k)
        cyc = jnp.where(slot % self.spc == 0, slot // self.spc, self.n)
        return dict(d=acc["d"].at[slot].set(d, mode="drop"), rate=acc["rate"].at[slot].set(self.r3 * y[5], mode="drop"),
                    f=acc["f"].at[slot].set(f, mode="drop"),
                    starts=acc["starts"].at[cyc].set(jnp.stack(y, -1), mode="drop"))


def observer_coefficients(models):
    """``(B, (r3, eta, width, k_gl, c_g, damping_mode))`` of stacked Eq. 3 members, the leading arguments of the
    driveline observers (leaves ``(B,)``)."""
    p = models.params
    b = int(np.shape(p.inertia1)[0])
    vec = lambda a: jnp.broadcast_to(jnp.asarray(a, dtype=float), (b,))  # noqa: E731
    return b, (vec(p.base_radius3), vec(p.backlash), vec(p.backlash_width), vec(p.pair_stiffness),
               vec(p.mesh_damping), p.damping_mode)


def driveline_series(models, transient_cycles: int, n_cycles: int, *, samples_per_cycle: int, rtol: float,
                     devices: int | None = None) -> dict:
    """The samples of :func:`rattlejax.regime_map`'s diffrax path by the driveline engine, from rest: ``samples_per_cycle``
    per mesh cycle from the start of cycle ``transient_cycles`` to the end of ``n_cycles`` more, the end included
    (``n = n_cycles * samples_per_cycle + 1``). Host arrays: ``ts`` ``(n,)``, ``deflection``, ``rate``, ``force``
    ``(B, n)``, ``starts`` ``(B, n_cycles + 1, 6)`` (the states at the cycle starts), ``code`` ``(B,)``."""
    b, coef = observer_coefficients(models)
    spc = int(samples_per_cycle)
    n = n_cycles * spc + 1
    obs = DrivelineSeries(*coef, jnp.asarray(transient_cycles * spc, jnp.int32), n, spc)
    _, code, _, _, _, _, acc = stream_driveline(models, jnp.zeros((b, 6)), transient_cycles + n_cycles, obs,
                                                obs.init(b), samples_per_cycle=spc, rtol=rtol, devices=devices)
    out = {k: np.moveaxis(np.array(v), 0, 1) for k, v in acc.items()}
    if transient_cycles == 0:  # the start (rest) is no step end
        rest = jnp.zeros(6)
        out["d"][:, 0] = np.asarray(jax.vmap(lambda m: m.mesh_deflection(0.0, rest))(models))
        out["rate"][:, 0] = 0.0
        out["f"][:, 0] = np.asarray(jax.vmap(lambda m: m.mesh_force(0.0, rest))(models))
        out["starts"][:, 0] = 0.0
    code = np.asarray(code)
    period = float(np.asarray(models.mesh_period).reshape(-1)[0])
    ts = (transient_cycles + np.arange(n) / spc) * period
    return dict(ts=ts, deflection=out["d"], rate=out["rate"], force=out["f"], starts=out["starts"], code=code)


__all__ = ["DrivelineSeries", "PoincareObserver", "deflection_and_force", "driveline_sample_cycles",
           "driveline_series", "observer_coefficients"]
