"""The evaluation's pictures (matplotlib, Agg backend).

- ``path_instances``: like the paper's Figure 6: the home's scan points (positions from the
  home's ``image_structs.mat`` / the simulator), a few walked paths drawn over them, every node
  coloured by its outcome: error (red), correct by the classifier (blue), correct by inheritance
  (green). One panel per path, the start node ringed.
- ``path_strip``: like Figure 7, for one path: per node the initial view, the action and the view
  classified (none when inheriting) and the label, coloured as in ``path_instances`` (legend).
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
        ax.set_xlabel("x (m)", fontsize=8)
        ax.set_ylabel("z (m)", fontsize=8)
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


def _angles(r: NodeResult) -> list[int]:
    """Degrees from the node's initial view to each view the classifier ran on (+ = clockwise)."""
    out = []
    for _, v in r.classified:
        d = ((int(v) - int(r.initial[1])) % 12) * 30
        out.append(d - 360 if d > 180 else d)
    return out


def _outcome_legend(fig, y: float = 0.0) -> None:
    from matplotlib.patches import Patch

    names = {"classified": "right, by the classifier", "inherited": "right, label inherited", "error": "wrong"}
    fig.legend(handles=[Patch(color=COLOURS[k], label=v) for k, v in names.items()], loc="lower center", ncol=3,
               fontsize=9, frameon=False, bbox_to_anchor=(0.5, y), title="label colour", title_fontsize=9)


def path_strip(home: Home, path: Sequence[NodeResult], labels: Sequence[str], png: str | Path, title: str = "",
               max_nodes: int = 10) -> Path:
    """One path, one column per node: the initial view; the view the classifier ran on last (with
    the action, or the angles of every classified view for look-around policies), or a note when
    the label was inherited; the label given, coloured by outcome (legend below), its score and
    the truth."""
    plt = _plt()
    path = list(path)[:max_nodes]
    n = len(path)
    fig, axes = plt.subplots(3, n, figsize=(max(1.9 * n, 6.0), 6.0), squeeze=False)
    for j, r in enumerate(path):
        a0, a1, a2 = axes[0, j], axes[1, j], axes[2, j]
        a0.imshow(_thumb(home, r.initial))
        a0.set_title(f"node {j + 1}\npoint {r.point}", fontsize=8)
        post = r.classified[-1] if r.classified and (r.action is None or r.action != INHERIT) else None
        if r.action is not None:
            act = ACTIONS[r.action]
        elif r.classified:
            angles = _angles(r)
            act = ("view " if len(angles) == 1 else "views ") + ", ".join(f"{d:+d}" if d else "0" for d in angles) + " deg"
        else:
            act = "inherit"
        if post is not None and (r.action is None or r.action != INHERIT):
            a1.imshow(_thumb(home, post))
        else:
            a1.text(0.5, 0.5, "inherited:\nno view\nclassified", ha="center", va="center", fontsize=8)
        a1.set_title(act, fontsize=8)
        lab = labels[r.label] if isinstance(r.label, int) else str(r.label)
        truth = home.points[r.point].label
        a2.text(0.5, 0.62, lab, ha="center", va="center", fontsize=9, color=COLOURS[outcome(r)], weight="bold")
        a2.text(0.5, 0.30, f"score {r.score:.2f}\ntruth {truth}", ha="center", va="center", fontsize=7)
        for a in (a0, a1, a2):
            a.set_xticks([])
            a.set_yticks([])
        for sp in a2.spines.values():
            sp.set_visible(False)
    axes[0, 0].set_ylabel("initial view", fontsize=9)
    axes[1, 0].set_ylabel("view classified", fontsize=9)
    axes[2, 0].set_ylabel("label given", fontsize=9)
    fig.suptitle(title or f"{home.name}: one path", fontsize=10)
    fig.subplots_adjust(bottom=0.13)
    _outcome_legend(fig)
    return _save(fig, Path(png))
