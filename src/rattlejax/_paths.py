"""Physical parameters addressed by dotted paths (``"zeta"``, ``"clutch.k1"``, ``"params.engine.speed"``).

Sweeps, gradients, study files and ``--set`` overrides all name parameters this way. A path is resolved on the
model first and then, for the drivelines, inside ``model.params``, so ``"clutch.k1"`` and
``"params.clutch.k1"`` name the same leaf. Only scalar array leaves can be set (they are the physics; tooth
counts and other structure are static fields and recompile).
"""

from __future__ import annotations

import difflib

import equinox as eqx
import jax.numpy as jnp
import numpy as np


def _walk(obj, parts):
    for part in parts:
        obj = getattr(obj, part)
    return obj


def scalar_paths(model) -> list[str]:
    """Every settable path of ``model``: dotted names of its scalar (0-d) array leaves."""
    out = []

    def visit(obj, prefix):
        if isinstance(obj, eqx.Module):
            for name in obj.__dataclass_fields__:
                child = getattr(obj, name, None)
                visit(child, f"{prefix}{name}.")
        elif eqx.is_array(obj) and jnp.ndim(obj) == 0:
            out.append(prefix[:-1])

    visit(model, "")
    short = [p[len("params."):] for p in out if p.startswith("params.")]
    return short + [p for p in out if not p.startswith("params.")]


def _resolve(model, path: str) -> tuple[str, ...]:
    if not isinstance(path, str) or not path:
        raise ValueError(f"parameter path = {path!r} must be a dotted name such as 'zeta' or 'clutch.k1'")
    parts = tuple(path.split("."))
    for candidate in (parts, ("params",) + parts):
        try:
            leaf = _walk(model, candidate)
        except AttributeError:
            continue
        if eqx.is_array(leaf) and jnp.ndim(leaf) == 0:
            return candidate
        if candidate == parts:
            break
    valid = scalar_paths(model)
    near = difflib.get_close_matches(path, valid, n=1)
    hint = f"; did you mean {near[0]!r}?" if near else ""
    raise ValueError(
        f"parameter {path!r} is not a scalar parameter of {type(model).__name__}{hint} (valid: {', '.join(valid)})"
    )


def get_path(model, path: str):
    """The value of the parameter at ``path``."""
    return _walk(model, _resolve(model, path))


def set_path(model, path: str, value):
    """A copy of ``model`` with the parameter at ``path`` replaced by ``value`` (may be a tracer)."""
    parts = _resolve(model, path)
    return eqx.tree_at(lambda m: _walk(m, parts), model, jnp.asarray(value, dtype=float))


def setter(path):
    """``(model, value) -> model`` for a path, or a callable passed through unchanged."""
    if callable(path):
        return path
    if not isinstance(path, str):
        raise ValueError(f"param = {path!r} must be a parameter path (e.g. 'eta') or a callable (model, value) -> model")

    def set_value(model, value):
        return set_path(model, path, value)

    return set_value


def check_tree(model) -> None:
    """Run the value checks of every module in ``model`` (``eqx.tree_at`` bypasses ``__check_init__``)."""

    def visit(obj):
        if isinstance(obj, eqx.Module):
            check = getattr(obj, "__check_init__", None)
            if check is not None:
                check()
            for name in obj.__dataclass_fields__:
                visit(getattr(obj, name, None))

    visit(model)


def check_points(model, params, points) -> None:
    """Validate ``model`` at every parameter point before anything is compiled: ``params`` is a sequence of
    paths (or ``(model, value) -> model`` callables), ``points`` an array of shape ``(n_points, len(params))``.
    Each point is set and its tree checked (:func:`check_tree`), so a bad grid value is reported with the
    parameter's own message (name, value, allowed range)."""
    setters = [setter(p) for p in params]
    for point in np.asarray(points, dtype=float).reshape(-1, len(setters)):
        m = model
        for set_value, v in zip(setters, point):
            m = set_value(m, v)
        check_tree(m)


def tooth_counts(model) -> tuple[int, int | None]:
    """``(z1, z2)`` of a model (``z2`` is ``None`` for Eq. 6 / Eq. 7, which do not carry it)."""
    return model.tooth_counts


def with_pitch(model, pitch):
    """A copy of ``model`` with its pitch deviations replaced (``None`` for error-free gears):
    :meth:`AbstractRattleModel.with_pitch`."""
    return model.with_pitch(pitch)
