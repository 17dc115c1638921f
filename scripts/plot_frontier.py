"""Accuracy against classifier runs per node, one panel per `scenepolicy eval` run (e.g. one per
photo-panel density): every baseline as a point, the gated policy's frontier over run prices as
a line (mean over seeds) and its default price as a star. Prints each panel's points as a
markdown table, and whether the frontier lies on or above every baseline (linear interpolation
between its price points, at each baseline's runs per node).

Usage: python scripts/plot_frontier.py RESULTS_DIR [RESULTS_DIR ...] --out PNG"""

import argparse
import json
from pathlib import Path

import numpy as np

BASELINES = ("srm", "srm-bayes", "srm-bayes-k2", "srm-bayes-k3", "threshold", "vsm", "faithful", "random")


def frontier_check(front: list[dict], base: dict) -> tuple[float | None, float]:
    """Ours' accuracy at the baseline's runs per node (None outside the frontier's range) and the margin."""
    xs = np.array([f["runs_per_node"] for f in front])
    ys = np.array([f["acc"] for f in front])
    order = np.argsort(xs)
    xs, ys = xs[order], ys[order]
    x = base["runs_per_node"]
    if x > xs[-1]:  # beyond the frontier's most expensive point: its best accuracy stands
        at = float(ys.max())
    elif x < xs[0]:
        return None, float("nan")
    else:
        at = float(np.interp(x, xs, ys))
    return at, at - base["acc"]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--out", required=True, type=Path)
    args = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(args.runs), figsize=(5.2 * len(args.runs), 4.4), squeeze=False)
    for ax, run in zip(axes[0], args.runs):
        rep = json.loads((run / "results.json").read_text())
        ms = rep["methods"]
        ours = ms.get("ours", {})
        front = ours.get("frontier") or []
        print(f"\n### {run.name} ({rep['data']})\n\n| method | acc | runs/node | re | Ours at these runs/node |\n|---|---|---|---|---|")
        if front:
            ax.plot([f["runs_per_node"] for f in front], [f["acc"] for f in front], "-o", color="C3", ms=3,
                    label="Ours: one model, run price varied")
            ax.errorbar([f["runs_per_node"] for f in front], [f["acc"] for f in front], yerr=[f.get("acc_std", 0) for f in front],
                        fmt="none", ecolor="C3", alpha=0.4)
        if ours:
            ax.plot([ours["avg"]["runs_per_node"]], [ours["avg"]["acc"]], "*", color="C3", ms=14, label="Ours, default price")
            print(f"| Ours (default price) | {ours['avg']['acc']:.3f} ± {ours['std']['acc']:.3f} | {ours['avg']['runs_per_node']:.3f} | "
                  f"{ours['avg']['re']:.3f} | - |")
        for i, key in enumerate(k for k in BASELINES if k in ms):
            m = ms[key]
            x, y = m["avg"]["runs_per_node"], m["avg"]["acc"]
            ax.plot([x], [y], "o", color=f"C{i % 3}" if i < 3 else f"C{i + 1}", ms=7, label=m.get("name", key))
            at, margin = frontier_check(front, m["avg"]) if front else (None, float("nan"))
            cmp = "-" if at is None else f"{at:.3f} ({margin:+.3f})"
            print(f"| {m.get('name', key)} | {y:.3f} | {x:.3f} | {m['avg']['re']:.3f} | {cmp} |")
        ax.set(title=f"{run.name}: accuracy against effort", xlabel="classifier runs per node", ylabel="accuracy (mean over homes)")
        ax.set_xscale("symlog", linthresh=0.1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
