"""The simulated home the ROS 2 live test (tests/ros2_live.py) drives its robot through, made with
the project's own environment (.venv), where the simulator lives:

    .venv/bin/python tests/ros2_scene.py OUT_DIR [--seed N] [--nodes N]

renders a small home (``scenepolicy sim generate``, no photos) into OUT_DIR/home and writes
OUT_DIR/scene.json: a walk through it, per node the 12 view images of its scan point in
clockwise order (``views[k + 1]`` is the view 30 degrees clockwise of ``views[k]``), the view the
robot arrives facing, the room, and a pose (REP 103: x, y in metres, yaw in radians,
counter-clockwise positive).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--nodes", type=int, default=14, help="nodes of the walk (paths joined end to end)")
    ap.add_argument("--size", type=int, default=160, help="image width and height in pixels")
    args = ap.parse_args(argv)

    from scenepolicy.data.avd import load_home
    from scenepolicy.data.paths import generate_paths

    home_dir = args.out / "home"
    if not home_dir.exists():
        subprocess.run([sys.executable, "-m", "scenepolicy.cli", "sim", "generate", "--out", str(home_dir), "--homes", "1",
                        "--seed", str(args.seed), "--rooms", "3", "--size", str(args.size), "--workers", "1"],
                       check=True, stdout=subprocess.DEVNULL)
    (folder,) = [p for p in home_dir.iterdir() if p.is_dir()]
    home = load_home(folder)
    nodes = []
    for path in generate_paths(home, 4, args.seed, min_nodes=5, max_nodes=8):
        for p, k in path:
            point = home.points[int(p)]
            nodes.append({"point": int(p), "view": int(k), "room": point.label,
                          "views": [str(home.image_path((int(p), j))) for j in range(12)],
                          # the view's heading, clockwise in the home's degrees -> REP 103 yaw
                          "pose": [point.position[0], point.position[1], -math.radians(30 * int(k))]})
            if len(nodes) == args.nodes:
                break
        if len(nodes) == args.nodes:
            break
    (args.out / "scene.json").write_text(json.dumps({"home": str(folder), "nodes": nodes}, indent=1))
    print(f"ros2_scene.py: {len(nodes)} nodes of {folder.name} in {args.out / 'scene.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
