"""Shape and dtype aliases shared by the whole package (jaxtyping).

Batch axes, where present, are leading axes; the aliases below name the shape of a single member.
"""

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, Int

#: A real scalar (a 0-d array) inside traced code.
Scalar = Float[Array, ""]
#: Anything that converts to a real scalar: Python float, numpy scalar, 0-d array.
ScalarLike = Float[ArrayLike, ""]
#: State of a single-DOF model: ``(displacement, velocity)``.
State1DOF = Float[Array, "2"]
#: A generic ODE state vector.
State = Float[Array, " n_state"]
#: Save times of one solve.
Times = Float[Array, " n_save"]
#: Saved states of one solve.
States = Float[Array, "n_save n_state"]
#: Harmonic amplitudes / phases, one per harmonic.
Harmonics = Float[Array, " n_harmonics"]
#: Per-tooth pitch deviations of the pinion / wheel.
PinionTeeth = Float[Array, " z1"]
WheelTeeth = Float[Array, " z2"]


def float_leaf(value) -> Array:
    """A parameter leaf: ``value`` as a float array of the default float type, never weakly typed (a weakly
    typed default beside a value set by :func:`rattlejax.set_path` would make two compiled programs of one
    model structure)."""
    return jnp.asarray(value, dtype=float)


__all__ = [
    "Array",
    "ArrayLike",
    "Bool",
    "Float",
    "Int",
    "Scalar",
    "ScalarLike",
    "State1DOF",
    "State",
    "Times",
    "States",
    "Harmonics",
    "PinionTeeth",
    "WheelTeeth",
]
