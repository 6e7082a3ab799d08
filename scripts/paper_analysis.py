"""Write the paper's figures into docs/ (see rattlejax._analysis.reproduce). Usage: python scripts/paper_analysis.py [--quick]
(the same as ``rattlejax reproduce --out docs``)."""

import argparse
import json
from pathlib import Path

from rattlejax._analysis.reproduce import reproduce

if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    out = reproduce(Path(__file__).resolve().parents[1] / "docs", quick=args.quick)
    print(json.dumps({k: v for k, v in out.items() if k != "bifurcation"}, indent=1)[:4000])
