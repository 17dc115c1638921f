"""Training curves of classifier runs that continue one another (each started with --init from the
previous run's last epoch), drawn as one run: epochs numbered on, the start of each run marked.

Usage: python experiments/plot_chained_runs.py RUN_DIR [RUN_DIR ...] --out docs/PNG"""

import argparse
import json
from pathlib import Path

from scenepolicy.training.train_classifier import plot_curves

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("runs", nargs="+", help="output folders of `scenepolicy train classifier`, in training order")
ap.add_argument("--out", required=True, help="PNG to write")
args = ap.parse_args()

history, starts = [], []
for run in args.runs:
    hist = json.loads((Path(run) / "history.json").read_text())["history"]
    starts.append(len(history) + 1)
    history += [{**h, "epoch": len(history) + i + 1} for i, h in enumerate(hist)]
plot_curves(history, Path(args.out), marks=starts[1:])
for h in history:
    print(f"epoch {h['epoch']}: train acc {h['train_acc']:.3f}, selection acc {h['val_acc']:.4f}")
print(f"-> {args.out}")
