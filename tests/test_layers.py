"""The package's layers: every private sub-package imports only from the layers before it (and the shared
top-level helpers), so no import runs back up. Read from the source text, nothing is imported."""

import re
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "src" / "rattlejax"
LAYERS = ["_kernels", "_models", "_solver", "_analysis", "_ensembles", "_dynamics", "_design", "_cli"]
SHARED = {"_typing", "_validation", "_paths", "_compile_cache"}


def _imports(path: Path):
    return re.findall(r"from \.\.(_\w+)(?:\.\w+)? import|from \.(_\w+) import", path.read_text())


def test_every_module_lives_in_a_layer():
    flat = sorted(p.stem for p in PKG.glob("_*.py") if p.stem not in ("__init__", "__main__"))
    assert set(flat) == SHARED, flat
    assert sorted(p.name for p in PKG.iterdir() if p.is_dir() and p.name.startswith("_") and p.name != "__pycache__") == sorted(LAYERS)


def test_no_import_runs_back_up_the_layers():
    bad = []
    for rank, layer in enumerate(LAYERS):
        for path in (PKG / layer).glob("*.py"):
            for up, _ in _imports(path):
                if up and up not in SHARED and LAYERS.index(up) > rank:
                    bad.append(f"{layer}/{path.name} imports {up}")
    for path in PKG.glob("_*.py"):
        if path.stem in SHARED:
            for up, same in _imports(path):
                assert not up and (same in SHARED), f"{path.name} (shared helper) imports {same or up}"
    assert not bad, bad
