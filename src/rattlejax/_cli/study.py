"""Study files: TOML in, a validated study out, before anything is compiled.

A study file has these tables (all optional but ``[model]``; see the files in ``rattlejax/studies/`` and
``rattlejax studies``)::

    [model]       type = "gear1dof" | "driveline3dof" | "driveline4dof";  preset = "paper_fig4" | "default"
    [parameters]  any scalar model parameter by path: zeta = 1e-3, "clutch.k1" = 8.741  (model units, SI)
    [pitch]       kind = "none" | "uniform" | "gaussian" | "iso"; pinion, wheel (bounds or sigmas);
                  grade, length_unit (iso: metres per model length unit, gear1dof only; drivelines are SI);
                  remove_mean, antithetic; seed
    [solver]      name, rtol, atol, max_steps, engine = "auto" | "diffrax" | "affine"
    [time]        transient, duration (in unit), unit = "excitation" | "mesh"
    [sweep]       grid = { eta = [..], zeta = {start, stop, num, log} }; realisations; chunk_size; store;
                  batch_width (members vectorised together; results do not depend on chunk_size or devices)
    [bifurcation] param, values, mode, transient_cycles, samples
    [lyapunov]    k, duration, transient, interval (excitation periods)
    [montecarlo]  n, level
    [orbits]      mode = "independent" | "continuation"; param, values (independent) or start, stop, step, diagram
                  (continuation); period, unit, guess, t0, transient, tol, max_iter, monodromy
    [basins]      x, y (initial values), components, phases (excitation periods), base_state, transient, window,
                  max_period, period_rtol, chunk, samples_per_cycle; lyapunov_members, lyapunov_duration,
                  lyapunov_rtols (the exponent per attractor; lyapunov_members = 0 skips it)
    [sensitivity] params, mode, fd_step; sweep_param, sweep_values; design_params, design_bounds, design_grid
    [output]      folder, format = "netcdf" | "zarr"

``--set section.key=value`` overrides any entry (the value is read as TOML: ``--set solver.rtol=1e-10``,
``--set 'sweep.grid.eta=[2, 8, 16]'``). Unknown keys, wrong types, values out of range (``RANGES``) and tables or
keys the command does not use (``COMMAND_KEYS``) are one-line errors naming the key, the value and what is allowed.
"""

from __future__ import annotations

import copy
import difflib
import math
import sys
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np

_NUM = (int, float)
_LIST = (list,)
_ANY_NUM_OR_RANGE = (list, dict, int, float)
#: key -> allowed python types, per table; ``None`` marks a free-form table (checked where it is used)
SCHEMA: dict[str, dict[str, tuple] | None] = {
    "study": {"name": (str,), "description": (str,), "command": (str,)},
    "model": {"type": (str,), "preset": (str,), "seed": (int,), "pitch_errors": (bool,), "pitch_sharing": (str,)},
    "parameters": None,
    "pitch": {"kind": (str,), "pinion": _NUM, "wheel": _NUM, "grade": (int,), "length_unit": _NUM,
              "sigmas_per_tolerance": _NUM, "remove_mean": (bool,), "antithetic": (bool,), "seed": (int,)},
    "solver": {"name": (str,), "rtol": _NUM, "atol": _NUM, "max_steps": (int,), "engine": (str,)},
    "time": {"transient": _NUM, "duration": _NUM, "unit": (str,), "samples_per_period": (int,)},
    "sweep": {"grid": (dict,), "realisations": (int,), "chunk_size": (int,), "store": (str,),
              "cycles_per_segment": (int,), "n_poincare": (int,), "memory_budget_mb": _NUM, "batch_width": (int,)},
    "bifurcation": {"param": (str,), "values": _ANY_NUM_OR_RANGE, "mode": (str,), "transient_cycles": (int,),
                    "samples": (int,)},
    "lyapunov": {"k": (int,), "duration": _NUM, "transient": _NUM, "interval": _NUM, "grid": (dict,), "store": (str,),
                 "chunk_size": (int,)},
    "montecarlo": {"n": (int,), "level": _NUM, "store": (str,), "chunk_size": (int,), "batch_width": (int,)},
    "sensitivity": {"params": _LIST, "mode": (str,), "fd_step": _NUM, "fd_tolerance": _NUM, "sweep_param": (str,),
                    "sweep_values": _ANY_NUM_OR_RANGE, "design_params": _LIST, "design_bounds": _LIST,
                    "design_grid": (int,), "max_iterations": (int,)},
    "orbits": {"mode": (str,), "param": (str,), "values": _ANY_NUM_OR_RANGE, "start": _NUM, "stop": _NUM,
               "step": _NUM, "diagram": (bool,), "period": _NUM, "unit": (str,), "guess": _LIST, "t0": _NUM,
               "transient": _NUM, "tol": _NUM, "max_iter": (int,), "monodromy": (str,)},
    "basins": {"x": _ANY_NUM_OR_RANGE, "y": _ANY_NUM_OR_RANGE, "components": _LIST, "phases": _ANY_NUM_OR_RANGE,
               "base_state": _LIST, "transient": _NUM, "window": _NUM, "max_period": (int,), "period_rtol": _NUM,
               "chunk": (int,), "samples_per_cycle": (int,), "lyapunov_members": (int,), "lyapunov_duration": _NUM,
               "lyapunov_rtols": _LIST},
    "output": {"folder": (str,), "format": (str,)},
}
_INF = float("inf")
_MAX_PERIODS = 1e5  # excitation (or mesh) periods: beyond, a run takes days (refused, not started)
_MAX_SEED = 2**63 - 1
#: (table, key) -> (lower, lower inclusive, upper, upper inclusive); every value must also be finite
RANGES = {
    ("model", "seed"): (0, True, _MAX_SEED, True),
    ("pitch", "seed"): (0, True, _MAX_SEED, True),
    ("pitch", "pinion"): (0, True, _INF, False), ("pitch", "wheel"): (0, True, _INF, False),
    # length_unit is a static deflection x_st = P_N / k_gl in metres (6e-6 for the default data; 1e-7 to 1e-4 for
    # real gear pairs): above 1 mm it is a length in another unit (6 for 6 um drew pitch errors a million times too
    # small, silently)
    ("pitch", "grade"): (1, True, 11, True), ("pitch", "length_unit"): (0, False, 1e-3, True),
    ("pitch", "sigmas_per_tolerance"): (0, False, _INF, False),
    ("solver", "rtol"): (0, False, 1, False), ("solver", "atol"): (0, False, _INF, False),
    ("solver", "max_steps"): (1, True, 2**31 - 1, True),
    ("time", "transient"): (0, True, _MAX_PERIODS, True), ("time", "duration"): (0, False, _MAX_PERIODS, True),
    ("time", "samples_per_period"): (2, True, 1e5, True),
    ("sweep", "realisations"): (0, True, 10**7, True), ("sweep", "chunk_size"): (1, True, 10**7, True),
    ("sweep", "cycles_per_segment"): (1, True, 10**4, True), ("sweep", "n_poincare"): (0, True, 10**6, True),
    ("sweep", "memory_budget_mb"): (0, False, _INF, False), ("sweep", "batch_width"): (1, True, 10**5, True),
    ("bifurcation", "transient_cycles"): (0, True, 10**7, True), ("bifurcation", "samples"): (2, True, 10**6, True),
    ("lyapunov", "k"): (1, True, 64, True), ("lyapunov", "chunk_size"): (1, True, 10**7, True), ("lyapunov", "duration"): (0, False, _MAX_PERIODS, True),
    ("lyapunov", "transient"): (0, True, _MAX_PERIODS, True), ("lyapunov", "interval"): (0, False, _MAX_PERIODS, True),
    ("montecarlo", "n"): (1, True, 10**7, True), ("montecarlo", "level"): (0, False, 1, False),
    ("montecarlo", "chunk_size"): (1, True, 10**7, True), ("montecarlo", "batch_width"): (1, True, 10**5, True),
    ("sensitivity", "fd_step"): (0, False, 1, False), ("sensitivity", "fd_tolerance"): (0, False, 1, True), ("sensitivity", "design_grid"): (2, True, 10**4, True),
    ("sensitivity", "max_iterations"): (1, True, 10**4, True),
    ("orbits", "period"): (0, False, _MAX_PERIODS, True), ("orbits", "step"): (0, False, _INF, False),
    ("orbits", "t0"): (-_INF, False, _INF, False), ("orbits", "transient"): (0, False, _MAX_PERIODS, True),
    ("orbits", "tol"): (0, False, 1, False), ("orbits", "max_iter"): (1, True, 1000, True),
    ("basins", "transient"): (0, False, _MAX_PERIODS, True), ("basins", "window"): (0, False, _MAX_PERIODS, True),
    ("basins", "max_period"): (1, True, 10**5, True), ("basins", "period_rtol"): (0, False, 1, False),
    ("basins", "chunk"): (1, True, 10**7, True), ("basins", "samples_per_cycle"): (2, True, 10**4, True),
    ("basins", "lyapunov_members"): (0, True, 10**4, True),
    ("basins", "lyapunov_duration"): (0, False, _MAX_PERIODS, True),
}
_COMMON = {"study": None, "model": None, "parameters": None, "solver": None, "output": None}
#: the tables (and, where a table is shared, the keys) each command reads; anything else is refused
COMMAND_KEYS = {
    "simulate": {**_COMMON, "time": ("transient", "duration", "unit", "samples_per_period")},
    "sweep": {**_COMMON, "pitch": None, "time": ("transient", "duration", "unit"), "sweep": None},
    "bifurcation": {**_COMMON, "bifurcation": None},
    "lyapunov": {**_COMMON, "lyapunov": None},
    "montecarlo": {**_COMMON, "pitch": None, "time": ("transient", "duration", "unit"), "montecarlo": None},
    "sensitivity": {**_COMMON, "time": ("transient", "duration"), "sensitivity": None},
    "orbits": {**_COMMON, "orbits": None},
    "basins": {**_COMMON, "basins": None},
}
#: keys that only one model type reads
MODEL_KEYS = {("model", "seed"): ("gear1dof",), ("model", "pitch_sharing"): ("gear1dof",)}
CHOICES = {
    ("model", "type"): ("gear1dof", "driveline3dof", "driveline4dof"),
    ("model", "preset"): ("paper_fig4", "default"),
    ("model", "pitch_sharing"): ("lumped", "per_pair"),
    ("pitch", "kind"): ("none", "uniform", "gaussian", "iso"),
    ("time", "unit"): ("excitation", "mesh"),
    ("bifurcation", "mode"): ("independent", "continuation"),
    ("sensitivity", "mode"): ("auto", "reverse", "forward"),
    ("output", "format"): ("netcdf", "zarr"),
    ("orbits", "mode"): ("independent", "continuation"),
    ("orbits", "unit"): ("excitation", "mesh", "time"),
    ("orbits", "monodromy"): ("variational", "jacfwd"),
}


class StudyError(ValueError):
    """A study file or override is invalid (the CLI prints it on one line and exits with code 2)."""


def _suggest(word: str, options) -> str:
    near = difflib.get_close_matches(word, list(options), n=1)
    return f" (did you mean {near[0]!r}?)" if near else ""


def builtin_studies() -> dict[str, str]:
    """``{name: TOML text}`` of the example study files shipped with the package."""
    folder = resources.files("rattlejax") / "studies"
    return {p.name[:-5]: p.read_text() for p in sorted(folder.iterdir(), key=lambda p: p.name) if p.name.endswith(".toml")}


def read_study(source: str | Path | None, default: str) -> tuple[dict, str]:
    """Parse a study: a path, the name of a built-in study, or ``None`` for ``default``. Returns the raw
    dict and a label."""
    studies = builtin_studies()
    if source is None:
        source = default
    if str(source) in studies:
        return tomllib.loads(studies[str(source)]), f"built-in study {source!r}"
    path = Path(source)
    if not path.exists():
        raise StudyError(f"study = {str(source)!r} is neither a file nor a built-in study{_suggest(str(source), studies)}"
                         f" (built-in: {', '.join(studies)})")
    try:
        return tomllib.loads(path.read_text()), str(path)
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"study file {path}: invalid TOML: {exc}") from None


def _parse_value(text: str, item: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError as exc:
        if not text.startswith(("{", "[", '"', "'")) and "=" not in text:
            return text  # a bare word is a string: --set model.type=driveline3dof, --set output.folder=/tmp/out
        # a table, a list or a quoted string TOML refused: say why, rather than later that a string has the wrong type
        why = str(exc).split(" (at ")[0]
        if "immutable namespace" in why or "overwrite" in why:
            why = "a key given twice"
        raise StudyError(f"--set {item!r}: the value {text!r} is not valid TOML ({why})") from None


def _unquote(key: str) -> str:
    return key[1:-1] if len(key) >= 2 and key[0] == key[-1] and key[0] in "\"'" else key


def apply_overrides(raw: dict, overrides: list[str]) -> dict:
    """``["section.key=value", ...]`` applied to a copy of ``raw`` (values parsed as TOML)."""
    data = copy.deepcopy(raw)
    for item in overrides or []:
        if "=" not in item:
            raise StudyError(f"--set {item!r}: expected section.key=value, e.g. --set solver.rtol=1e-10")
        key, value = item.split("=", 1)
        parts = key.strip().split(".")
        if len(parts) < 2:
            raise StudyError(f"--set {item!r}: the key needs a table, e.g. parameters.zeta or solver.rtol")
        if parts[0] not in SCHEMA:
            raise StudyError(f"--set {item!r}: unknown table {parts[0]!r}{_suggest(parts[0], SCHEMA)}; "
                             f"allowed: {', '.join(SCHEMA)}")
        # parameter paths contain dots themselves: parameters.clutch.k1 -> ["parameters", "clutch.k1"]
        if parts[0] in ("parameters",):
            parts = [parts[0], ".".join(parts[1:])]
        elif parts[0] == "sweep" and len(parts) > 2 and parts[1] == "grid":
            parts = ["sweep", "grid", ".".join(parts[2:])]
        # TOML's quoted form of a dotted key (sweep.grid."clutch.k1", as in the study files) names the same path
        parts[-1] = _unquote(parts[-1].strip())
        node = data
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = _parse_value(value.strip(), item)
    return data


def validate(data: dict) -> dict:
    """Check tables, keys, types and choices; return ``data`` with defaults filled in."""
    for table, body in data.items():
        if table not in SCHEMA:
            raise StudyError(f"unknown table [{table}]{_suggest(table, SCHEMA)}; allowed: {', '.join(SCHEMA)}")
        if not isinstance(body, dict):
            raise StudyError(f"[{table}] must be a table, got {type(body).__name__}")
        spec = SCHEMA[table]
        if spec is None:
            continue
        for key, value in body.items():
            if key not in spec:
                raise StudyError(f"unknown key {table}.{key}{_suggest(key, spec)}; allowed: {', '.join(spec)}")
            types = spec[key]
            ok = isinstance(value, types) and not (isinstance(value, bool) and bool not in types)
            if not ok:
                names = " or ".join(t.__name__ for t in types)
                raise StudyError(f"{table}.{key} = {value!r} has type {type(value).__name__}; expected {names}")
            if (table, key) in CHOICES and value not in CHOICES[(table, key)]:
                allowed = CHOICES[(table, key)]
                raise StudyError(f"{table}.{key} = {value!r} is not allowed{_suggest(value, allowed)}; "
                                 f"allowed: {', '.join(allowed)}")
            if (table, key) in RANGES:
                _check_range(f"{table}.{key}", value, *RANGES[(table, key)])
    for table, body in data.get("parameters", {}).items():
        if isinstance(body, dict):
            raise StudyError(f"parameters.{table} is a table; write dotted paths in quotes: \"{table}.<name>\" = value")
        if isinstance(body, bool) or not isinstance(body, _NUM):
            raise StudyError(f"parameters.{table} = {body!r} must be a number")
    if "model" not in data or "type" not in data["model"]:
        raise StudyError("the study needs [model] with type = \"gear1dof\", \"driveline3dof\" or \"driveline4dof\"")
    kind = data["model"]["type"]
    for (table, key), types in MODEL_KEYS.items():
        if key in data.get(table, {}) and kind not in types:
            raise StudyError(f"{table}.{key} = {data[table][key]!r} is not read by model.type = {kind!r}; "
                             f"allowed for model.type = {' or '.join(map(repr, types))} only")
    if data["model"].get("pitch_errors") is True and kind != "gear1dof":
        raise StudyError(f"model.pitch_errors = true is not available for model.type = {kind!r} (its preset has no "
                         f"pitch deviations; draw them with [pitch]): allowed model.pitch_errors = false")
    unit = data.get("pitch", {}).get("length_unit")
    if unit is not None and kind != "gear1dof":
        raise StudyError(f"pitch.length_unit = {unit!r} does not fit model.type = {kind!r}, which works in SI "
                         f"metres: leave pitch.length_unit out (it is read for model.type = 'gear1dof' only, "
                         f"where the default is x_st = {gear1dof_length_unit():.3g} m)")
    return data


def _check_range(name, value, lo, lo_incl, hi, hi_incl) -> None:
    v = float(value)
    ok = math.isfinite(v) and (v >= lo if lo_incl else v > lo) and (v <= hi if hi_incl else v < hi)
    if not ok:
        parts = []
        show = lambda b: str(b) if isinstance(b, int) else f"{b:g}"  # noqa: E731  (the seed's 2**63 - 1 in full)
        if lo > -_INF:
            parts.append(f"{name} {'>=' if lo_incl else '>'} {show(lo)}")
        if hi < _INF:
            parts.append(f"{name} {'<=' if hi_incl else '<'} {show(hi)}")
        allowed = " and ".join(parts) if parts else f"{name} finite"
        raise StudyError(f"{name} = {value!r} is out of range: allowed {allowed}" + ("" if math.isfinite(v) or parts
                                                                                   else ""))


def check_command_keys(data: dict, command: str) -> None:
    """Refuse tables and keys that ``command`` does not read (they would be silently ignored)."""
    allowed = COMMAND_KEYS.get(command)
    if allowed is None:
        return
    for table, body in data.items():
        if table not in allowed:
            raise StudyError(f"[{table}] is not used by the {command} command; allowed tables: {', '.join(allowed)}")
        keys = allowed[table]
        if keys is None or not isinstance(body, dict):
            continue
        for key in body:
            if key not in keys:
                raise StudyError(f"{table}.{key} is not used by the {command} command; allowed: {', '.join(keys)}")


def check_grid_against_parameters(data: dict, grid, table: str) -> None:
    """Refuse a grid path that ``[parameters]`` also sets: the grid's values would replace it without a word."""
    both = [path for path in grid if path in data.get("parameters", {})]
    if both:
        path = both[0]
        raise StudyError(f"{table}.{path} and parameters.{path} both set {path!r}: the grid's values would replace "
                         f"parameters.{path} = {data['parameters'][path]!r}; remove one of them")


def check_param_against_parameters(data: dict, path: str, key: str, start=None) -> None:
    """Refuse a swept parameter (``key = path``) that ``[parameters]`` also sets: the sweep would replace it. A
    continuation that starts from the ``[parameters]`` value (``start``) continues the study's point: allowed."""
    if not isinstance(path, str) or path not in data.get("parameters", {}):
        return
    held = data["parameters"][path]
    if start is not None and isinstance(held, (int, float)) and math.isclose(start, held, rel_tol=1e-12):
        return
    then = f" (or start the continuation at it, {start!r} now)" if start is not None else ""
    raise StudyError(f"{key} = {path!r} and parameters.{path} both set {path!r}: the swept values would replace "
                     f"parameters.{path} = {held!r}; remove one of them{then}")


def quick_subset(values: np.ndarray, n: int) -> np.ndarray:
    """``--quick``'s share of a value list: at most ``n`` values spread over it, its first and last among them (so a
    quick run still reaches both ends of a range)."""
    return values[quick_indices(values.size, n)]


def quick_indices(size: int, n: int) -> np.ndarray:
    """The indices :func:`quick_subset` keeps of ``size`` values (for lists that go with the values, row by row)."""
    return np.unique(np.round(np.linspace(0, size - 1, min(n, size))).astype(int))


def values_of(spec, name: str, *, distinct: bool = True) -> np.ndarray:
    """A list of numbers, or ``{start, stop, num[, log]}`` -> a 1-d array (``distinct``: no value twice)."""
    if isinstance(spec, dict):
        unknown = set(spec) - {"start", "stop", "num", "log"}
        if unknown or not {"start", "stop", "num"} <= set(spec):
            # TOML reads an unquoted dotted key (clutch.hysteresis = [...]) as a nested table
            hint = (f"; a dotted parameter path must be quoted in TOML, e.g. \"{name.rsplit('.', 1)[-1]}."
                    f"{next(iter(spec))}\" = [...]" if spec and all(isinstance(v, (list, dict)) for v in spec.values())
                    else "")
            extra = f" (unknown key {', '.join(sorted(unknown))})" if unknown and not hint else ""
            raise StudyError(f"{name} = {spec!r}: a range needs start, stop, num (and optionally log = true)"
                             f"{extra}{hint}")
        for key in ("start", "stop"):
            if isinstance(spec[key], bool) or not isinstance(spec[key], _NUM) or not math.isfinite(spec[key]):
                raise StudyError(f"{name}.{key} = {spec[key]!r} is out of range: allowed a finite number")
        num = spec["num"]
        if isinstance(num, bool) or not isinstance(num, int) or not 1 <= num <= 10**6:
            raise StudyError(f"{name}.num = {num!r} is out of range: allowed an integer 1 <= {name}.num <= 1000000")
        if not isinstance(spec.get("log", False), bool):
            raise StudyError(f"{name}.log = {spec['log']!r} has type {type(spec['log']).__name__}; expected bool")
        if num == 1 and spec["start"] != spec["stop"]:
            # linspace would keep start and drop stop without a word
            raise StudyError(f"{name} = {spec!r} has one value between two ends: allowed num >= 2, or one value as "
                             f"a list ({name} = [{spec['start']!r}])")
        if num > 1 and spec["start"] == spec["stop"]:
            raise StudyError(f"{name} = {spec!r} repeats {spec['start']!r} {num} times: allowed start != stop "
                             f"when num > 1")
        if spec.get("log", False):
            if spec["start"] <= 0 or spec["stop"] <= 0:
                raise StudyError(f"{name}: a log range needs start > 0 and stop > 0, got {spec!r}")
            return np.geomspace(spec["start"], spec["stop"], num)
        return np.linspace(spec["start"], spec["stop"], num)
    if isinstance(spec, bool) or (isinstance(spec, list) and any(isinstance(v, bool) or not isinstance(v, _NUM)
                                                                 for v in spec)):
        raise StudyError(f"{name} = {spec!r} must be a non-empty list of finite numbers or a range table")
    arr = np.atleast_1d(np.asarray(spec, dtype=float))
    if arr.ndim != 1 or arr.size == 0 or not np.all(np.isfinite(arr)):
        raise StudyError(f"{name} = {spec!r} must be a non-empty list of finite numbers or a range table")
    if distinct and np.unique(arr).size != arr.size:
        dup = sorted({float(v) for v in arr if np.sum(arr == v) > 1})
        raise StudyError(f"{name} = {spec!r} repeats {', '.join(f'{v:g}' for v in dup)}: allowed distinct values")
    return arr


def build_model(data: dict):
    """The model of a validated study: preset, then ``[parameters]`` (each path checked, with suggestions)."""
    from .._models.driveline_defaults import default_driveline
    from .._models.gear_model import GearRattle1DOF
    from .._paths import check_tree, set_path

    m = data["model"]
    kind = m["type"]
    preset = m.get("preset", "paper_fig4" if kind == "gear1dof" else "default")
    if kind == "gear1dof":
        if preset != "paper_fig4":
            raise StudyError(f"model.preset = {preset!r} is not a gear1dof preset; allowed: paper_fig4")
        model = GearRattle1DOF.paper_fig4(seed=m.get("seed", 0), pitch_errors=m.get("pitch_errors", True),
                                          pitch_sharing=m.get("pitch_sharing", "lumped"))
    else:
        if preset != "default":
            raise StudyError(f"model.preset = {preset!r} is not a driveline preset; allowed: default")
        model = default_driveline(relative=kind == "driveline3dof")
    preset_model = model
    params = data.get("parameters", {})
    for path, value in params.items():
        try:
            model = set_path(model, path, value)
        except ValueError as exc:
            raise StudyError(f"parameters: {exc}") from None
    try:
        check_tree(model)
    except ValueError as exc:
        raise StudyError(f"{_offending_paths(preset_model, params)}: {exc}") from None
    return model


def _offending_paths(model, params) -> str:
    """``parameters.<path> = value`` of the paths that fail the checks on their own (else all of them), so an
    error names the key the user wrote, not only the physics symbol (``k_c1``) of the failing check."""
    from .._paths import check_tree, set_path

    def fails(path, value):
        try:
            check_tree(set_path(model, path, value))
        except ValueError:
            return True
        return False

    bad = [p for p, v in params.items() if fails(p, v)] or list(params)
    return ", ".join(f"parameters.{p} = {params[p]!r}" for p in bad) if bad else "parameters"


def gear1dof_length_unit() -> float:
    """Metres per Eq. 7 length unit: ``x_st = P_N / k_gl`` of the default driveline data (6e-6 m)."""
    from .._models.driveline_defaults import DEFAULT_NOMINAL_LOAD, default_driveline_parameters

    return float(DEFAULT_NOMINAL_LOAD / default_driveline_parameters().pair_stiffness)


def build_sampler(data: dict, model):
    """The study's :class:`rattlejax.PitchSampler` (``None`` for ``kind = "none"`` or no ``[pitch]``)."""
    from .._ensembles.ensemble import PitchSampler
    from .._models.gear_model import default_gear_pair
    from .._kernels.iso1328 import DEFAULT_SIGMAS_PER_TOLERANCE
    from .._ensembles.montecarlo import iso_pitch_sampler
    from .._paths import tooth_counts

    p = data.get("pitch", {})
    kind = p.get("kind", "none")
    if kind == "none":
        return None
    # a key of another kind was ignored without a word (pitch.pinion under kind = "iso" ran the ISO sigma); a
    # warning, not a refusal: --set pitch.kind=uniform on the ISO study cannot remove its pitch.grade
    applies = {"iso": ("grade", "length_unit", "sigmas_per_tolerance"), "uniform": ("pinion", "wheel"),
               "gaussian": ("pinion", "wheel")}
    for key in ("pinion", "wheel", "grade", "length_unit", "sigmas_per_tolerance"):
        if key in p and key not in applies.get(kind, ()):
            users = " or ".join(repr(k) for k, keys in applies.items() if key in keys)
            print(f"rattlejax: pitch.{key} = {p[key]!r} is not used with pitch.kind = {kind!r} (a key of kind "
                  f"{users}); ignored", file=sys.stderr)
    z1, z2 = tooth_counts(model)
    gear = default_gear_pair()
    z2 = z2 or gear.z2
    anti = p.get("antithetic", False)
    if kind == "iso":
        if "grade" not in p:
            raise StudyError("pitch.kind = \"iso\" needs pitch.grade (ISO 1328-1:2013 class 1-11)")
        default_unit = gear1dof_length_unit() if data["model"]["type"] == "gear1dof" else 1.0
        return iso_pitch_sampler(p["grade"], gear, length_unit=p.get("length_unit", default_unit),
                                 sigmas_per_tolerance=p.get("sigmas_per_tolerance", DEFAULT_SIGMAS_PER_TOLERANCE),
                                 remove_mean=p.get("remove_mean", True), antithetic=anti)
    for key in ("pinion", "wheel"):
        if key not in p:
            raise StudyError(f"pitch.kind = {kind!r} needs pitch.{key} (bound or standard deviation, model units)")
    return PitchSampler(kind, float(p["pinion"]), float(p["wheel"]), z2, remove_mean=p.get("remove_mean", False),
                        antithetic=anti)


def load(source, default: str, overrides=None) -> tuple[dict, object, str]:
    """Read, override, validate and build: ``(data, model, label)``; raises :class:`StudyError`."""
    raw, label = read_study(source, default)
    data = validate(apply_overrides(raw, overrides or []))
    return data, build_model(data), label
