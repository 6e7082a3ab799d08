"""Every code block of the README and of the documentation site runs as written, at a reduced size.

Python blocks (```python) run each in a fresh process in a scratch folder after textual reductions of their sizes (periods, members,
iterations), listed per block in ``PYTHON``; a reduction that no longer matches fails, so the list cannot drift
from the pages. A block that appears on several pages (the first solve is on the front page and in Getting
started) runs once. Shell blocks (```bash) are split into commands: each ``rattlejax`` command runs as written
plus ``--quick`` where the command takes it (a small version of the same study); each other command is named in
``SHELL_NOT_RUN`` with the reason (``.ci/run`` itself installs, runs the suite, the notebooks and the strict site
build; benchmark and figure scripts take minutes to an hour and write the committed results). Text blocks that
show a ``$ command`` and its output are run and the output compared.

Running the blocks takes minutes (each compiles its own solves), so it is kept out of the suite's time budget like
the notebooks: ``.ci/run`` runs it with ``RATTLEJAX_RUN_DOCS=1``; the coverage checks always run.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "site-docs").rglob("*.md"))]
RUN = os.environ.get("RATTLEJAX_RUN_DOCS") == "1"
needs_run = pytest.mark.skipif(not RUN, reason=".ci/run runs the documentation blocks after the suite")

# (a line that identifies the block, [(text, reduced text), ...]); an empty list: the block runs unchanged
PYTHON: list[tuple[str, list[tuple[str, str]]]] = [
    ("print(jax.local_device_count())   # 2 on a CPU", []),
    ('print(lm.engine, lm.exponents[..., 0])    # "driveline"; 1/s, shape (2, 2)', [("duration=40", "duration=10")]),
    ("met = rj.solution_metrics(sol)                         # impact class", [
        ("rj.solve(model, 20,", "rj.solve(model, 3,"), ("save_from=10)", "save_from=1)")]),
    ("force = sol.mesh_force()                               # dynamic mesh force / nominal load, shape (4000,)\n"
     "print(sol.success, int(sol.num_steps)", [("rj.solve(model, 20,", "rj.solve(model, 3,"),
                                                ("save_from=10)", "save_from=1)")]),
    ("model = rj.default_driveline()  ", [("rj.solve(model, 20, unit=\"excitation\", save=10 * 2048, save_from=10",
                                           "rj.solve(model, 3, unit=\"excitation\", save=2048, save_from=2")]),
    ("store=\"my-sweep\",", [("realisations=100", "realisations=2"),
                             ("transient=10, duration=20", "transient=1, duration=1")]),
    # one process stands in for the cluster (tests/test_ensemble.py runs two over loopback)
    ("jax.distributed.initialize()", [
        ("jax.distributed.initialize()", "jax.distributed.initialize(\"localhost:18765\", num_processes=1, process_id=0)"),
        ("realisations=1000,", "realisations=2, transient=1, duration=1,"), ("\"/shared/my-sweep\"", "\"my-sweep\"")]),
    ("r = rj.solve_affine(batch, 1, unit=\"excitation\")", []),
    ("bd = rj.bifurcation_diagram(m, \"eta\", etas", [
        ("np.linspace(1.0, 25.0, 5)", "np.linspace(1.0, 25.0, 2)"), ("transient_cycles=48", "transient_cycles=4"),
        ("n_samples=48", "n_samples=4"), ("np.geomspace(1e-3, 1e-1, 3)", "np.geomspace(1e-3, 1e-1, 2)"),
        ("n_cycles=48", "n_cycles=4")]),
    ("for a in b.attractors:", [("np.linspace(-19.0, 2.0, 6), np.linspace(-2.0, 2.0, 6), transient=20",
                                 "np.linspace(-19.0, 2.0, 2), np.linspace(-2.0, 2.0, 2), transient=2")]),
    ("rj.plot_divergence(est", [("np.arange(0.0, 20000.0, 2.0)", "np.arange(0.0, 3000.0, 2.0)")]),
    ("gear = rj.default_gear_pair()      # z1 = 24", []),
    ("fig, results = rj.driveline_rattle_figure()", [("rj.driveline_rattle_figure()",
                                                      "rj.driveline_rattle_figure(transient=1, periods=3, shown=1)")]),
    ("obj = rj.RattleObjective(transient=20, duration=4", [("transient=20, duration=4", "transient=1, duration=0.5"),
                                                            ("np.linspace(0.04, 0.3, 4)", "np.linspace(0.04, 0.3, 2)"),
                                                            ("max_iterations=5", "max_iterations=1")]),
    ("sampler = rj.iso_pitch_sampler(6, gear", [("sampler, 256, seed=0)",
                                                 "sampler, 4, seed=0, transient=1, duration=1)")]),
    ("o = rj.periodic_orbit(m, 1.0", []),   # one shooting solve: seconds
    ("r = rj.lyapunov_spectrum(m, duration=200", [("duration=200, transient=20", "duration=2, transient=1"),
                                                  ("np.linspace(4.0, 24.0, 6), np.geomspace(1e-3, 1e-1, 5)",
                                                   "np.linspace(4.0, 24.0, 2), np.geomspace(1e-3, 1e-1, 2)"),
                                                  ("duration=20, transient=10)", "duration=1, transient=1)")]),
]

# commands of shell blocks that this test does not run, by their first words, and why
SHELL_NOT_RUN = {
    "pip install": ".ci/run installs the package and its extras in a fresh virtual environment",
    "python -m venv": ".ci/run creates a fresh virtual environment",
    ". .venv/bin/activate": ".ci/run activates its virtual environment",
    "python -m pytest": ".ci/run runs the test suite",
    "mkdocs build": ".ci/run builds the site in strict mode",
    "mkdocs serve": "a live server; mkdocs build --strict (run by .ci/run) checks the same pages",
    "python notebooks/build.py": ".ci/run executes every notebook at CI size (--check)",
    "ruff check": "lint, run by hand (ruff is not a test dependency)",
    "python benchmarks/": "benchmarks take minutes to an hour and write the committed benchmarks/results/*.json",
    "python scripts/": "figure scripts take minutes to an hour and write the committed docs/*.png and *.json",
}
# rattlejax commands that take --quick (a small version of the same study)
QUICK = {"demo", "simulate", "sweep", "bifurcation", "lyapunov", "montecarlo", "sensitivity", "reproduce", "orbits",
         "basins"}


_OPERATORS = {">", ">>", "|"}


def _quote(word: str) -> str:
    if word in _OPERATORS:
        return word
    if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*=.*", word):  # an environment assignment: quote its value only
        name, value = word.split("=", 1)
        return f"{name}={shlex.quote(value)}"
    return shlex.quote(word)


def _blocks(lang: str) -> list[tuple[Path, str]]:
    out = []
    for page in PAGES:
        for found, body in re.findall(r"^```(\w*)\n(.*?)^```", page.read_text(), flags=re.S | re.M):
            if found == lang:
                out.append((page, body))
    return out


def _python_blocks() -> dict[str, list[Path]]:
    """Distinct python blocks -> the pages that show them."""
    blocks: dict[str, list[Path]] = {}
    for page, body in _blocks("python"):
        blocks.setdefault(body, []).append(page)
    return blocks


def _commands(body: str) -> list[str]:
    """The commands of a shell block: comments dropped, ``&&`` chains split."""
    out = []
    for line in body.replace("\\\n", " ").splitlines():  # a trailing backslash continues the command
        part: list[str] = []
        for word in shlex.split(line, comments=True) + ["&&"]:
            if word == "&&":
                if part:
                    out.append(" ".join(_quote(w) for w in part))
                part = []
            else:
                part.append(word)
    return out


def _shell_commands() -> list[str]:
    seen: dict[str, None] = {}
    for _, body in _blocks("bash"):
        for c in _commands(body):
            seen.setdefault(c, None)
    return list(seen)


def _not_run_reason(command: str) -> str | None:
    for prefix, why in SHELL_NOT_RUN.items():
        if command.startswith(prefix):
            return why
    return None


def _rattlejax_words(command: str) -> list[str] | None:
    words = shlex.split(command)
    while words and re.fullmatch(r"[A-Z_]+=.*", words[0]):  # an environment prefix, e.g. XLA_FLAGS=...
        words = words[1:]
    return words if words and words[0] == "rattlejax" else None


def test_every_python_block_is_covered():
    blocks = _python_blocks()
    assert blocks
    for body, pages in blocks.items():
        keys = [key for key, _ in PYTHON if key in body]
        assert len(keys) == 1, (f"a python block on {[p.name for p in pages]} has {len(keys)} entries in PYTHON "
                                f"(needs exactly one):\n{body}")
    for key, _ in PYTHON:
        n = sum(key in body for body in blocks)
        assert n == 1, f"{n} distinct python blocks contain {key!r} (needs exactly one): fix PYTHON"


def test_every_shell_command_is_run_or_has_a_reason():
    commands = _shell_commands()
    assert commands
    for c in commands:
        assert _rattlejax_words(c) is not None or _not_run_reason(c), (
            f"shell command {c!r}: neither a rattlejax command nor in SHELL_NOT_RUN with a reason")


def _env() -> dict:
    env = dict(os.environ, MPLBACKEND="Agg")
    env.pop("RATTLEJAX_RUN_DOCS", None)
    return env


@needs_run
@pytest.mark.parametrize("key,reductions", PYTHON, ids=[k.split("\n")[0][:30] for k, _ in PYTHON])
def test_python_block_runs(key, reductions, tmp_path):
    matches = [body for body in _python_blocks() if key in body]
    assert len(matches) == 1, f"no page (or several distinct blocks) contains {key!r}"
    code = matches[0]
    for old, new in reductions:
        assert old in code, f"the block changed: {old!r} is gone; update PYTHON"
        code = code.replace(old, new)
    # a fresh process per block, as a reader runs it (jax.distributed.initialize must come before any jax call);
    # stores and figures land in a scratch folder
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=_env(), capture_output=True, text=True)
    assert proc.returncode == 0, f"the block exited {proc.returncode}:\n{code}\n{proc.stderr[-3000:]}"


@needs_run
def test_shell_blocks_run(tmp_path):
    """Each shell block's rattlejax commands, in order and in one scratch folder (a block may use a file an
    earlier command of the same block wrote, e.g. ``rattlejax studies x > my_study.toml``)."""
    failures, done = [], set()
    for page, body in _blocks("bash"):
        folder = tmp_path / f"{page.stem}-{abs(hash(body)) % 10**8}"
        folder.mkdir()
        for c in _commands(body):
            words = _rattlejax_words(c)
            if words is None:
                continue
            quick = " --quick" if len(words) > 1 and words[1] in QUICK else ""
            redirect = c.find(" > ")
            line = c[:redirect] + quick + c[redirect:] if redirect >= 0 else c + quick
            line = line.replace("rattlejax ", f"{shlex.quote(sys.executable)} -m rattlejax ", 1)
            if line in done:  # the same command on another page: it ran (and was checked) once
                continue
            proc = subprocess.run(line, shell=True, cwd=folder, env=_env(), capture_output=True, text=True)
            if proc.returncode != 0:
                failures.append(f"{page.name}: {c!r} exited {proc.returncode}:\n{proc.stderr[-2000:]}")
                continue
            done.add(line)
            missing = _missing_outputs(folder, words)
            if missing:
                failures.append(f"{page.name}: {c!r}: {missing}")
    assert not failures, "\n\n".join(failures)


def _missing_outputs(folder: Path, words: list[str]) -> str | None:
    """A study command with ``--out`` writes ``summary.json`` naming its command and files, and every file it
    names exists (the same check as the suite's end-to-end test, tests/test_cli_studies.py)."""
    if "--out" not in words or words[1] in ("studies", "modes"):
        return None
    out = folder / words[words.index("--out") + 1]
    summary = out / "summary.json"
    if not summary.exists():
        return f"no {summary.relative_to(folder)}"
    data = json.loads(summary.read_text())
    absent = [name for name in data.get("files", []) if not (out / name).exists()]
    if data.get("command") not in (words[1], None) or absent:
        return f"summary.json names command {data.get('command')!r} and files {absent} that do not exist"
    if data.get("ok") is False:  # a command that checks itself (sensitivity: the gradient against differences)
        return f"summary.json says ok = false: {data}"
    pngs = list(out.glob("*.png"))
    if not pngs or any(p.stat().st_size < 5_000 for p in pngs):
        return f"no figure (or an empty one) in {out.name}: {[p.name for p in pngs]}"
    return None


def _transcripts() -> list[tuple[str, list[str]]]:
    """(command, expected output lines) of every ``$ command`` in a text block."""
    out = []
    for _, body in _blocks("text"):
        lines = body.splitlines()
        for i, line in enumerate(lines):
            if line.startswith("$ "):
                expected = []
                for nxt in lines[i + 1:]:
                    if nxt.startswith("$ "):
                        break
                    expected.append(nxt)
                out.append((line[2:], expected))
    return out


def test_transcripts_are_rattlejax_commands():
    for command, expected in _transcripts():
        assert _rattlejax_words(command) is not None and expected, f"text block transcript {command!r}"


@needs_run
@pytest.mark.parametrize("command,expected", _transcripts(), ids=[c[:40] for c, _ in _transcripts()])
def test_transcript_output(command, expected, tmp_path):
    line = command.replace("rattlejax ", f"{shlex.quote(sys.executable)} -m rattlejax ", 1)
    proc = subprocess.run(line, shell=True, cwd=tmp_path, env=_env(), capture_output=True, text=True)
    shown = (proc.stdout + proc.stderr).strip().splitlines()
    assert shown == expected, f"{command!r} printed {shown}, the page shows {expected}"
