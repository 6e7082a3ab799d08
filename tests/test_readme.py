"""Every Python code block of the README runs as written, at a reduced size.

The reductions are textual replacements of the sizes (periods, members, iterations), listed per block below; a
replacement that no longer matches fails the test, so the list cannot silently drift from the README. Anything
else in a block runs exactly as a reader would copy it. Running the blocks takes minutes (each compiles its own
solves), so it is kept out of the suite's time budget like the notebooks: ``.ci/run`` runs it after the suite
with ``RATTLEJAX_RUN_README=1``; the coverage check below always runs.
"""

import os
import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"

# (a line that identifies the block, [(text, reduced text), ...])
REDUCE = [
    ("model = rj.GearRattle1DOF.paper_fig4(seed=0)", [("rj.solve(model, 20,", "rj.solve(model, 3,"),
                                                     ("save_from=10)", "save_from=1)")]),
    ("model = rj.default_driveline()  ", [("rj.solve(model, 20, unit=\"excitation\", save=10 * 2048, save_from=10",
                                           "rj.solve(model, 3, unit=\"excitation\", save=2048, save_from=2")]),
    ("ds = rj.run_ensemble(", [("realisations=100", "realisations=2"), ("transient=10, duration=20", "transient=1, duration=1")]),
    ("model = rj.periodic_rattle_driveline()", [("transient=20, duration=4", "transient=1, duration=0.5"),
                                                ("np.linspace(0.04, 0.3, 4)", "np.linspace(0.04, 0.3, 2)"),
                                                ("max_iterations=5", "max_iterations=1")]),
    ("sampler = rj.iso_pitch_sampler(6, gear", [("sampler, 256, seed=0)", "sampler, 4, seed=0, transient=1, duration=1)")]),
    ("o = rj.periodic_orbit(m, 1.0", [("transient=20)", "transient=2)"), ("np.linspace(-19.0, 2.0, 6), np.linspace(-2.0, 2.0, 6)",
                                      "np.linspace(-19.0, 2.0, 2), np.linspace(-2.0, 2.0, 2)"),
                                      ("np.arange(0.0, 20000.0, 2.0)", "np.arange(0.0, 3000.0, 2.0)")]),
    ("r = rj.lyapunov_spectrum(m, duration=200", [("duration=200, transient=20", "duration=2, transient=1"),
                                                  ("np.linspace(4.0, 24.0, 6), np.geomspace(1e-3, 1e-1, 5)",
                                                   "np.linspace(4.0, 24.0, 2), np.geomspace(1e-3, 1e-1, 2)"),
                                                  ("duration=20, transient=10)", "duration=1, transient=1)")]),
]


def _blocks():
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_every_python_block_is_covered():
    blocks = _blocks()
    assert blocks
    for block in blocks:
        assert sum(key in block for key, _ in REDUCE) == 1, f"README block without (or with several) reductions:\n{block}"


@pytest.mark.skipif(os.environ.get("RATTLEJAX_RUN_README") != "1", reason=".ci/run runs the README blocks after the suite")
@pytest.mark.parametrize("key,reductions", REDUCE, ids=[r[0][:30] for r in REDUCE])
def test_readme_block_runs(key, reductions, tmp_path, monkeypatch):
    matches = [b for b in _blocks() if key in b]
    assert len(matches) == 1, f"no README block contains {key!r}"
    code = matches[0]
    for old, new in reductions:
        assert old in code, f"the README block changed: {old!r} is gone; update REDUCE"
        code = code.replace(old, new)
    monkeypatch.chdir(tmp_path)  # stores and figures land in a scratch folder
    monkeypatch.setenv("MPLBACKEND", "Agg")
    exec(compile(code, f"README block {key!r}", "exec"), {"__name__": "__readme__"})
