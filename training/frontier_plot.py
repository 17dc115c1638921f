"""Accuracy against classifier runs per node, one panel per evaluation run (e.g. one per photo-panel
density): every baseline as a point, the gated policy's frontier over run prices as a line (mean
over seeds) and its default price as a star; and, per baseline, Ours' accuracy at that
baseline's runs per node (linear interpolation between the frontier's price points)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

BASELINES = ("srm", "srm-bayes", "srm-bayes-k2", "srm-bayes-k3", "threshold", "vsm", "faithful", "random")


def frontier_check(front: list[dict], base: dict) -> tuple[float | None, float]:
    """Ours' accuracy at the baseline's runs per node (None below the frontier's range) and the margin."""
    xs = np.array([f["runs_per_node"] for f in front])
    ys = np.array([f["acc"] for f in front])
    order = np.argsort(xs)
    xs, ys = xs[order], ys[order]
    x = base["runs_per_node"]
    if x < xs[0]:
        return None, float("nan")
    at = float(ys.max()) if x > xs[-1] else float(np.interp(x, xs, ys))  # beyond it: its best accuracy stands
    return at, at - base["acc"]


def frontier_table(report: dict) -> list[str]:
    ms = report["methods"]
    ours = ms.get("ours", {})
    front = ours.get("frontier") or []
    lines = ["| method | acc | runs/node | re | Ours at these runs/node |", "|---|---|---|---|---|"]
    if ours:
        lines.append(f"| Ours (default price) | {ours['avg']['acc']:.3f} ± {(ours.get('std') or {}).get('acc', 0):.3f} | "
                     f"{ours['avg']['runs_per_node']:.3f} | {ours['avg']['re']:.3f} | - |")
    for key in (k for k in BASELINES if k in ms):
        m = ms[key]
        at, margin = frontier_check(front, m["avg"]) if front else (None, float("nan"))
        cmp = "-" if at is None else f"{at:.3f} ({margin:+.3f})"
        lines.append(f"| {m.get('name', key)} | {m['avg']['acc']:.3f} | {m['avg']['runs_per_node']:.3f} | {m['avg']['re']:.3f} | {cmp} |")
    return lines


def frontier_figure(runs: list[tuple[str, dict]], png: str | Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(runs), figsize=(5.2 * len(runs), 5.6), squeeze=False)
    for ax, (name, rep) in zip(axes[0], runs):
        ms = rep["methods"]
        ours = ms.get("ours", {})
        front = ours.get("frontier") or []
        if front:
            xs, ys = [f["runs_per_node"] for f in front], [f["acc"] for f in front]
            ax.plot(xs, ys, "-o", color="C3", ms=3, label="Ours: one model, run price varied")
            ax.errorbar(xs, ys, yerr=[f.get("acc_std", 0) for f in front], fmt="none", ecolor="C3", alpha=0.4)
        if ours:
            ax.plot([ours["avg"]["runs_per_node"]], [ours["avg"]["acc"]], "*", color="C3", ms=14, label="Ours, default price")
        for i, key in enumerate(k for k in BASELINES if k in ms):
            m = ms[key]
            ax.plot([m["avg"]["runs_per_node"]], [m["avg"]["acc"]], "o", color=f"C{i if i < 3 else i + 1}", ms=7, label=m.get("name", key))
        from matplotlib.ticker import NullFormatter, ScalarFormatter

        ax.set(title=f"{name}: accuracy against effort", xlabel="classifier runs per node (log scale)", ylabel="accuracy (mean over homes)")
        ax.set_xscale("log")
        ticks = [t for t in (0.1, 0.2, 0.3, 0.5, 1, 2, 3, 5, 12) if ax.get_xlim()[0] <= t <= ax.get_xlim()[1]]
        ax.set_xticks(ticks)
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)
    fig.tight_layout()
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png
