"""Write a rendered home in the Active Vision Dataset layout (see docs/FORMATS.md).

Byte-for-byte deterministic: JSON with sorted keys, fixed JPEG settings, and the one
time-stamp scipy puts into a .mat header replaced by a fixed text.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import scipy.io

from scenepolicy.sim.home import VIEWS, HomeModel
from scenepolicy.sim.render import Camera

STRUCT_FIELDS = (
    "image_name", "t", "R", "world_pos", "direction", "quat", "scaled_world_pos", "image_id",
    "camera_id", "cluster_id", "rotate_cw", "rotate_ccw", "translate_forward", "translate_backward",
    "translate_right", "translate_left",
)
MAT_HEADER = b"MATLAB 5.0 MAT-file, written by scenepolicy sim (AVD image_structs layout)"


def image_name(scene: int, point: int, view: int, scan: int = 1) -> str:
    return f"0{scene:03d}{scan}{point * VIEWS + view + 1:08d}01.jpg"


def home_dir_name(scene: int, scan: int = 1) -> str:
    return f"Home_{scene:03d}_{scan}"


def camera_pose(x: float, z: float, yaw_deg: float, cam_h: float):
    """COLMAP-style world-to-camera rotation R (rows: right, down, forward), t = -R C,
    the unit direction and the (w, x, y, z) quaternion of R."""
    a = math.radians(yaw_deg)
    d = np.array([math.cos(a), 0.0, math.sin(a)])
    right = np.array([-math.sin(a), 0.0, math.cos(a)])
    down = np.array([0.0, -1.0, 0.0])
    R = np.stack([right, down, d])
    C = np.array([x, cam_h, z])
    t = -R @ C
    # quaternion from a rotation matrix (R is proper: det +1)
    tr = np.trace(R)
    if tr > 0:
        S = math.sqrt(tr + 1.0) * 2
        q = (0.25 * S, (R[2, 1] - R[1, 2]) / S, (R[0, 2] - R[2, 0]) / S, (R[1, 0] - R[0, 1]) / S)
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        S = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = ((R[2, 1] - R[1, 2]) / S, 0.25 * S, (R[0, 1] + R[1, 0]) / S, (R[0, 2] + R[2, 0]) / S)
    elif R[1, 1] > R[2, 2]:
        S = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = ((R[0, 2] - R[2, 0]) / S, (R[0, 1] + R[1, 0]) / S, 0.25 * S, (R[1, 2] + R[2, 1]) / S)
    else:
        S = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = ((R[1, 0] - R[0, 1]) / S, (R[0, 2] + R[2, 0]) / S, (R[1, 2] + R[2, 1]) / S, 0.25 * S)
    return R, t, d, C, np.asarray(q)


def _dump(path: Path, obj) -> None:
    path.write_text(json.dumps(obj, indent=1, sort_keys=True) + "\n")


def write_home(out_root: Path, scene: int, home: HomeModel, jpegs: list[bytes], boxes: list[list],
               infos: list[dict], cam: Camera, extra: dict) -> Path:
    """All files of one home folder; ``jpegs``/``boxes``/``infos`` are per view, point-major."""
    root = Path(out_root) / home_dir_name(scene)
    (root / "jpg_rgb").mkdir(parents=True, exist_ok=True)
    n = home.n_points
    names = [[image_name(scene, p, k) for k in range(VIEWS)] for p in range(n)]
    for p in range(n):
        for k in range(VIEWS):
            (root / "jpg_rgb" / names[p][k]).write_bytes(jpegs[p * VIEWS + k])

    def target(move: str, p: int, k: int) -> str:
        q = int(home.links[move][p, k])
        return names[q][k] if q >= 0 else ""

    ann = {}
    for p in range(n):
        for k in range(VIEWS):
            ann[names[p][k]] = {
                "bounding_boxes": boxes[p * VIEWS + k],
                "forward": target("forward", p, k),
                "backward": target("backward", p, k),
                "left": target("left", p, k),
                "right": target("right", p, k),
                "rotate_cw": names[p][(k + 1) % VIEWS],
                "rotate_ccw": names[p][(k - 1) % VIEWS],
            }
    _dump(root / "annotations.json", ann)

    # image_structs.mat: 1xN struct array in AVD's field order, plus scale
    dt = np.dtype([(f, object) for f in STRUCT_FIELDS])
    structs = np.empty((1, n * VIEWS), dtype=dt)
    for p in range(n):
        x, z = home.points[p]
        for k in range(VIEWS):
            R, t, d, C, q = camera_pose(float(x), float(z), k * 30.0, cam.height_m)
            i = p * VIEWS + k
            structs[0, i] = (
                names[p][k], t.reshape(3, 1), R, C.reshape(3, 1), d.reshape(3, 1), q.reshape(1, 4),
                C.reshape(3, 1), float(i + 1), 1.0, float(p + 1),
                names[p][(k + 1) % VIEWS], names[p][(k - 1) % VIEWS],
                target("forward", p, k), target("backward", p, k), target("right", p, k), target("left", p, k),
            )
    buf = io.BytesIO()
    scipy.io.savemat(buf, {"image_structs": structs, "scale": 1.0}, do_compression=False, oned_as="column")
    raw = bytearray(buf.getvalue())
    raw[:116] = MAT_HEADER.ljust(116, b" ")  # the header's text carries a time stamp otherwise
    (root / "image_structs.mat").write_bytes(bytes(raw))

    _dump(root / "scene_labels.json", {
        "labels": list(home.labels),
        "points": {str(p + 1): home.label(p) for p in range(n)},
    })

    f = cam.focal
    (root / "cameras.txt").write_text(
        "# Camera list with one line of data per camera:\n"
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[] (fx, fy, cx, cy, k1, k2, p1, p2)\n"
        "# Number of cameras: 1\n"
        f"1 OPENCV {cam.width} {cam.height} {f:.6f} {f:.6f} {cam.width / 2:.6f} {cam.height / 2:.6f} 0 0 0 0\n"
    )

    plan = home.plan
    r6 = lambda v: round(float(v), 6)  # noqa: E731
    floor_plan = {
        "format": "scenepolicy-sim-home/1",
        "coordinates": "metres on the ground plane (x, z), y up; heading = atan2(dz, dx), view k has heading 30*k degrees (clockwise seen from above)",
        "seed": home.seed, "index": home.index, "attempt": home.attempt, "scene": scene,
        "spacing": plan.spacing, "ceiling": plan.ceiling,
        "camera": {"width": cam.width, "height": cam.height, "hfov_deg": cam.hfov_deg, "height_m": cam.height_m},
        "bounds": [r6(v) for v in plan.bounds],
        "rooms": [{"index": r.index, "type": r.type, "rect": [r6(r.x0), r6(r.z0), r6(r.x1), r6(r.z1)]} for r in plan.rooms],
        "doors": [{"rooms": list(d.rooms), "axis": d.axis, "line": r6(d.line), "span": [r6(d.a), r6(d.b)],
                   "center": [r6(c) for c in d.center]} for d in plan.doors],
        "walls": [{"p0": [r6(w.x0), r6(w.z0)], "p1": [r6(w.x1), r6(w.z1)], "room": w.room, "kind": w.kind} for w in plan.faces],
        "furniture": [{"id": i + 1, "kind": o.kind, "room": o.room, "footprint": [r6(v) for v in o.footprint],
                       "height": r6(max(p.y1 for p in o.parts)), "obstacle": o.obstacle} for i, o in enumerate(home.objs)],
        "photo_panels": [{"wall": pn.face, "photo": pn.source} for pn in home.panels],
        "points": [{"index": p, "cluster_id": p + 1, "position": [r6(home.points[p][0]), r6(home.points[p][1])],
                    "room": home.point_room[p], "label": home.label(p),
                    "views": [infos[p * VIEWS + k] for k in range(VIEWS)]} for p in range(n)],
        **extra,
    }
    _dump(root / "home.json", floor_plan)
    return root

