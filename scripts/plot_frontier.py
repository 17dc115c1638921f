"""Accuracy against classifier runs per node for one or more `scenepolicy eval` runs (one panel
each, e.g. one per photo-panel density); prints, per run, every baseline with Ours' accuracy at
that baseline's runs per node (``training.frontier_plot``).

Usage: python scripts/plot_frontier.py RESULTS_DIR [RESULTS_DIR ...] --out PNG"""

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scenepolicy.training.frontier_plot import frontier_figure, frontier_table  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--out", required=True, type=Path)
    args = ap.parse_args()
    runs = [(r.name, json.loads((r / "results.json").read_text())) for r in args.runs]
    for name, rep in runs:
        print(f"\n### {name} ({rep['data']})\n")
        print("\n".join(frontier_table(rep)))
    print(f"\nwrote {frontier_figure(runs, args.out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
