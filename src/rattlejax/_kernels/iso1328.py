"""Single pitch tolerances of ISO 1328-1:2013 and the Gaussian pitch deviations they imply."""

from __future__ import annotations

import math

from .._validation import check_int, check_positive, check_range

#: The edition whose formula :func:`single_pitch_tolerance` implements.
ISO1328_EDITION = "ISO 1328-1:2013"
#: Default tolerance-to-sigma rule: the tolerance is ``3 sigma`` (99.73 % of teeth of a centred normal
#: process inside ``+- f_pT``), the usual capability reading of a tolerance (process capability ``Cp = 1``).
DEFAULT_SIGMAS_PER_TOLERANCE = 3.0


def _round_2013(value_um: float) -> float:
    """The 2013 edition's rounding: above 10 um to whole um, 5-10 um to 0.5 um, below 5 um to 0.1 um."""
    if value_um > 10.0:
        return float(round(value_um))
    if value_um >= 5.0:
        return round(value_um * 2.0) / 2.0
    return round(value_um, 1)


def single_pitch_tolerance(grade: int, module_mm: float, diameter_mm: float, *, rounded: bool = False) -> float:
    r"""Single pitch tolerance ``f_pT`` [um] of ISO 1328-1:2013 (clause 5.3.1, flank tolerance class ``A``):

    ``f_pT = (0.001 d + 0.4 m_n + 5) (sqrt 2)^(A - 5)``

    with reference diameter ``d`` and normal module ``m_n`` in mm. Valid (as the standard states) for classes
    1-11, ``0.5 <= m_n <= 70`` mm and ``5 <= d <= 15000`` mm. ``rounded`` applies the standard's rounding.
    Check the value against your copy of the standard before a release decision; the formula is the step
    factor ``sqrt 2`` per class applied to the class-5 value.
    """
    grade = check_int("ISO 1328 grade", grade, lower=1, upper=11)
    check_range("module_mm", module_mm, lower=0.5, upper=70.0, unit="mm")
    check_range("diameter_mm", diameter_mm, lower=5.0, upper=15000.0, unit="mm")
    value = (0.001 * diameter_mm + 0.4 * module_mm + 5.0) * math.sqrt(2.0) ** (grade - 5)
    return _round_2013(value) if rounded else value


def pitch_sigma(grade: int, module_mm: float, diameter_mm: float, *,
                sigmas_per_tolerance: float = DEFAULT_SIGMAS_PER_TOLERANCE) -> float:
    """Standard deviation [um] of a gear's single pitch deviations for an ISO 1328-1:2013 class:
    ``f_pT / sigmas_per_tolerance`` (default 3, see ``DEFAULT_SIGMAS_PER_TOLERANCE``)."""
    check_positive("sigmas_per_tolerance", sigmas_per_tolerance)
    return single_pitch_tolerance(grade, module_mm, diameter_mm) / sigmas_per_tolerance
