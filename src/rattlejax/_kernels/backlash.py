"""Backlash (dead-zone) mesh function, Eq. 5 of the paper."""

from __future__ import annotations

from .smoothing import smooth_ramp, smooth_step
from .._typing import Array, ArrayLike, Float


def backlash(
    x: Float[ArrayLike, "..."],
    eta: Float[ArrayLike, "..."],
    width: Float[ArrayLike, "..."] = 0.0,
) -> Float[Array, "..."]:
    """Dead-zone mesh function ``F(x, eta)`` of Eq. 5.

    ``F = x`` for ``x > 0`` (drive-flank contact), ``0`` for ``-eta <= x <= 0`` (inside the gap),
    ``x + eta`` for ``x < -eta`` (back-flank contact). Written as ``ramp(x) - ramp(-x - eta)``, so the
    smoothed form (``width > 0``, see :func:`rattlejax.smooth_ramp`) rounds each kink over ``|x| < w/2``
    and ``|x + eta| < w/2`` and is exact elsewhere. Requires ``width <= eta`` so the two bands do not overlap.

    Args:
        x: relative displacement along the line of action (any unit; positive = drive flanks compressed).
        eta: backlash, same unit as ``x``, ``eta >= 0``.
        width: smoothing width, same unit; 0 (default) is the exact kernel.

    Returns:
        ``F`` with the broadcast shape of the inputs, same unit as ``x``.
    """
    return smooth_ramp(x, width) - smooth_ramp(-x - eta, width)


#: Where the mesh damper acts: ``"always"`` (the paper's proportional damping ``c_g x'``, also inside the gap)
#: or ``"contact"`` (only while a flank is in contact, e.g. Kahraman and Singh, J. Sound Vib. 142 (1990) 49-75).
DAMPING_MODES = ("always", "contact")


def contact_indicator(
    x: Float[ArrayLike, "..."],
    eta: Float[ArrayLike, "..."],
    width: Float[ArrayLike, "..."] = 0.0,
) -> Float[Array, "..."]:
    """``chi(x) = 1`` on either flank (``x > 0`` or ``x < -eta``), ``0`` inside the gap.

    Written as ``step(x) + step(-x - eta)`` with :func:`rattlejax.smooth_step`, so ``width > 0`` blends each
    edge over ``|x| < w/2`` and ``|x + eta| < w/2`` (C1) and the value is exact elsewhere; it is the derivative
    ``dF/dx`` of :func:`backlash` with the same width. Same unit convention as :func:`backlash`.
    """
    return smooth_step(x, width) + smooth_step(-x - eta, width)


def damping_factor(mode: str, x, eta, width=0.0):
    """Multiplier of the mesh damping force for a damping ``mode`` (see ``DAMPING_MODES``): 1, or ``chi(x)``."""
    if mode == "always":
        return 1.0
    return contact_indicator(x, eta, width)
