"""Write the paper's figures into docs/ (see rattlejax.reproduce). Usage: python scripts/paper_analysis.py [--quick]
(the same as ``rattlejax reproduce --out docs``)."""

import argparse
import json
from pathlib import Path

import rattlejax as rj

if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    out = rj.reproduce(Path(__file__).resolve().parents[1] / "docs", quick=args.quick)
    print(json.dumps({k: v for k, v in out.items() if k != "bifurcation"}, indent=1)[:4000])
