"""The evaluation's pictures (matplotlib, Agg backend).

- ``path_instances``: like the paper's Figure 6: the home's scan points (positions from the
  home's ``image_structs.mat`` / the simulator), a few walked paths drawn over them, every node
  coloured by its outcome: error (red), correct by the classifier (blue), correct by inheritance
  (green). One panel per path, the start node ringed.
- ``path_strip``: like Figure 7, for one path: per node the initial view, the action, the view
  after the action (none when inheriting) and the label (green when right, red when wrong).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from scenepolicy.actions import ACTIONS, INHERIT
from scenepolicy.data.homes import Home
from scenepolicy.data.metrics import NodeResult

COLOURS = {"error": "#d62728", "classified": "#1f77b4", "inherited": "#2ca02c"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def outcome(r: NodeResult) -> str:
    if not r.correct:
        return "error"
    return "inherited" if r.inherited else "classified"


def _save(fig, png: Path) -> Path:
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110, bbox_inches="tight")
    _plt().close(fig)
    return png


def path_instances(home: Home, paths: Sequence[Sequence[NodeResult]], labels: Sequence[str], png: str | Path,
                   title: str = "", max_paths: int = 4) -> Path:
    plt = _plt()
    from matplotlib.lines import Line2D

    paths = list(paths)[:max_paths]
    n = max(1, len(paths))
    cols = min(n, 2)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 4.6 * rows), squeeze=False)
    xs = [p.position[0] for p in home.points]
    zs = [p.position[1] for p in home.points]
    label_names = sorted(set(p.label for p in home.points))
    cmap = plt.get_cmap("Pastel1")
    room_colour = {lab: cmap(i % 9) for i, lab in enumerate(label_names)}
    for i, ax in enumerate(axes.flat):
        if i >= len(paths):
            ax.axis("off")
            continue
        path = paths[i]
        ax.scatter(xs, zs, s=30, c=[room_colour[p.label] for p in home.points], edgecolors="0.7", linewidths=0.4, zorder=1)
        px = [home.points[r.point].position[0] for r in path]
        pz = [home.points[r.point].position[1] for r in path]
        ax.plot(px, pz, "-", color="0.35", lw=1.2, zorder=2)
        ax.scatter(px, pz, s=70, c=[COLOURS[outcome(r)] for r in path], edgecolors="k", linewidths=0.6, zorder=3)
        ax.scatter(px[:1], pz[:1], s=220, facecolors="none", edgecolors="k", linewidths=1.5, zorder=4)
        n_ok = sum(r.correct for r in path)
        runs = sum(r.n_classifier_runs for r in path)
        ax.set_title(f"path {i + 1}: {n_ok}/{len(path)} right, {runs} classifier runs", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.tick_params(labelsize=7)
    handles = [Line2D([], [], marker="o", ls="", color=c, markeredgecolor="k", label=k.replace("classified", "correct (classifier)").replace("inherited", "correct (inherited)"))
               for k, c in COLOURS.items()]
    handles += [Line2D([], [], marker="o", ls="", color=room_colour[lab], markeredgecolor="0.7", label=f"room: {lab}") for lab in label_names]
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.suptitle(title or f"{home.name}: path instances", fontsize=11)
    fig.subplots_adjust(bottom=0.12 + 0.02 * ((len(handles) + 3) // 4))
    return _save(fig, Path(png))


def _thumb(home: Home, ref, size: int = 160):
    from PIL import Image

    with Image.open(home.image_path(ref)) as im:
        im = im.convert("RGB")
        im.thumbnail((size, size))
        return im.copy()


def path_strip(home: Home, path: Sequence[NodeResult], labels: Sequence[str], png: str | Path, title: str = "",
               max_nodes: int = 10) -> Path:
    plt = _plt()
    path = list(path)[:max_nodes]
    n = len(path)
    fig, axes = plt.subplots(3, n, figsize=(1.9 * n, 5.4), squeeze=False)
    for j, r in enumerate(path):
        a0, a1, a2 = axes[0, j], axes[1, j], axes[2, j]
        a0.imshow(_thumb(home, r.initial))
        a0.set_title(f"node {j + 1}\npoint {r.point}", fontsize=8)
        if r.action is None:
            act = "-"
        else:
            act = ACTIONS[r.action]
        post = None
        if r.action is not None and r.action != INHERIT and r.classified:
            post = r.classified[-1]
        if post is not None:
            a1.imshow(_thumb(home, post))
        else:
            a1.text(0.5, 0.5, "inherit:\nno view\nclassified", ha="center", va="center", fontsize=8)
        a1.set_title(act, fontsize=8)
        lab = labels[r.label] if isinstance(r.label, int) else str(r.label)
        truth = home.points[r.point].label
        col = COLOURS["error"] if not r.correct else (COLOURS["inherited"] if r.inherited else COLOURS["classified"])
        a2.text(0.5, 0.62, lab, ha="center", va="center", fontsize=9, color=col, weight="bold")
        a2.text(0.5, 0.30, f"score {r.score:.2f}\ntruth {truth}", ha="center", va="center", fontsize=7)
        for a in (a0, a1, a2):
            a.set_xticks([])
            a.set_yticks([])
        for s in a2.spines.values():
            s.set_visible(False)
    axes[0, 0].set_ylabel("initial view", fontsize=9)
    axes[1, 0].set_ylabel("after action", fontsize=9)
    axes[2, 0].set_ylabel("label", fontsize=9)
    fig.suptitle(title or f"{home.name}: one path", fontsize=10)
    return _save(fig, Path(png))
