"""``scenepolicy sim paths``: the path statistics of homes (``scenepolicy.data.paths``) as text or
JSON, the bar charts of the paper's Figure 3 and a picture of a home's paths (matplotlib)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Mapping, Sequence

from scenepolicy.data.homes import Home, ViewRef
from scenepolicy.data.paths import DEFAULT_GOAL_PROB, DEFAULT_TURN_PROB, PathError, generate_paths, home_seed, path_stats


def format_path_stats(stats: dict) -> str:
    """The distribution as text, with bars."""

    def bars(d: Mapping[Any, int]) -> list[str]:
        top = max(d.values(), default=0) or 1
        width = max((len(str(k)) for k in d), default=1)
        return [f"  {str(k):>{width}} {v:7d} {'#' * max(1 if v else 0, round(40 * v / top))}" for k, v in d.items()]

    lines = [
        f"{stats['homes']} home(s), {stats['paths']} paths, {stats['nodes']} nodes "
        f"({stats['mean_nodes_per_path']:.2f} nodes per path)",
        f"room changes per path: {stats['room_changes_per_path']:.3f} "
        f"({100 * stats['paths_with_room_change']:.1f}% of paths change room; scene-type changes per path "
        f"{stats['scene_changes_per_path']:.3f}; rooms from home.json in {stats['rooms_from_home_json']} of "
        f"{stats['homes']} homes, else from labels)",
        "paths by node count:",
        *bars(stats["paths_by_nodes"]),
        "nodes by scene type:",
        *bars(stats["nodes_by_scene"]),
    ]
    return "\n".join(lines)


def _savefig(fig: Any, png: str | Path) -> Path:
    png = Path(png)
    if png.parent and not png.parent.exists():
        png.parent.mkdir(parents=True, exist_ok=True)
    try:
        fig.savefig(png, dpi=120)
    except OSError as e:
        raise PathError(f"{png}: cannot write the picture ({e.strerror or e}); choose another --out") from e
    return png


def plot_path_stats(stats: dict, png: str | Path) -> Path:
    """Two bar charts like the paper's Figure 3: paths by node count, nodes by scene type."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4))
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(1, 2)
    counts = stats["paths_by_nodes"]
    xs = [int(k) for k in counts]
    ax1.bar(xs, list(counts.values()), color="#4c72b0")
    ax1.set_xticks(xs)
    ax1.set_xlabel("nodes per path")
    ax1.set_ylabel("paths")
    ax1.set_title(f"{stats['paths']} paths ({stats['room_changes_per_path']:.2f} room changes per path)")
    scenes = stats["nodes_by_scene"]
    ax2.bar(range(len(scenes)), list(scenes.values()), color="#dd8452")
    ax2.set_xticks(range(len(scenes)))
    ax2.set_xticklabels([s.replace("_", " ") for s in scenes], rotation=20)
    ax2.set_ylabel("nodes")
    ax2.set_title(f"{stats['nodes']} nodes by scene type")
    fig.tight_layout()
    return _savefig(fig, png)


def path_picture(home: Home, paths: Sequence[Sequence[ViewRef]], png: str | Path, max_paths: int = 5) -> Path:
    """A home's scan points seen from above (coloured by scene type, forward links in grey) and
    the first ``max_paths`` paths (a square marks the start, an arrow the end)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    xy = [p.position for p in home.points]
    if len(home.points) > 1 and len(set(xy)) == 1:
        raise PathError(
            f"{home.root}: home {home.name} has no scan point positions (no image_structs.mat), so its points "
            f"cannot be drawn; add image_structs.mat with world_pos and scale"
        )
    fig = Figure(figsize=(7, 7))
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for (p, _), (q, _) in home.forward.items():
        ax.plot([xy[p][0], xy[q][0]], [xy[p][1], xy[q][1]], color="0.88", lw=0.6, zorder=1)
    cmap = {lab: f"C{i % 10}" for i, lab in enumerate(home.labels)}
    for lab in home.labels:
        pts = [xy[p.index] for p in home.points if p.label == lab]
        if pts:
            ax.scatter([x for x, _ in pts], [z for _, z in pts], s=14, color=cmap[lab], label=lab, zorder=2)
    for i, path in enumerate(list(paths)[:max_paths]):
        px = [xy[p][0] for p, _ in path]
        pz = [xy[p][1] for p, _ in path]
        colour = f"C{(i + len(home.labels)) % 10}"
        ax.plot(px, pz, "-", color=colour, lw=2, alpha=0.8, zorder=3)
        ax.scatter(px[:1], pz[:1], marker="s", s=50, color=colour, zorder=4)
        ax.annotate("", xy=(px[-1], pz[-1]), xytext=(px[-2], pz[-2]) if len(px) > 1 else (px[-1], pz[-1]),
                    arrowprops={"arrowstyle": "->", "color": colour, "lw": 2}, zorder=4)
    ax.set_aspect("equal")
    ax.invert_yaxis()  # y is up, so seen from above +z points down the page (rotate_cw is clockwise)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m), seen from above")
    ax.set_title(f"{home.name}: {len(home.points)} scan points, {min(len(paths), max_paths)} paths (square = start)")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return _savefig(fig, png)


def paths_add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="a home folder or a folder of home folders (AVD layout)")
    parser.add_argument("--paths", type=int, default=200, help="paths per home (default 200)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--min-nodes", type=int, default=4, help="fewest nodes per path (default 4)")
    parser.add_argument("--max-nodes", type=int, default=12, help="most nodes per path (default 12)")
    parser.add_argument("--turn-prob", type=float, default=DEFAULT_TURN_PROB,
                        help=f"chance of turning where straight ahead is open (default {DEFAULT_TURN_PROB})")
    parser.add_argument("--goal-prob", type=float, default=DEFAULT_GOAL_PROB,
                        help=f"share of walks that head for a goal along a shortest route (default {DEFAULT_GOAL_PROB})")
    parser.add_argument("--out", default="runs/paths/path_stats.png", help="PNG of the distribution (default %(default)s)")
    parser.add_argument("--picture", default=None, help="also draw the first home's points and a few paths to this PNG")
    parser.add_argument("--json", action="store_true", help="print the statistics as JSON")


def paths_run(args: argparse.Namespace) -> int:
    from scenepolicy.data.avd import load_homes

    if args.paths < 1:
        raise PathError(f"--paths must be at least 1, got {args.paths}")
    homes = load_homes(args.data)
    paths_by_home = {
        h.name: generate_paths(h, args.paths, home_seed(args.seed, h.name), args.min_nodes, args.max_nodes,
                               turn_prob=getattr(args, "turn_prob", DEFAULT_TURN_PROB),
                               goal_prob=getattr(args, "goal_prob", DEFAULT_GOAL_PROB))
        for h in homes
    }
    stats = path_stats(homes, paths_by_home)
    png = plot_path_stats(stats, args.out)
    picture = None
    if getattr(args, "picture", None):
        picture = path_picture(homes[0], paths_by_home[homes[0].name], args.picture)
    if args.json:
        print(json.dumps({**stats, "png": str(png), "picture": str(picture) if picture else None}, indent=1))
    else:
        print(format_path_stats(stats))
        print(f"saved {png}" + (f" and {picture}" if picture else ""))
    return 0
