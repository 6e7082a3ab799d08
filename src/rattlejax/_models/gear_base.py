"""What the single-mesh gear models (Eq. 6 in SI units, Eq. 7 dimensionless) share: state ``(x, x')`` along the
line of action, the pinion's ``z1`` teeth carrying the pitch deviations, and the pitch-sharing choice."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .._kernels.pitch import PitchDeviations
from .._kernels.stiffness import SatoStiffness
from .._validation import is_concrete
from .model_base import AbstractRattleModel


def check_pitch_sharing(sharing: str, stiffness, pitch) -> None:
    """``"per_pair"`` needs the double-contact zone of Eq. 8 and exact pitch errors (nothing to smooth)."""
    if sharing != "per_pair":
        return
    if not isinstance(stiffness, SatoStiffness):
        raise ValueError(
            f"pitch_sharing = 'per_pair' splits the double-contact zone of the Eq. 8 stiffness: stiffness must be a "
            f"SatoStiffness, got {type(stiffness).__name__} (use pitch_sharing = 'lumped')"
        )
    if pitch is not None and is_concrete(pitch.width) and float(jnp.max(pitch.width)) != 0.0:
        raise ValueError(
            f"pitch width = {float(jnp.max(pitch.width))!r} is not allowed with pitch_sharing = 'per_pair': allowed "
            "0 (each pair keeps its error while in mesh, the force has no jump to smooth; smooth the stiffness "
            "and the backlash instead)"
        )


class _AbstractGear(AbstractRattleModel):
    """Single-DOF gear model: one mesh, state ``y = (x, x')`` (``(z, z')`` for Eq. 7), the mesh deflection
    ``x + e(t)`` with the transmission error of :meth:`AbstractRattleModel.transmission_error` (its
    ``pitch_sharing``), pitch deviations on the pinion's ``z1`` teeth (the wheel is not carried: ``z2 = None``).
    Subclasses give the physics (:meth:`elastic_force`, :meth:`damping_force`, the vector field) and the units."""

    #: Pinion tooth number (static field of the subclasses).
    z1: eqx.AbstractVar[int]

    def __check_init__(self):
        # runs after the subclass's own checks (equinox calls them along the MRO)
        if self.pitch is not None:
            if not isinstance(self.pitch, PitchDeviations):
                raise ValueError(f"pitch = {self.pitch!r} must be a PitchDeviations or None")
            if self.pitch.z1 != self.z1:
                raise ValueError(f"pitch has {self.pitch.z1} pinion teeth but z1 = {self.z1}")
        check_pitch_sharing(self.pitch_sharing, self.stiffness, self.pitch)

    @property
    def tooth_counts(self):
        return self.z1, None

    def with_pitch(self, pitch):
        return eqx.tree_at(lambda m: m.pitch, self, pitch, is_leaf=lambda x: x is None)

    def mesh_deflection(self, t, y):
        return y[0] + self.transmission_error(t)

    def mesh_rate(self, t, y):
        return y[1]

    def mesh_force(self, t, y):
        """Dynamic mesh force, elastic + damping (in units of the nominal load for Eq. 7, N for Eq. 6)."""
        return self.elastic_force(t, y) + self.damping_force(t, y)
