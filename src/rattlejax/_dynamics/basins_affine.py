"""The members of :func:`rattlejax.basins` on the exact affine engine (Eq. 7): the same samples as the diffrax
path (``samples_per_cycle`` per mesh period over the window, the common section times), from each member's own
start, at rounding accuracy and without a step controller (issue 16: every ensemble path on the fast engine).

A member that starts at phase ``p`` (start time ``p T_e``) starts at mesh cycle ``c0 = p T_e / T_z``, which the
engine needs whole: the phases of a study must put every start on a mesh-cycle start (for the paper's case, with
12 mesh periods per excitation period, phases in twelfths), else :func:`basins` keeps diffrax and says why.
"""

from __future__ import annotations

import numpy as np

from .._ensembles.ensemble import stack_models
from .._solver.affine_samples import affine_sample_cycles


def phase_cycles(phases, cycles_per_exc: float) -> tuple[np.ndarray | None, str | None]:
    """The start cycle of each phase, ``(cycles, None)``, or ``(None, why)`` when a start is not a whole mesh
    cycle."""
    c = np.asarray(phases, dtype=float) * cycles_per_exc
    whole = np.round(c)
    if np.all(np.abs(c - whole) <= 1e-9 * np.maximum(1.0, np.abs(c))):
        return whole.astype(int), None
    bad = np.asarray(phases)[np.abs(c - whole) > 1e-9 * np.maximum(1.0, np.abs(c))]
    return None, (f"phases {bad.tolist()} do not start on a mesh cycle ({cycles_per_exc:g} mesh periods per "
                  f"excitation period); the affine engine starts members at cycle starts")


def affine_basin_members(model, y0, start_cycles, transient_cycles: int, n_cycles: int, spc: int, chunk: int):
    """Sample every member on the affine engine, by groups of one start cycle, in chunks of ``chunk`` members
    (each padded to the chunk: one compiled program for every chunk).

    Args:
        model: the Eq. 7 model (:class:`rattlejax.GearRattle1DOF`).
        y0: initial states ``(n_members, 2)``.
        start_cycles: each member's start cycle ``(n_members,)`` (ints, ``<= transient_cycles``).
        transient_cycles, n_cycles, spc: the section cycle, the window's cycles, samples per cycle.

    Returns:
        ``(ts, poincare, deflection, rate, code)`` as :func:`rattlejax._dynamics.basins._run_chunk` gives them:
        shapes ``(n, S)``, ``(n, n_cycles + 1, 2)``, ``(n, S)``, ``(n, S)``, ``(n,)`` with ``S = n_cycles spc + 1``
        (the rate of the deflection ``z + e`` is ``z'``: the pitch error is constant between cycle starts).
    """
    n = y0.shape[0]
    s = n_cycles * spc + 1
    ts, ys = np.full((n, s), np.nan), np.full((n, s, 2), np.nan)
    defl, code = np.full((n, s), np.nan), np.zeros(n, np.int32)
    size = min(chunk, n)
    stack = stack_models([model] * size)
    for c0 in np.unique(start_cycles):
        idx = np.flatnonzero(start_cycles == c0)
        for lo in range(0, idx.size, size):
            part = idx[lo : lo + size]
            rows = np.concatenate([part, np.full(size - part.size, part[-1])])  # padded with the last member
            out = affine_sample_cycles(stack, y0[rows], int(c0), transient_cycles - int(c0), n_cycles,
                                       samples_per_cycle=spc)
            k = part.size
            ts[part] = out["ts"][None, :]
            ys[part], defl[part], code[part] = out["ys"][:k], out["deflection"][:k], out["code"][:k]
    return ts, ys[:, ::spc], defl, ys[..., 1], code


__all__ = ["affine_basin_members", "phase_cycles"]
