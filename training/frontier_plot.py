"""Accuracy against classifier runs per node, one panel per evaluation run (e.g. one per photo-panel
density): every baseline as a point, the gated policy's frontier over run prices as a line (mean
over seeds) and its default price as a star; and, per baseline, Ours' accuracy at that
baseline's runs per node (linear interpolation between the frontier's price points)."""

from __future__ import annotations

import math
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


MARKERS = ("o", "s", "^", "v", "D", "P", "X", "h")


def _log_ticks(lo: float, hi: float, min_gap: float = 0.09) -> list[float]:
    """Round ticks inside [lo, hi], dropping any closer than ``min_gap`` of the (log) axis width to
    the one before, so their labels never overlap."""
    span = math.log(hi) - math.log(lo)
    out: list[float] = []
    for t in (0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.7, 1, 1.5, 2, 3, 5, 7, 10, 12):
        if lo <= t <= hi and (not out or (math.log(t) - math.log(out[-1])) / span >= min_gap):
            out.append(t)
    return out


def frontier_figure(runs: list[tuple[str, dict]], png: str | Path, title: str | None = None) -> Path:
    """One panel per run (its name as the panel title), a figure title, axis labels, and one
    legend for all panels below them: Ours' frontier (line, error bars = std over seeds), Ours
    at its default price (star), each baseline (its own colour and marker)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FixedLocator, NullFormatter, NullLocator

    n_entries = 2 + len({k for _, rep in runs for k in BASELINES if k in rep["methods"]})
    ncol = 3 if len(runs) > 1 else 2
    rows = (n_entries + ncol - 1) // ncol
    legend_in = 0.2 * rows + 0.25  # inches below the panels for the legend
    height = 4.4 + legend_in
    fig, axes = plt.subplots(1, len(runs), figsize=(max(7.5, 5.0 * len(runs)), height), squeeze=False)
    handles: dict[str, object] = {}
    style = {key: (f"C{i if i < 3 else i + 1}", MARKERS[i % len(MARKERS)]) for i, key in enumerate(BASELINES)}
    for ax, (name, rep) in zip(axes[0], runs):
        ms = rep["methods"]
        ours = ms.get("ours", {})
        front = ours.get("frontier") or []
        if front:
            pts = sorted(front, key=lambda f: f["runs_per_node"])
            xs, ys = [f["runs_per_node"] for f in pts], [f["acc"] for f in pts]
            (h,) = ax.plot(xs, ys, "-o", color="C3", ms=3, label="Ours: one model, run price varied (bars: std over seeds)")
            handles.setdefault(h.get_label(), h)
            ax.errorbar(xs, ys, yerr=[f.get("acc_std") or 0 for f in pts], fmt="none", ecolor="C3", alpha=0.4)
        if ours:
            (h,) = ax.plot([ours["avg"]["runs_per_node"]], [ours["avg"]["acc"]], "*", color="C3", ms=14, label="Ours, default price")
            handles.setdefault(h.get_label(), h)
        for key in (k for k in BASELINES if k in ms):
            m = ms[key]
            colour, marker = style[key]
            (h,) = ax.plot([m["avg"]["runs_per_node"]], [m["avg"]["acc"]], marker, color=colour, ms=8, ls="",
                           markeredgecolor="k", markeredgewidth=0.5, label=m.get("name", key))
            handles.setdefault(h.get_label(), h)
        ax.set(title=name, xlabel="classifier runs per node (log scale)", ylabel="accuracy (mean over homes)")
        ax.set_xscale("log")
        lo, hi = ax.get_xlim()
        ax.xaxis.set_major_locator(FixedLocator(_log_ticks(lo, hi)))
        ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
        ax.xaxis.set_minor_locator(NullLocator())
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.grid(alpha=0.3)
    sep = ": " if len(runs) > 1 else "\n"
    fig.suptitle(title or f"Accuracy against classifier runs per node{sep}Ours' price frontier and the baselines", fontsize=11)
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=min(ncol, len(handles)), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, legend_in / height, 1, 0.97 if len(runs) > 1 else 0.93))
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110, bbox_inches="tight")  # nothing cut at the edges, whatever the legend's width
    plt.close(fig)
    return png
