"""Load sharing of pitch errors: each tooth pair in the double-contact zone with its own stiffness and error.

Today's (the paper's) model lumps the two pairs in contact into the one stiffness ``k(t)`` of Eq. 8 carrying the
error of the incoming pair over the whole mesh cycle (``pitch_sharing = "lumped"``, see
:class:`rattlejax.PitchDeviations`): the error jumps by ``e_n - e_{n-1}`` at full single-pair stiffness when
pair ``n`` enters mesh. With ``pitch_sharing = "per_pair"`` each pair carries its own share of ``k(t)``
(:meth:`rattlejax.SatoStiffness.pair_split`) and its own error, pair ``n`` the deviation
``e_n = x_p[n mod z1] - x_w[n mod z2]`` of its two teeth, with its own backlash dead zone:

``F_el = k_out(t) F(x + e_{n-1}, eta) + k_in(t) F(x + e_n, eta)``   (``n = n_in``, the incoming pair).

In the single-contact zone one share is 0 and the other 1, so the force is the lumped one there. A pair enters
and leaves with zero stiffness, so the force has no jump at the cycle boundaries (kinks only, at Eq. 8's
breakpoints): the exact form needs no ``jump_ts``, and the pitch deviations' smoothing width has nothing to
smooth. The smoothed form is the smoothed stiffness (``SatoStiffness.width``) and backlash
(``backlash_width``) with the same ramps as the lumped model. While both pairs touch the same flank the force
is ``k (x + e_eff)`` with the stiffness-weighted error ``e_eff = (k_out e_{n-1} + k_in e_n) / k``
(:func:`shared_error`), which moves from ``e_{n-1}`` to ``e_n`` across the double-contact zone instead of
jumping: the models report it as their transmission error.

Every kernel is branch-free: the non-smooth parts are :func:`rattlejax.smooth_ramp` /
:func:`rattlejax.smooth_step` (the "double where" there keeps gradients finite at ``width = 0``), and the only
division is by ``k >= 1``.
"""

from __future__ import annotations

import jax.numpy as jnp

from .backlash import backlash, contact_indicator
from .pitch import PitchDeviations
from .stiffness import SatoStiffness
from .._typing import Array, ArrayLike, Float

#: How pitch errors load the double-contact zone: ``"lumped"`` (the paper: one stiffness, the incoming pair's
#: error over the whole cycle) or ``"per_pair"`` (each pair its own stiffness share and error).
PITCH_SHARING = ("lumped", "per_pair")


def pair_mesh_terms(stiffness: SatoStiffness, pitch: PitchDeviations | None, t: Float[ArrayLike, ""],
               period: Float[ArrayLike, ""]):
    """``(k_out, k_in, e_out, e_in)`` at time ``t``: the two pairs' stiffness shares and errors.

    ``k_out, k_in`` from :meth:`rattlejax.SatoStiffness.pair_split`; ``e_in = e_n`` of the incoming pair
    ``n = n_in``, ``e_out = e_{n-1}`` of the outgoing one (both 0 for ``pitch = None``), in the unit of the
    pitch deviations. All scalars.
    """
    n_in, k_out, k_in = stiffness.pair_split(t, period)
    if pitch is None:
        zero = jnp.zeros_like(k_in)
        return k_out, k_in, zero, zero
    return k_out, k_in, pitch.pair_error(n_in - 1.0), pitch.pair_error(n_in)


def shared_backlash_force(x: Float[ArrayLike, "..."], k_out, k_in, e_out, e_in, eta, width=0.0) -> Float[Array, "..."]:
    """``k_out F(x + e_out, eta) + k_in F(x + e_in, eta)``: the elastic mesh force of two pairs in parallel,
    each with its own error and dead zone (:func:`rattlejax.backlash`, smoothed over ``width``).

    Units: ``x``, errors, ``eta``, ``width`` in one length unit; the result is in that unit times the single-pair
    stiffness (multiply by ``k_gl`` for a force)."""
    return k_out * backlash(x + e_out, eta, width) + k_in * backlash(x + e_in, eta, width)


def shared_error(k_out, k_in, e_out, e_in) -> Float[Array, "..."]:
    """Stiffness-weighted error ``(k_out e_out + k_in e_in) / (k_out + k_in)`` (``k >= 1``, never 0): the
    error that makes ``k F(x + e_eff)`` equal :func:`shared_backlash_force` while both pairs touch one flank."""
    return (k_out * e_out + k_in * e_in) / (k_out + k_in)


def shared_contact_factor(x, k_out, k_in, e_out, e_in, eta, width=0.0) -> Float[Array, "..."]:
    """Stiffness-weighted contact indicator ``(k_out chi(x + e_out) + k_in chi(x + e_in)) / k`` (in ``[0, 1]``):
    the multiplier of the mesh damping for ``damping_mode = "contact"`` (damping proportional to the stiffness
    in contact), :func:`rattlejax.contact_indicator` of each pair."""
    chi_out = contact_indicator(x + e_out, eta, width)
    chi_in = contact_indicator(x + e_in, eta, width)
    return (k_out * chi_out + k_in * chi_in) / (k_out + k_in)
