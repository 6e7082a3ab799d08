"""Host-side data of a batch of Eq. 7 members for the per-member engine (:mod:`rattlejax._solver.member_engine`).

Every member may have its own ``zeta``, ``nu``, ``eta``, ``mean_force``, forcing ``amplitudes`` and ``phases``,
pitch deviations and initial state; the stiffness (its contact ratio fixes the kink phases), the tooth count
``z1``, the cylinder count and the damping mode are shared (they fix the common mesh-cycle grid, see
:mod:`rattlejax._solver.member_tables`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .affine_engine import batch_members
from .._kernels.stiffness import ConstantStiffness, SatoStiffness


def forcing_period_cycles(z1: int, cylinders: int) -> int:
    """Mesh cycles after which the forcing repeats (the excitation period ``2 z1 / N_e`` mesh periods, made whole)."""
    return 2 * int(z1) // math.gcd(2 * int(z1), int(cylinders))


@dataclasses.dataclass(frozen=True)
class MemberSetup:
    """Per-member arrays ``(b,)`` (``amps``, ``phases`` ``(b, L)``; ``pinion`` ``(b, z1)``, ``wheel`` ``(b, z2)`` or
    None) and the shared ``stiffness``, ``z1``, ``cylinders``, ``gap_damping``."""

    b: int
    single: bool
    eta: np.ndarray
    zeta: np.ndarray
    nu: np.ndarray
    mean: np.ndarray
    amps: np.ndarray
    phases: np.ndarray
    stiffness: object
    gap_damping: bool
    pinion: np.ndarray | None
    wheel: np.ndarray | None
    cylinders: int
    z1: int

    @property
    def period(self) -> np.ndarray:
        """Mesh periods ``T_z = 2 pi / nu`` ``(b,)`` (model time)."""
        return 2.0 * np.pi / self.nu

    @property
    def omega_cycle(self) -> np.ndarray:
        """Harmonic frequencies ``l Omega`` ``(L,)`` in rad per mesh cycle, shared: ``Omega = pi N_e / z1``."""
        return np.pi * self.cylinders / self.z1 * np.arange(1, self.amps.shape[1] + 1)

    @property
    def p(self) -> int:
        return forcing_period_cycles(self.z1, self.cylinders)

    def weights(self) -> np.ndarray:
        """Forcing weights of the response series ``Q_0, Q_s1, Q_c1, ...`` per cycle ``n mod p``, ``(p, b, 1 + 2 L)``:
        ``B0``, ``B_l cos(l Omega n + phi_l)``, ``B_l sin(l Omega n + phi_l)``."""
        n = np.arange(self.p)
        psi = self.omega_cycle[None, None, :] * n[:, None, None] + self.phases[None]  # (p, b, L)
        w = np.stack([self.amps[None] * np.cos(psi), self.amps[None] * np.sin(psi)], -1).reshape(psi.shape[:2] + (-1,))
        return np.concatenate([np.broadcast_to(self.mean[None, :, None], (self.p, self.b, 1)), w], -1)

    def errors(self, n_cycles: int) -> np.ndarray:
        """Transmission error ``e_n`` per cycle and member, ``(n_cycles, b)``."""
        if self.pinion is None:
            return np.zeros((n_cycles, self.b))
        n = np.arange(n_cycles)
        return (self.pinion[:, n % self.pinion.shape[1]] - self.wheel[:, n % self.wheel.shape[1]]).T


def pad_setup(st: MemberSetup, b_pad: int) -> MemberSetup:
    """``st`` padded to ``b_pad`` members by copies of its last member (to split a batch into equal shares)."""
    idx = np.minimum(np.arange(b_pad), st.b - 1)
    per = {f.name: getattr(st, f.name)[idx] for f in dataclasses.fields(st)
           if isinstance(getattr(st, f.name), np.ndarray)}  # the per-member arrays (b, ...)
    return dataclasses.replace(st, b=int(b_pad), **per)


def _per_member(name, value, b, trailing=()):
    a = np.asarray(value, dtype=np.float64)
    try:
        if a.ndim == len(trailing):
            return np.broadcast_to(a, (b,) + a.shape).copy()
        return np.broadcast_to(a, (b,) + a.shape[1:]).copy()
    except ValueError:
        raise ValueError(f"{name} has shape {a.shape}: expected a leading member axis of {b}") from None


def _shared(name, value, b):
    a = np.asarray(value, dtype=np.float64)
    if a.ndim and a.shape[0] == b and b > 1 and not np.all(a == a[:1]):
        raise ValueError(f"solve_affine_members: all members must share {name} (it fixes the common mesh-cycle grid; "
                         f"got values from {a.min()} to {a.max()})")
    return float(a.reshape(-1)[0])


def member_setup(models) -> MemberSetup:
    """Validate ``models`` (a stacked or single :class:`rattlejax.GearRattle1DOF`) for the per-member engine and
    read its host data; raises ``ValueError`` naming the field when it is out of scope."""
    eta, single, b = batch_members(models, "solve_affine_members")
    stiff = models.stiffness
    if isinstance(stiff, SatoStiffness):
        stiff = SatoStiffness(_shared("stiffness eps_alpha", stiff.eps_alpha, b))
    else:
        stiff = ConstantStiffness(_shared("stiffness value", stiff.value, b))
    amps = np.asarray(models.amplitudes, dtype=np.float64)
    amps = amps.reshape((b, -1)) if (amps.ndim == 2 or (single and amps.ndim == 1)) else np.broadcast_to(
        amps.reshape(1, -1), (b, amps.size)).copy()
    if amps.ndim == 2 and amps.shape[0] != b:
        raise ValueError(f"amplitudes has shape {amps.shape}: expected ({b}, L)")
    phases = np.asarray(models.phases, dtype=np.float64)
    if phases.size == amps.size:
        phases = phases.reshape(amps.shape)
    elif phases.size == amps.shape[1]:
        phases = np.broadcast_to(phases.reshape(1, -1), amps.shape).copy()
    else:
        raise ValueError(f"phases has shape {phases.shape}: expected {amps.shape} like the amplitudes")
    nu = _per_member("nu", models.nu, b)
    zeta = _per_member("zeta", models.zeta, b)
    for name, a, low in (("nu", nu, 0.0), ("zeta", zeta, -np.inf)):
        if not np.all(np.isfinite(a)) or np.any(a <= low):
            raise ValueError(f"{name} must be finite{' and > 0' if low == 0 else ''}; got {a[~np.isfinite(a) | (a <= low)][:3]}")
    xp = xw = None
    if models.pitch is not None:
        xp = np.asarray(models.pitch.pinion, dtype=np.float64).reshape((b, -1))
        xw = np.asarray(models.pitch.wheel, dtype=np.float64).reshape((b, -1))
    return MemberSetup(b, single, eta, zeta, nu, _per_member("mean_force", models.mean_force, b), amps, phases,
                       stiff, models.damping_mode == "always", xp, xw, int(models.cylinders), int(models.z1))


__all__ = ["MemberSetup", "forcing_period_cycles", "member_setup", "pad_setup"]
