"""The ensemble statistics of :func:`rattlejax.member_statistics` for the Eq. 3 driveline, computed by the
driveline engine (:mod:`rattlejax._solver.driveline_stream`).

Same definitions, same samples as the diffrax path: ``SAMPLES_PER_CYCLE`` states per mesh cycle, from the start
of cycle ``transient_cycles + 1`` over ``n_segments * cycles_per_segment`` cycles (the end of the window
excluded); the Poincare samples are the six states at the cycle starts of that window. Every sample time is a
step end of the engine's grid, so the samples are the engine's step-end states. Deflection
``d = r3 psi3 + e_n`` (the cycle starting at a sample's time owns it), force
``k_gl k(t) F(d) + c_g r3 psi3' chi`` (the model's :meth:`rattlejax.Driveline3DOF.mesh_force`, with the same
backlash and contact kernels), impacts and losses as transitions between consecutive samples
(:mod:`rattlejax._ensembles.sample_statistics`). Differences to the diffrax path are both engines' integration
errors at their tolerances (and, for chaotic members, their amplification).

Result codes: ``result = DRIVELINE_RESULT_BASE + code`` for a member the engine flags (``code`` the bit flags of
:mod:`rattlejax._solver.driveline_engine`: 2 a redo did not finish in its sub-step limit, 4 non-finite state), 0
otherwise. A flagged member is frozen where it failed; the others run on.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._solver.driveline_engine import CODE_NONFINITE, CODE_UNRESOLVED
from .._kernels.backlash import backlash
from .._solver.driveline_samples import deflection_and_force, observer_coefficients
from .._solver.driveline_members import shared_terms
from .._solver.driveline_stream import stream_driveline
from .._solver.member_devices import leaf_member_axes
from .sample_statistics import (accumulate, flag_message, init_sums, outputs, run_padded,
                                stiffness_between)

#: offset of the driveline engine's result codes in an ensemble's ``result`` variable (above the affine engine's)
DRIVELINE_RESULT_BASE = 128


def driveline_result_message(result: int) -> str:
    """The reason of an ensemble ``result`` code at or above ``DRIVELINE_RESULT_BASE``."""
    return flag_message(int(result) - DRIVELINE_RESULT_BASE, "driveline", {
        CODE_UNRESOLVED: "a redo did not finish in max_redo_steps sub-steps", CODE_NONFINITE: "non-finite state"})


class DrivelineObserver(eqx.Module):
    """Accumulates the ``member_statistics`` sums of Eq. 3 members over the samples ``start <= index < stop`` and
    keeps the states at the cycle starts ``start, start + spc, ...`` (the first ``n_poincare``)."""

    r3: jax.Array  # (B,) base radius of the loose gear [m]
    eta: jax.Array  # (B,) backlash [m]
    width: jax.Array  # (B,) backlash smoothing width [m]
    kgl: jax.Array  # (B,) pair stiffness [N/m]
    cg: jax.Array  # (B,) mesh damping [N s/m]
    h: jax.Array  # scalar: the sample spacing T_z / spc [s]
    stiffness: object  # the members' shared Eq. 8 (or constant) stiffness kernel
    damping_mode: str = eqx.field(static=True)
    # the window, traced (int32 scalars): a run with another transient or duration does not recompile
    start: jax.Array
    stop: jax.Array
    spc: int = eqx.field(static=True)
    n_poincare: int = eqx.field(static=True)

    def init(self, b: int) -> dict:
        acc = init_sums(b, self.n_poincare, 6)
        z = jnp.zeros(b)
        # the force integrals (int F dt, int F^2 dt from the run's start) at the window's start and end
        return dict(acc, q1_start=z, q2_start=z, q1_stop=z, q2_stop=z)

    def member_axes(self, acc: dict):
        """The member axis of this observer's array leaves and of ``acc``'s (for splitting across devices)."""
        mine = leaf_member_axes(self)
        return mine, {k: (1 if k == "poincare" else 0) for k in acc}

    def __call__(self, acc, y, e, k, index, is_sample):
        y, quad = y[:6], y[6:]
        count = is_sample & (index >= self.start) & (index < self.stop)
        d, f = deflection_and_force(self, y, e, k)
        integrals = {}
        for name, at in (("start", self.start), ("stop", self.stop)):
            hit = is_sample & (index == at)
            integrals[f"q1_{name}"] = jnp.where(hit, quad[0], acc[f"q1_{name}"])
            integrals[f"q2_{name}"] = jnp.where(hit, quad[1], acc[f"q2_{name}"])
        # between samples too (sample_statistics.accumulate): r3 psi3 and its rate are continuous, e_n constant
        # over a cycle; at an extreme of the deflection its rate is zero, so the mesh force is the elastic force
        k_at = stiffness_between(self.stiffness, index, self.h, self.spc)
        out = accumulate(acc, d, f, self.eta, jnp.stack(y, -1), count, index, start=self.start, spc=self.spc,
                         n_poincare=self.n_poincare, between=(self.r3 * y[2], self.r3 * y[5], e, k_at, self.h,
                                                              self._elastic), is_sample=is_sample)
        return dict(out, **integrals)

    def _elastic(self, d, k):
        return self.kgl * k * backlash(d, self.eta, self.width)


def driveline_member_statistics(models, transient_cycles: int, n_segments: int, cycles_per_segment: int, *,
                                samples_per_cycle: int, n_poincare: int = 0, rtol: float = 1e-8,
                                devices: int | None = None, **engine) -> dict:
    """The outputs of :func:`rattlejax.member_statistics` (``STAT_NAMES``, ``result``, ``finite``, ``poincare``)
    for ``B`` stacked Eq. 3 members from rest, by the driveline engine at relative tolerance ``rtol`` (its
    absolute tolerances scale with each member's state, :func:`rattlejax.solve_driveline_ensemble`), split across
    ``devices`` local devices (default all). ``engine``: further :func:`stream_driveline` settings. Host arrays
    ``(B,)`` (``poincare`` ``(B, n_poincare, 6)``)."""
    b, coef = observer_coefficients(models)
    spc = int(samples_per_cycle)
    window = n_segments * cycles_per_segment
    n_cycles = transient_cycles + 1 + window
    stiffness, _, period = shared_terms(models)
    obs = DrivelineObserver(*coef[:5], jnp.asarray(float(period) / spc), stiffness, coef[5],
                            jnp.asarray((transient_cycles + 1) * spc, jnp.int32),
                            jnp.asarray(n_cycles * spc, jnp.int32), spc, int(n_poincare))
    _, code, redone, _, grazed, _, acc = stream_driveline(models, jnp.zeros((b, 6)), n_cycles, obs, obs.init(b),
                                             samples_per_cycle=spc, rtol=rtol, devices=devices,
                                             force_integrals=True, **engine)
    out = outputs(acc, code, window * spc, n_poincare, result_base=DRIVELINE_RESULT_BASE, nonfinite=CODE_NONFINITE,
                  counters={"engine_redone_steps": redone, "engine_grazed_steps": grazed})
    out.update(force_time_averages(acc, window * float(period)))
    return out


def force_time_averages(acc: dict, span: float) -> dict:
    """``force_mean`` and ``force_rms`` as time averages over the window (length ``span``): from the force
    integrals the engine integrated with the state, by its own steps, at the window's ends. Why not the samples':
    a drive-flank impact here compresses the teeth by a fraction of a micrometre for less than a sample spacing
    (``T_z / 32``), and the samples' RMS of ``rattlejax.periodic_rattle_driveline()`` read 0.70, 1.90 and 1.86 N
    at ``clutch.c1`` = 0.09, 0.1 and 0.11 N m s/rad where the time average is 2.01, 2.25 and 2.51 N
    (``rattlejax.RattleObjective``, diffrax at rtol 1e-10; ``tests/test_driveline_ensemble.py``)."""
    a = {k: np.asarray(acc[k]) for k in ("q1_start", "q2_start", "q1_stop", "q2_stop")}
    mean_sq = (a["q2_stop"] - a["q2_start"]) / span
    return {"force_mean": (a["q1_stop"] - a["q1_start"]) / span, "force_rms": np.sqrt(np.maximum(mean_sq, 0.0))}


def driveline_chunk(models, transient_cycles: int, n_segments: int, cycles_per_segment: int, *,
                    samples_per_cycle: int, n_poincare: int, width: int, rtol: float, on_group=None,
                    devices: int | None = None) -> dict:
    """:func:`driveline_member_statistics` for stacked members, in batches padded to ``width`` members (copies of
    the last; one compiled shape per run). Returns host arrays in the members' order."""
    out: dict = {}
    b = int(np.shape(models.params.inertia1)[0])
    run_padded(models, np.arange(b), width, lambda batch: driveline_member_statistics(
        batch, transient_cycles, n_segments, cycles_per_segment, samples_per_cycle=samples_per_cycle,
        n_poincare=n_poincare, rtol=rtol, devices=devices), out, on_group=on_group)
    return out


__all__ = ["DRIVELINE_RESULT_BASE", "DrivelineObserver", "driveline_chunk", "driveline_member_statistics",
           "driveline_result_message"]
