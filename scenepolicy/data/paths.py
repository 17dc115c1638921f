"""Paths through a home: the sequences of nodes a robot visits, for training and evaluation.

A path starts at a random scan point facing a random heading, then moves by ``forward`` moves
(annotations.json), never visiting a point twice. A node is ``(point index, view index on
arrival)``: the view the robot faces when it gets there (for the first node, the start
heading). Each walk aims at a length drawn uniformly from ``[min_nodes, max_nodes]`` and is one
of two kinds:

- a *goal walk* (probability ``goal_prob``): the robot heads for a point that many moves
  away, along a shortest route, going straight on where that is on a shortest route and turning
  where it must (this is how walks cross doorways: the goal is often in another room);
- a *wander*: straight on while the way ahead is open (turning with probability ``turn_prob``
  anyway), turning to a random other view with a forward move where it is blocked.

Walks shorter than ``min_nodes`` (dead ends) are discarded. Seeded: the same home and seed
give the same paths.

``path_stats`` counts paths by node count and nodes by scene type; ``scenepolicy sim paths
--data DIR`` (``sim/paths_cli.py``) prints them and saves them as bar charts like the paper's Figure 3.
A *room change* is a step between consecutive nodes in different rooms: rooms come from the
simulator's ``home.json`` when present, else from scene labels (then two adjacent rooms of one
type do not count); ``scene_changes_per_path`` always counts label changes.

No torch and no plotting here (the charts are in ``sim/paths_cli.py``).
"""

from __future__ import annotations

import json
import random
import zlib
from collections import Counter
from pathlib import Path
from typing import Any, Mapping, Sequence

from scenepolicy.errors import UserError
from scenepolicy.data.homes import VIEWS_PER_POINT, Home, ViewRef

Path_ = list[ViewRef]  # one path: its nodes in order

DEFAULT_TURN_PROB = 0.25
DEFAULT_GOAL_PROB = 0.75


class PathError(UserError):
    """A home that cannot yield the paths asked for, or bad path options."""


def _successors(home: Home) -> dict[int, list[tuple[int, ViewRef]]]:
    """Per point: (view index with a forward move, where that move arrives), by view index."""
    out: dict[int, list[tuple[int, ViewRef]]] = {p.index: [] for p in home.points}
    for (p, k), dest in sorted(home.forward.items()):
        out[p].append((k, dest))
    return out


def _bfs(adj: Mapping[int, Sequence[int]], src: int) -> dict[int, int]:
    dist = {src: 0}
    frontier = [src]
    while frontier:
        nxt = []
        for p in frontier:
            for q in adj[p]:
                if q not in dist:
                    dist[q] = dist[p] + 1
                    nxt.append(q)
        frontier = nxt
    return dist


def _step(options: list[tuple[int, ViewRef]], k: int, rng: random.Random, turn_prob: float) -> ViewRef:
    """Keep heading ``k`` if it is among ``options`` (unless a turn is drawn), else turn."""
    straight = [o for o in options if o[0] == k]
    turns = [o for o in options if o[0] != k]
    if straight and (not turns or rng.random() >= turn_prob):
        return straight[0][1]
    return turns[rng.randrange(len(turns))][1]


def _wander(
    home: Home,
    succ: dict[int, list[tuple[int, ViewRef]]],
    rng: random.Random,
    target: int,
    turn_prob: float,
) -> Path_:
    """A random walk: straight on where possible, a random turn now and then."""
    p = rng.randrange(len(home.points))
    k = rng.randrange(VIEWS_PER_POINT)
    path: Path_ = [(p, k)]
    visited = {p}
    while len(path) < target:
        options = [(k2, dest) for k2, dest in succ[p] if dest[0] not in visited]
        if not options:
            break
        p, k = _step(options, k, rng, turn_prob)
        path.append((p, k))
        visited.add(p)
    return path


def _goal_walk(
    home: Home,
    succ: dict[int, list[tuple[int, ViewRef]]],
    adj: dict[int, list[int]],
    radj: dict[int, list[int]],
    rng: random.Random,
    target: int,
    turn_prob: float,
    cache: dict[tuple[str, int], dict[int, int]],
) -> Path_:
    """A walk to a goal ``target - 1`` moves away (or as far as the graph allows), along a
    shortest route, like a robot going somewhere (it crosses doorways when the goal is in
    another room). Where several next moves are on a shortest route it prefers straight on."""
    p = rng.randrange(len(home.points))
    k = rng.randrange(VIEWS_PER_POINT)
    if ("from", p) not in cache:
        cache[("from", p)] = _bfs(adj, p)
    dist = cache[("from", p)]
    reach = max(dist.values())
    ring = sorted(q for q, d in dist.items() if d == min(target - 1, reach))
    goal = ring[rng.randrange(len(ring))]
    if ("to", goal) not in cache:
        cache[("to", goal)] = _bfs(radj, goal)
    to_goal = cache[("to", goal)]
    path: Path_ = [(p, k)]
    while p != goal:
        options = [(k2, dest) for k2, dest in succ[p] if to_goal.get(dest[0], -1) == to_goal[p] - 1]
        p, k = _step(options, k, rng, turn_prob)
        path.append((p, k))
    return path


def generate_paths(
    home: Home,
    n_paths: int,
    seed: int,
    min_nodes: int = 4,
    max_nodes: int = 12,
    *,
    turn_prob: float = DEFAULT_TURN_PROB,
    goal_prob: float = DEFAULT_GOAL_PROB,
    max_tries: int | None = None,
) -> list[Path_]:
    """``n_paths`` seeded walks of ``min_nodes`` to ``max_nodes`` nodes through ``home``.

    Each walk aims at a length drawn uniformly from ``[min_nodes, max_nodes]``; with
    probability ``goal_prob`` it heads for a goal that far away along a shortest route, else
    it wanders (straight on, turning with probability ``turn_prob`` where straight is open and
    always where it is blocked). Walks that end shorter than ``min_nodes`` are discarded.
    """
    if n_paths < 0:
        raise PathError(f"number of paths must be >= 0, got {n_paths}")
    if min_nodes < 1 or max_nodes < min_nodes:
        raise PathError(f"need 1 <= min_nodes <= max_nodes, got min_nodes={min_nodes}, max_nodes={max_nodes}")
    if not 0.0 <= turn_prob <= 1.0:
        raise PathError(f"turn_prob must be in [0, 1], got {turn_prob}")
    if not 0.0 <= goal_prob <= 1.0:
        raise PathError(f"goal_prob must be in [0, 1], got {goal_prob}")
    if n_paths == 0:
        return []
    n_points = len(home.points)
    if n_points < min_nodes:
        raise PathError(
            f"{home.root}: home {home.name} has {n_points} scan point(s), fewer than the {min_nodes} nodes a path "
            f"needs (points are never visited twice); use a larger home or a smaller min_nodes"
        )
    succ = _successors(home)
    adj: dict[int, list[int]] = {p: sorted({d[0] for _, d in moves}) for p, moves in succ.items()}
    radj: dict[int, list[int]] = {p: [] for p in adj}
    for p, qs in adj.items():
        for q in qs:
            radj[q].append(p)
    bfs_cache: dict[tuple[str, int], dict[int, int]] = {}  # moves from / to a point
    rng = random.Random(seed)
    tries = max_tries if max_tries is not None else 50 * n_paths + 500
    paths: list[Path_] = []
    for _ in range(tries):
        target = rng.randint(min_nodes, max_nodes)
        if rng.random() < goal_prob:
            walk = _goal_walk(home, succ, adj, radj, rng, target, turn_prob, bfs_cache)
        else:
            walk = _wander(home, succ, rng, target, turn_prob)
        if len(walk) >= min_nodes:
            paths.append(walk)
            if len(paths) == n_paths:
                return paths
    raise PathError(
        f"{home.root}: home {home.name} gave only {len(paths)} of {n_paths} walks of >= {min_nodes} nodes in "
        f"{tries} tries ({n_points} scan points, {len(home.forward)} forward moves): its forward links "
        f"(annotations.json 'forward') are too sparse; check them, or ask for shorter paths (min_nodes)"
    )


def point_rooms(home: Home) -> list[int] | None:
    """Room index of every scan point from the simulator's ``home.json`` (its ``points``
    carry ``cluster_id`` and ``room``), or None when the home has no such file (real AVD)."""
    path = Path(home.root) / "home.json" if home.root is not None else None
    if path is None or not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        room_of = {str(p["cluster_id"]): int(p["room"]) for p in data["points"]}
    except (OSError, ValueError, KeyError, TypeError):
        return None
    rooms = [room_of.get(p.cluster_id) for p in home.points]
    return None if any(r is None for r in rooms) else rooms  # type: ignore[return-value]


def room_changes(home: Home, path: Sequence[ViewRef], rooms: Sequence[int] | None = None) -> int:
    """Steps of ``path`` into another room: by ``rooms`` (room index per point) when given,
    else by scene label (then two adjacent rooms of one type do not count)."""
    if rooms is not None:
        return sum(1 for (a, _), (b, _) in zip(path, path[1:]) if rooms[a] != rooms[b])
    return sum(1 for a, b in zip(path, path[1:]) if home.label_of(a) != home.label_of(b))


def is_valid_path(home: Home, path: Sequence[ViewRef]) -> bool:
    """Every step is a forward move from some view of the previous point; no point twice."""
    if len({p for p, _ in path}) != len(path):
        return False
    for (p, _), nxt in zip(path, path[1:]):
        if not any(home.forward.get((p, k)) == tuple(nxt) for k in range(VIEWS_PER_POINT)):
            return False
    return True


# --------------------------------------------------------------------------- statistics


def path_stats(homes: Sequence[Home], paths_by_home: Mapping[str, Sequence[Path_]] | Sequence[Sequence[Path_]]) -> dict:
    """Distribution of paths over homes.

    ``paths_by_home``: {home name: paths} or a list of path lists aligned with ``homes``.
    Returns a JSON-ready dict: ``paths_by_nodes`` {node count: paths}, ``nodes_by_scene``
    {label: nodes}, ``room_changes_per_path`` (mean), ``paths_with_room_change`` (fraction),
    totals and ``per_home``.
    """
    if isinstance(paths_by_home, Mapping):
        pairs = [(h, list(paths_by_home.get(h.name, []))) for h in homes]
    else:
        if len(paths_by_home) != len(homes):
            raise ValueError(f"{len(paths_by_home)} path lists for {len(homes)} homes")
        pairs = [(h, list(ps)) for h, ps in zip(homes, paths_by_home)]
    by_nodes: Counter[int] = Counter()
    by_scene: Counter[str] = Counter()
    label_order: list[str] = []
    per_home: dict[str, dict[str, Any]] = {}
    changes_total = 0
    scene_total = 0
    with_change = 0
    n_paths = 0
    rooms_known = 0
    for home, paths in pairs:
        for lab in home.labels:
            if lab not in label_order:
                label_order.append(lab)
        rooms = point_rooms(home)
        rooms_known += rooms is not None
        ch = [room_changes(home, p, rooms) for p in paths]
        scene_ch = [room_changes(home, p) for p in paths]
        scene_total += sum(scene_ch)
        for p in paths:
            by_nodes[len(p)] += 1
            for ref in p:
                by_scene[home.label_of(ref)] += 1
        changes_total += sum(ch)
        with_change += sum(1 for c in ch if c > 0)
        n_paths += len(paths)
        per_home[home.name] = {
            "paths": len(paths),
            "nodes": sum(len(p) for p in paths),
            "room_changes_per_path": (sum(ch) / len(paths)) if paths else 0.0,
            "scene_changes_per_path": (sum(scene_ch) / len(paths)) if paths else 0.0,
            "rooms_from": "home.json" if rooms is not None else "labels",
        }
    for lab in sorted(by_scene):
        if lab not in label_order:
            label_order.append(lab)
    n_nodes = sum(by_nodes[n] * n for n in by_nodes)
    return {
        "homes": len(pairs),
        "paths": n_paths,
        "nodes": n_nodes,
        "mean_nodes_per_path": n_nodes / n_paths if n_paths else 0.0,
        "paths_by_nodes": {n: by_nodes[n] for n in sorted(by_nodes)},
        "nodes_by_scene": {lab: by_scene.get(lab, 0) for lab in label_order},
        "room_changes_per_path": changes_total / n_paths if n_paths else 0.0,
        "scene_changes_per_path": scene_total / n_paths if n_paths else 0.0,
        "paths_with_room_change": with_change / n_paths if n_paths else 0.0,
        "rooms_from_home_json": rooms_known,
        "per_home": per_home,
    }


def home_seed(seed: int, home_name: str) -> int:
    """The seed of one home's paths: independent of which other homes are loaded."""
    return seed * 1_000_003 + zlib.crc32(home_name.encode("utf-8"))
