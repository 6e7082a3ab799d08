"""Spur gear pair geometry: profile-shifted external involute gears.

Formulas (ISO 21771 / standard textbook relations, e.g. Niemann-Winter Vol. II, KHK Gear Technical Reference):

- reference radius ``r_i = m z_i / 2``, base radius ``r_bi = r_i cos(alpha)``;
- working pressure angle (no-backlash mesh): ``inv(alpha_w) = inv(alpha) + 2 (x1 + x2) tan(alpha) / (z1 + z2)``,
  ``inv(a) = tan(a) - a``, solved by Newton's method;
- centre distance ``a_w = (r1 + r2) cos(alpha) / cos(alpha_w)``; centre-distance modification
  ``y = (a_w - a) / m``;
- tip shortening ``k = (x1 + x2) - y`` (>= 0), tip radius ``r_ai = r_i + m (h_a + x_i - k)``;
- transverse contact ratio
  ``eps_alpha = [sqrt(r_a1^2 - r_b1^2) + sqrt(r_a2^2 - r_b2^2) - a_w sin(alpha_w)] / (pi m cos(alpha))``.

All lengths in metres when the module is given in metres (the constructor takes millimetres for convenience,
see :meth:`SpurGearPair.from_mm`); angles in radians.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

from .._validation import check_int, finite_float


def involute(a: float) -> float:
    return math.tan(a) - a


def inverse_involute(value: float) -> float:
    """Solve ``tan(a) - a = value`` for ``a`` in ``[0, pi/2)`` (Newton, from Cheng's cube-root start)."""
    if value < 0:
        raise ValueError(f"involute value = {value!r} must be >= 0")
    if value == 0:
        return 0.0
    a = (3.0 * value) ** (1.0 / 3.0)  # inv(a) ~ a^3 / 3 for small a
    a = min(a, 1.5)
    for _ in range(60):
        f = math.tan(a) - a - value
        df = math.tan(a) ** 2
        step = f / df
        a -= step
        if abs(step) < 1e-15:
            break
    return a


@dataclasses.dataclass(frozen=True)
class SpurGearPair:
    """An external spur gear pair with profile shift, meshing without backlash on the working centre distance.

    Args:
        z1, z2: tooth numbers of pinion (driving) and wheel.
        module: normal module ``m`` [m].
        x1, x2: profile shift coefficients (default 0).
        pressure_angle: reference pressure angle ``alpha`` [rad] (default 20 deg).
        addendum: addendum coefficient ``h_a`` (default 1).

    Raises:
        ValueError: naming the parameter and the allowed range for invalid input, and for geometry that
            cannot mesh: contact ratio below 1, a tip circle inside the base circle, pointed teeth, or
            tip interference with the mating gear's root (involute undercut region).
    """

    z1: int
    z2: int
    module: float
    x1: float = 0.0
    x2: float = 0.0
    pressure_angle: float = math.radians(20.0)
    addendum: float = 1.0

    def __post_init__(self):
        check_int("z1", self.z1, lower=5)
        check_int("z2", self.z2, lower=5)
        m = finite_float("module", self.module)
        if m <= 0:
            raise ValueError(f"module = {m!r} is out of range: allowed module > 0 [m]")
        if m > 0.1:  # a module in millimetres given as metres builds a gear a thousand times too large, silently
            warnings.warn(f"module = {m!r} m is larger than 0.1 m (vehicle gears: 1e-3 to 1e-2 m): SpurGearPair takes "
                          f"metres (SpurGearPair.from_mm millimetres)", UserWarning, stacklevel=3)
        alpha = finite_float("pressure_angle", self.pressure_angle)
        if not (math.radians(5) <= alpha <= math.radians(35)):
            raise ValueError(
                f"pressure_angle = {math.degrees(alpha):.4g} deg is out of range: allowed 5 deg <= pressure_angle <= 35 deg"
            )
        for name in ("x1", "x2"):
            x = finite_float(name, getattr(self, name))
            if not (-1.0 <= x <= 1.5):
                raise ValueError(f"{name} = {x!r} is out of range: allowed -1 <= {name} <= 1.5")
        ha = finite_float("addendum", self.addendum)
        if not (0.5 <= ha <= 1.5):
            raise ValueError(f"addendum = {ha!r} is out of range: allowed 0.5 <= addendum <= 1.5")
        if self.x1 + self.x2 <= -0.5 * (self.z1 + self.z2) * involute(alpha) / math.tan(alpha):
            raise ValueError(f"x1 + x2 = {self.x1 + self.x2!r} is too negative: no working pressure angle exists")
        # geometry that cannot mesh
        for i, (ra, rb, x) in enumerate(((self.tip_radius1, self.base_radius1, self.x1), (self.tip_radius2, self.base_radius2, self.x2)), 1):
            if ra <= rb:
                raise ValueError(f"tip radius of gear {i} = {ra!r} m is inside its base radius {rb!r} m: increase x{i}")
            if self.tip_thickness(i) <= 0:
                raise ValueError(f"teeth of gear {i} are pointed (tip thickness <= 0): reduce x{i} = {x!r}")
        # interference: each tip must not reach beyond the interference point (tangent point of the base circle
        # of the mating gear) on the line of action
        line = self.centre_distance * math.sin(self.working_pressure_angle)
        g1 = math.sqrt(self.tip_radius1**2 - self.base_radius1**2)
        g2 = math.sqrt(self.tip_radius2**2 - self.base_radius2**2)
        if g1 > line or g2 > line:
            gear = 1 if g1 > line else 2
            raise ValueError(f"tip of gear {gear} interferes with the root of its mate: increase x{3 - gear} or the tooth numbers")
        eps = self.contact_ratio
        if eps < 1.0:
            raise ValueError(f"contact ratio eps_alpha = {eps:.4f} is out of range: allowed eps_alpha >= 1 (continuous mesh)")

    @classmethod
    def from_mm(cls, z1, z2, module_mm, x1=0.0, x2=0.0, pressure_angle_deg=20.0, addendum=1.0) -> "SpurGearPair":
        """Construct from the module in millimetres and the pressure angle in degrees."""
        mm = finite_float("module_mm", module_mm)
        if 0 < mm < 0.05:  # metres given as millimetres: a gear a thousand times too small, silently
            warnings.warn(f"module_mm = {mm!r} mm is below 0.05 mm (vehicle gears: 1 to 10 mm): from_mm takes "
                          f"millimetres (SpurGearPair metres)", UserWarning, stacklevel=2)
        return cls(z1, z2, mm * 1e-3, x1, x2, math.radians(pressure_angle_deg), addendum)

    # --- radii -------------------------------------------------------------------------------------------
    @property
    def ratio(self) -> float:
        """Gear ratio ``u = z2 / z1``."""
        return self.z2 / self.z1

    @property
    def reference_radius1(self) -> float:
        return 0.5 * self.module * self.z1

    @property
    def reference_radius2(self) -> float:
        return 0.5 * self.module * self.z2

    @property
    def base_radius1(self) -> float:
        return self.reference_radius1 * math.cos(self.pressure_angle)

    @property
    def base_radius2(self) -> float:
        return self.reference_radius2 * math.cos(self.pressure_angle)

    @property
    def base_pitch(self) -> float:
        """Base pitch ``p_b = pi m cos(alpha)`` [m]: the tooth spacing along the line of action."""
        return math.pi * self.module * math.cos(self.pressure_angle)

    @property
    def working_pressure_angle(self) -> float:
        a = self.pressure_angle
        value = involute(a) + 2.0 * (self.x1 + self.x2) * math.tan(a) / (self.z1 + self.z2)
        return inverse_involute(value)

    @property
    def reference_centre_distance(self) -> float:
        return self.reference_radius1 + self.reference_radius2

    @property
    def centre_distance(self) -> float:
        """Working centre distance ``a_w`` [m]."""
        return self.reference_centre_distance * math.cos(self.pressure_angle) / math.cos(self.working_pressure_angle)

    @property
    def centre_distance_modification(self) -> float:
        """``y = (a_w - a) / m``."""
        return (self.centre_distance - self.reference_centre_distance) / self.module

    @property
    def tip_shortening(self) -> float:
        """``k = x1 + x2 - y`` (>= 0), the addendum reduction that keeps the standard bottom clearance."""
        return max(0.0, self.x1 + self.x2 - self.centre_distance_modification)

    @property
    def tip_radius1(self) -> float:
        return self.reference_radius1 + self.module * (self.addendum + self.x1 - self.tip_shortening)

    @property
    def tip_radius2(self) -> float:
        return self.reference_radius2 + self.module * (self.addendum + self.x2 - self.tip_shortening)

    def tip_thickness(self, gear: int) -> float:
        """Transverse tooth thickness on the tip circle of gear 1 or 2 [m]."""
        z, x, r, ra = (
            (self.z1, self.x1, self.reference_radius1, self.tip_radius1)
            if gear == 1
            else (self.z2, self.x2, self.reference_radius2, self.tip_radius2)
        )
        a = self.pressure_angle
        s_ref = self.module * (0.5 * math.pi + 2.0 * x * math.tan(a))
        a_tip = math.acos(r * math.cos(a) / ra)
        return 2.0 * ra * (s_ref / (2.0 * r) + involute(a) - involute(a_tip))

    @property
    def contact_ratio(self) -> float:
        """Transverse contact ratio ``eps_alpha`` (length of the path of contact / base pitch)."""
        g1 = math.sqrt(self.tip_radius1**2 - self.base_radius1**2)
        g2 = math.sqrt(self.tip_radius2**2 - self.base_radius2**2)
        path = g1 + g2 - self.centre_distance * math.sin(self.working_pressure_angle)
        return path / self.base_pitch

    # --- timing ------------------------------------------------------------------------------------------
    def mesh_frequency(self, pinion_speed: float) -> float:
        """Tooth-mesh frequency [Hz] at pinion speed ``pinion_speed`` [rad/s]: ``z1 Omega / (2 pi)``."""
        return self.z1 * finite_float("pinion_speed", pinion_speed) / (2.0 * math.pi)

    def mesh_period(self, pinion_speed: float) -> float:
        """Mesh period ``T_z = 2 pi / (z1 Omega)`` [s]."""
        w = finite_float("pinion_speed", pinion_speed)
        if w <= 0:
            raise ValueError(f"pinion_speed = {w!r} is out of range: allowed pinion_speed > 0 [rad/s]")
        return 2.0 * math.pi / (self.z1 * w)

    def sato_stiffness(self, width: float = 0.0):
        """Eq. 8 stiffness for this pair; ``ValueError`` when ``eps_alpha >= 2`` (Eq. 8 assumes at most two pairs)."""
        from .stiffness import SatoStiffness

        eps = self.contact_ratio
        if not eps < 2.0:
            raise ValueError(
                f"contact ratio eps_alpha = {eps:.4f} is out of range for Eq. 8: allowed 1 <= eps_alpha < 2"
            )
        return SatoStiffness(eps, width)

    def summary(self) -> dict:
        """All derived quantities as a dict (SI units, angles in degrees)."""
        return {
            "z1": self.z1,
            "z2": self.z2,
            "module_m": self.module,
            "x1": self.x1,
            "x2": self.x2,
            "pressure_angle_deg": math.degrees(self.pressure_angle),
            "working_pressure_angle_deg": math.degrees(self.working_pressure_angle),
            "centre_distance_m": self.centre_distance,
            "base_radius1_m": self.base_radius1,
            "base_radius2_m": self.base_radius2,
            "tip_radius1_m": self.tip_radius1,
            "tip_radius2_m": self.tip_radius2,
            "contact_ratio": self.contact_ratio,
            "ratio": self.ratio,
        }
