"""Input checks that run on concrete values before anything is traced or compiled.

Every check names the parameter, the offending value and the allowed range, and raises ``ValueError``.
Values that are JAX tracers (inside ``jit``/``vmap``/``grad``) are skipped: they were checked when the
concrete object was built, and a tracer has no value to check.
"""

from __future__ import annotations

import math

import jax
import numpy as np


def is_concrete(value) -> bool:
    """True when ``value`` holds numbers we can look at (not a tracer)."""
    leaves = jax.tree_util.tree_leaves(value)
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in leaves)


def _describe(arr: np.ndarray, bad: np.ndarray) -> str:
    if arr.ndim == 0:
        return repr(float(arr))
    idx = tuple(int(i) for i in np.argwhere(bad)[0])
    n_bad = int(bad.sum())
    more = f" ({n_bad} of {arr.size} entries out of range)" if n_bad > 1 else ""
    return f"{float(arr[idx])!r} at index {idx}{more}"


def check_range(
    name: str,
    value,
    *,
    lower: float | None = None,
    upper: float | None = None,
    lower_inclusive: bool = True,
    upper_inclusive: bool = True,
    unit: str = "",
) -> None:
    """Raise ``ValueError`` unless every entry of ``value`` is finite and inside the interval.

    The message has the form ``"zeta = -0.1 is out of range: allowed zeta > 0"``.
    """
    if not is_concrete(value):
        return
    if isinstance(value, (str, bytes)):  # numpy would read "1e-8" as a number, and the value fail later
        raise ValueError(f"{name} = {value!r} must be a number, not a string")
    arr = np.asarray(value, dtype=float)
    bad = ~np.isfinite(arr)
    if lower is not None:
        bad |= (arr < lower) if lower_inclusive else (arr <= lower)
    if upper is not None:
        bad |= (arr > upper) if upper_inclusive else (arr >= upper)
    if bad.any():
        parts = []
        if lower is not None:
            parts.append(f"{name} {'>=' if lower_inclusive else '>'} {lower:g}")
        if upper is not None:
            parts.append(f"{name} {'<=' if upper_inclusive else '<'} {upper:g}")
        allowed = " and ".join(parts) if parts else f"{name} finite"
        suffix = f" {unit}" if unit else ""
        # an inf or nan is refused by the finiteness test, not the bounds: say so (a TOML 1e400 reads as inf)
        finite = ", finite" if parts and not np.all(np.isfinite(arr[bad])) else ""
        raise ValueError(
            f"{name} = {_describe(arr, bad)}{suffix} is out of range: allowed {allowed}{suffix}{finite}"
        )


def check_positive(name: str, value, unit: str = "") -> None:
    check_range(name, value, lower=0.0, lower_inclusive=False, unit=unit)


def check_nonnegative(name: str, value, unit: str = "") -> None:
    check_range(name, value, lower=0.0, unit=unit)


def check_finite(name: str, value) -> None:
    check_range(name, value)


#: The bounds of each kind of :func:`check_fields` (keyword arguments of :func:`check_range`).
FIELD_KINDS = {
    "positive": {"lower": 0.0, "lower_inclusive": False},
    "nonnegative": {"lower": 0.0},
    "finite": {},
}


def check_fields(obj, names, *, kind: str | None = None, unit: str = "") -> None:
    """Range checks of the fields of ``obj`` (a module's ``__check_init__``), in the order given, each by
    :func:`check_range` (the message names the parameter, its value and the allowed range; tracers are skipped).

    ``names``: attribute names, all of one ``kind`` (``"positive"``, ``"nonnegative"`` or ``"finite"``) in
    ``unit``; or, without ``kind``, rows ``(attribute, kind, unit)`` or ``(attribute, kind, unit, label)`` for
    fields of different kinds (``label``: the parameter's printed name where it differs from the attribute,
    e.g. ``("k1", "positive", "N m/rad", "k_c1")``).
    """
    for row in names:
        if isinstance(row, str):
            if kind is None:
                raise TypeError(f"check_fields: field {row!r} needs a kind (kind=... or a row (name, kind, unit))")
            row = (row, kind, unit)
        attr, row_kind, row_unit, *label = row
        if row_kind not in FIELD_KINDS:
            raise TypeError(f"check_fields: kind = {row_kind!r} is not one of {sorted(FIELD_KINDS)}")
        check_range(label[0] if label else attr, getattr(obj, attr), unit=row_unit, **FIELD_KINDS[row_kind])


def check_width(name: str, width, gap, unit: str = "") -> None:
    """A smoothing width may not exceed the smallest gap it smooths: ``0 <= width <= min(gap)`` (skipped for
    tracers; the width's own sign is checked by :func:`check_fields`)."""
    if is_concrete((width, gap)):
        check_range(name, width, upper=float(np.min(np.asarray(gap, dtype=float))), unit=unit)


def check_backlash_below_pitch(name: str, backlash, base_radius, z1: int, radius_name: str) -> None:
    """A backlash is a fraction of a tooth: it must be smaller than the base pitch ``2 pi r_b / z1`` [m] (a wider
    gap would let the teeth pass through each other). Catches lengths given in mm or um where metres are meant
    (skipped for tracers)."""
    if not is_concrete((backlash, base_radius)):
        return
    gap = np.asarray(backlash, dtype=float)
    pitch = 2.0 * np.pi * np.asarray(base_radius, dtype=float) / z1
    bad = gap >= pitch
    if bad.any():
        value = float(np.broadcast_to(gap, bad.shape)[bad][0])
        p = float(np.min(pitch))
        raise ValueError(f"{name} = {value!r} m is out of range: allowed {name} < the base pitch 2 pi {radius_name} / "
                         f"z1 = {p:.4g} m (a tooth's pitch; lengths are in metres: 0.1 mm is 1e-4)")


def check_int(name: str, value, *, lower: int | None = None, upper: int | None = None) -> int:
    """Return ``value`` as ``int`` or raise ``ValueError`` naming the parameter."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise ValueError(f"{name} = {value!r} must be an integer")
    value = int(value)
    if (lower is not None and value < lower) or (upper is not None and value > upper):
        lo = "-inf" if lower is None else str(lower)
        hi = "inf" if upper is None else str(upper)
        raise ValueError(f"{name} = {value} is out of range: allowed {lo} <= {name} <= {hi}")
    return value


def check_choice(name: str, value, choices) -> None:
    if value not in choices:
        import difflib

        close = difflib.get_close_matches(str(value), [str(c) for c in choices], n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(
            f"{name} = {value!r} is not allowed: choose one of {sorted(map(str, choices))}{hint}"
        )


def finite_float(name: str, value) -> float:
    """Convert a host scalar to float, naming the parameter on failure (a string is refused, not parsed)."""
    if isinstance(value, (str, bytes)):
        raise ValueError(f"{name} = {value!r} must be a real number, not a string")
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r} must be a real number") from None
    if not math.isfinite(out):
        raise ValueError(f"{name} = {out!r} must be finite")
    return out


def host_memory_bytes() -> float:
    """Physical memory of this host in bytes (8 GiB where the platform does not say): the budget that the memory
    checks before a run compare against (a run may use half of it)."""
    import os

    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 8.0 * 2**30


def check_writable_folder(name: str, path) -> None:
    """``path`` can be a folder we create and write into: not an existing file, not below a file, and its nearest
    existing ancestor writable. Checked before any compute; nothing is created. Raises ``ValueError`` naming
    ``name`` (e.g. ``"--out"``, ``"store"``)."""
    import os
    from pathlib import Path

    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{name} = {str(path)!r} is an existing file: allowed a folder (new or existing)")
    probe = path
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise ValueError(f"{name} = {str(path)!r} lies under the file {str(probe)!r}: allowed a writable folder path")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ValueError(f"{name} = {str(path)!r} is not writable ({str(probe)!r} is read-only): allowed a writable folder")
