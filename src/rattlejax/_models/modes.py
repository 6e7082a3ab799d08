"""Natural frequencies and mode shapes of the driveline linearised in mesh contact."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # annotations only: driveline.py imports this module for its natural frequencies
    from .driveline import DrivelineParameters


@dataclasses.dataclass(frozen=True)
class Modes:
    """Linear modes of one clutch stage.

    Attributes:
        stage: clutch stage (1 or 2) whose stiffness and damping were used.
        frequencies_hz: undamped natural frequencies [Hz], ascending, shape ``(n_modes,)``.
        shapes: mass-normalised mode shapes in the model's coordinates, shape ``(n_dof, n_modes)``.
        coordinates: names of the coordinates (``phi1..phi4`` or ``psi1..psi3``).
    """

    stage: int
    frequencies_hz: np.ndarray
    shapes: np.ndarray
    coordinates: tuple[str, ...]


def _matrices(params: DrivelineParameters, stage: int, mesh_stiffness: str):
    p = params
    kc = float(p.clutch.k1 if stage == 1 else p.clutch.k2)
    ks = float(p.shaft_stiffness)
    kref = {"mean": float(p.stiffness.mean()), "single": 1.0}[mesh_stiffness]
    km = float(p.pair_stiffness) * kref
    r3, r4 = float(p.base_radius3), float(p.base_radius4)
    m = np.diag([float(p.inertia1), float(p.inertia2), float(p.inertia3), float(p.inertia4)])
    k = np.zeros((4, 4))
    for (i, j), kk in (((0, 1), kc), ((1, 2), ks)):
        k[i, i] += kk
        k[j, j] += kk
        k[i, j] -= kk
        k[j, i] -= kk
    g = np.array([0.0, 0.0, r3, -r4])  # x = g . phi
    k += km * np.outer(g, g)
    return m, k


def linear_modes(
    params: DrivelineParameters, *, stage: int = 1, coordinates: str = "relative", mesh_stiffness: str = "mean"
) -> Modes:
    """Undamped modes of Eq. 1 / Eq. 3 linearised in drive-flank contact.

    Method: the clutch is a linear spring of the chosen stage (``k_c1`` or ``k_c2``; hysteresis and damping
    left out), the mesh a linear spring ``k_gl k_ref`` along the line of action with ``k_ref`` the cycle-averaged
    Eq. 8 stiffness (``mesh_stiffness="mean"``, default) or one pair (``"single"``); the generalised symmetric
    eigenproblem ``K v = w^2 M v`` is solved. ``coordinates="absolute"`` gives the four modes of Eq. 1 (the first is
    the rigid-body rotation, 0 Hz); ``"relative"`` the three of Eq. 3 (rigid body eliminated).

    Returns:
        :class:`Modes` with frequencies in Hz.
    """
    if stage not in (1, 2):
        raise ValueError(f"stage = {stage!r} is not allowed: choose 1 or 2")
    if coordinates not in ("absolute", "relative"):
        raise ValueError(f"coordinates = {coordinates!r} is not allowed: choose 'absolute' or 'relative'")
    if mesh_stiffness not in ("mean", "single"):
        raise ValueError(f"mesh_stiffness = {mesh_stiffness!r} is not allowed: choose 'mean' or 'single'")
    m, k = _matrices(params, stage, mesh_stiffness)
    names = ("phi1", "phi2", "phi3", "phi4")
    if coordinates == "relative":
        # phi = T psi + (rigid body): psi1 = phi1 - phi2, psi2 = phi2 - phi3, psi3 = phi3 - u phi4; the
        # rigid-body direction is removed by the M-orthogonal complement (Eq. 3 is exactly this reduction)
        u = float(params.ratio)
        rigid = np.array([1.0, 1.0, 1.0, 1.0 / u])
        c = np.array([[1.0, -1.0, 0, 0], [0, 1.0, -1.0, 0], [0, 0, 1.0, -u]])
        # phi = A psi with c A = I and rigid^T M A = 0 (the motion is measured relative to the mass centre)
        basis = np.linalg.pinv(c)
        mr = m @ rigid
        basis = basis - np.outer(rigid, mr @ basis) / (rigid @ mr)
        m, k = basis.T @ m @ basis, basis.T @ k @ basis
        names = ("psi1", "psi2", "psi3")
    lm = np.linalg.cholesky(m)
    li = np.linalg.inv(lm)
    w2, v = np.linalg.eigh(li @ k @ li.T)
    w2 = np.clip(w2, 0.0, None)
    shapes = li.T @ v
    return Modes(stage=stage, frequencies_hz=np.sqrt(w2) / (2 * np.pi), shapes=shapes, coordinates=names)


def modes_table(params: DrivelineParameters, *, mesh_stiffness: str = "mean") -> str:
    """A printable table of the natural frequencies [Hz] of Eq. 3 for both clutch stages, with the dominant
    coordinate of each mode (largest mass-weighted participation)."""
    lines = [f"{'mode':>4}  {'stage 1 [Hz]':>12}  {'stage 2 [Hz]':>12}  dominant coordinate (stage 1)"]
    m1 = linear_modes(params, stage=1, mesh_stiffness=mesh_stiffness)
    m2 = linear_modes(params, stage=2, mesh_stiffness=mesh_stiffness)
    for i, (f1, f2) in enumerate(zip(m1.frequencies_hz, m2.frequencies_hz), 1):
        shape = np.abs(m1.shapes[:, i - 1])
        lines.append(f"{i:>4}  {f1:12.3f}  {f2:12.3f}  {m1.coordinates[int(np.argmax(shape))]}")
    lines.append(f"mesh frequency: {1.0 / float(params.mesh_period):.3f} Hz; "
                 f"first engine order: {float(params.engine.fundamental) / (2 * np.pi):.3f} Hz")
    return "\n".join(lines)
