"""How long ``GET /v1/robots/{id}/map.svg``'s drawing takes (``service.mapsvg.render``) as the map
grows, on two kinds of map with poses:

- ``walk``: a robot's walk through a building, rows 0.7 m apart and nodes 0.7 m apart along them,
  labels in runs of 7 nodes (what a mapped floor looks like);
- ``crowded``: a random walk of 1 m steps (it comes back to the same places) with a random label
  per node, so every node starts a run and gets a label placed (the worst case for the placement).

Prints per kind and size the best of ``--repeat`` renders in seconds, the SVG's size and the boxes
the label placement looked at. A benchmark, not a test: its figures depend on the machine.

    .venv/bin/python bench/mapsvg_render.py [--sizes 200,1000,5000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import platform
import random
import time

from scenepolicy.service import mapsvg

LABELS = ["bathroom", "bedroom", "dining_room", "kitchen", "living_room"]


def _node(i: int, label: str, x: float, y: float, path: int = 0) -> dict:
    return {"node_id": f"n{i}", "index": i, "path": path, "label": label, "score": 0.8, "probs": {},
            "decision": "inherit" if i % 2 else "recognize", "angle_deg": None if i % 2 else 0,
            "inherited": bool(i % 2), "recognized": not i % 2, "view": "initial",
            "pose": {"x": x, "y": y, "yaw": 0.0}, "seen_at": 0.0, "labelled_at": 0.0}


def walk_map(n: int) -> dict:
    nodes, per_row = [], 60
    for i in range(n):
        r, c = divmod(i, per_row)
        c = c if r % 2 == 0 else per_row - 1 - c
        nodes.append(_node(i, LABELS[(i // 7) % len(LABELS)], 0.7 * c, 0.7 * r))
    return _wrap(nodes)


def crowded_map(n: int, seed: int = 1) -> dict:
    rnd, nodes, x, y = random.Random(seed), [], 0.0, 0.0
    for i in range(n):
        x, y = x + rnd.uniform(-1, 1), y + rnd.uniform(-1, 1)
        nodes.append(_node(i, rnd.choice(LABELS), x, y))
    return _wrap(nodes)


def _wrap(nodes: list[dict]) -> dict:
    edges = [{"source": a["node_id"], "target": b["node_id"], "path": 0} for a, b in zip(nodes, nodes[1:])]
    return {"robot_id": "bench", "labels": LABELS, "nodes": nodes, "edges": edges, "pending": None, "dropped_nodes": 0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="200,1000,5000")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}")
    for kind, make in (("walk", walk_map), ("crowded", crowded_map)):
        for n in (int(s) for s in args.sizes.split(",")):
            m = make(n)
            best, size, examined = float("inf"), 0, 0
            for _ in range(args.repeat):
                before = mapsvg.WORK["examined"]
                t0 = time.perf_counter()
                svg = mapsvg.render(m)
                best = min(best, time.perf_counter() - t0)
                size, examined = len(svg), mapsvg.WORK["examined"] - before
            print(f"{kind:8s} {n:5d} nodes: {best:.3f} s, {size / 1e6:.2f} MB of SVG, {examined} boxes looked at", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
