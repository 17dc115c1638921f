"""Write a small home folder in the real Active Vision Dataset layout, for tests.

What it writes is what AVD ships (plus our ``scene_labels.json``):

- ``jpg_rgb/<15 digits>.jpg``: tiny JPEGs named like AVD's (``0`` home, scene, scan, an
  8-digit image index, ``01``); within a point the smallest name is *not* always the view at
  heading 0 (as in AVD), so the loader must order views by heading;
- ``annotations.json`` with all six moves and bounding boxes per image;
- ``image_structs.mat`` written with ``scipy.io.savemat``: ``image_structs`` a 1xN struct
  array with AVD's fields in AVD's order (column vectors for positions, a 3x3 ``R``,
  numeric ``cluster_id``...) and ``scale``;
- ``scene_labels.json`` keyed by cluster id (or by image names).

Geometry: points on a grid (``cols`` columns, ``spacing`` metres apart), view ``k`` of every
point faces heading ``30 * k`` degrees (+ a little jitter), ``rotate_cw`` goes from view ``k`` to
``k + 1``. The grid is split into rooms by column (``rooms``: one label per column band);
``doors`` (rows) limits where moves may cross from one room to the next. A forward move goes
to the nearest point within 20 degrees of the heading and arrives facing the same way.

Use from a test: ``from avd_fixture import write_avd_folder`` (``tests/`` is on ``sys.path``
under pytest) and see ``fixture_view_name`` / ``fixture_point_xy`` for what to expect.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from PIL import Image

VIEWS = 12
FIELDS = (
    "image_name", "t", "R", "world_pos", "direction", "quat", "scaled_world_pos", "image_id",
    "camera_id", "cluster_id", "rotate_cw", "rotate_ccw", "translate_forward", "translate_backward",
    "translate_right", "translate_left",
)
DEFAULT_LABEL_SET = ("bathroom", "bedroom", "dining_room", "kitchen", "living_room")


def name_shift(p: int) -> int:
    """Which view of point ``p`` gets the point's smallest image name (0 only for some points)."""
    return (5 * p) % VIEWS


def fixture_view_name(p: int, k: int, scene: int = 1, scan: int = 1, first_index: int = 1) -> str:
    """AVD-style name of view ``k`` (heading about ``30 k``) of fixture point ``p``."""
    index = first_index + p * VIEWS + (k - name_shift(p)) % VIEWS
    return f"0{scene:03d}{scan}{index:08d}01.jpg"


def fixture_cols(n_points: int, cols: int | None = None) -> int:
    return cols if cols else max(1, math.ceil(math.sqrt(n_points)))


def fixture_point_xy(p: int, n_points: int, cols: int | None = None, spacing: float = 0.5) -> tuple[float, float]:
    """Metric ground-plane position (x, z) of fixture point ``p``."""
    c = fixture_cols(n_points, cols)
    return (p % c) * spacing, (p // c) * spacing


def fixture_room(p: int, n_points: int, cols: int | None, n_rooms: int) -> int:
    c = fixture_cols(n_points, cols)
    return min(n_rooms - 1, (p % c) * n_rooms // c)


def fixture_cluster_id(p: int) -> int:
    return 100 + 7 * p


def _rot_y(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def write_avd_folder(
    root: str | Path,
    n_points: int = 6,
    *,
    name: str = "Home_001_1",
    scene: int = 1,
    scan: int = 1,
    cols: int | None = None,
    spacing: float = 0.5,
    scale: float = 2.5,
    scale_unit: float = 1.0,
    rooms: tuple[str, ...] = ("kitchen", "living_room"),
    doors: tuple[int, ...] | None = None,
    labels_by: str = "cluster",
    declare_labels: bool = True,
    with_mat: bool = True,
    with_labels: bool = True,
    image_size: int = 8,
    seed: int = 0,
) -> Path:
    """Write ``root/name`` as an AVD scene; returns the home folder.

    ``labels_by``: ``"cluster"`` (``points`` keyed by cluster id; by the point's smallest image
    name when ``with_mat`` is False), ``"image"`` (``images`` for every view), ``"name"``
    (``points`` keyed by one image name of each point). ``scale_unit``: what one metre is in
    ``world_pos * scale`` (1000 for a file whose scale gives millimetres).
    """
    rng = np.random.default_rng(seed)
    home = Path(root) / name
    rgb = home / "jpg_rgb"
    rgb.mkdir(parents=True, exist_ok=True)
    c = fixture_cols(n_points, cols)
    xy = [fixture_point_xy(p, n_points, cols, spacing) for p in range(n_points)]
    room = [fixture_room(p, n_points, cols, len(rooms)) for p in range(n_points)]

    def vname(p: int, k: int) -> str:
        return fixture_view_name(p, k % VIEWS, scene, scan)

    def move(p: int, heading_deg: float) -> int | None:
        """Nearest point within 20 degrees of ``heading_deg`` and 2.3 spacings, if reachable."""
        h = math.radians(heading_deg)
        best = None
        for q in range(n_points):
            if q == p:
                continue
            dx, dz = xy[q][0] - xy[p][0], xy[q][1] - xy[p][1]
            d = math.hypot(dx, dz)
            if d > 2.3 * spacing:
                continue
            cos_a = (dx * math.cos(h) + dz * math.sin(h)) / d
            if cos_a < math.cos(math.radians(20)):
                continue
            if room[q] != room[p] and doors is not None:
                # crossing a room boundary: only through a door row, moving along that row
                if not (q // c == p // c and p // c in doors):
                    continue
            if best is None or d < best[0]:
                best = (d, q)
        return None if best is None else best[1]

    annotations: dict[str, dict] = {}
    structs = []
    for p in range(n_points):
        for k in range(VIEWS):
            n = vname(p, k)
            fwd, back = move(p, 30 * k), move(p, 30 * k + 180)
            left, right = move(p, 30 * k - 90), move(p, 30 * k + 90)
            boxes = []
            if k % 3 == 0:
                boxes.append([1, 1, 5, 6, int(1 + (p + k) % 5), int(1 + k % 5)])
            annotations[n] = {
                "bounding_boxes": boxes,
                "forward": "" if fwd is None else vname(fwd, k),
                "backward": "" if back is None else vname(back, k),
                "left": "" if left is None else vname(left, k),
                "right": "" if right is None else vname(right, k),
                "rotate_ccw": vname(p, k - 1),
                "rotate_cw": vname(p, k + 1),
            }
            colour = (40 + 200 * room[p] // max(1, len(rooms) - 1), (20 * k) % 256, (37 * p) % 256)
            Image.new("RGB", (image_size, image_size), colour).save(rgb / n, quality=90)

            heading = math.radians(30 * k + rng.uniform(-4, 4))
            direction = np.array([math.cos(heading), rng.uniform(-0.05, 0.05), math.sin(heading)])
            direction /= np.linalg.norm(direction)
            jitter = rng.uniform(-0.02, 0.02, size=2)
            world = np.array([(xy[p][0] + jitter[0]), -0.51, (xy[p][1] + jitter[1])]) * scale_unit / scale
            R = _rot_y(-heading)
            t = -R @ world
            structs.append(
                {
                    "image_name": n,
                    "t": t.reshape(3, 1),
                    "R": R,
                    "world_pos": world.reshape(3, 1),
                    "direction": direction.reshape(3, 1),
                    "quat": np.array([math.cos(-heading / 2), 0.0, math.sin(-heading / 2), 0.0]),
                    "scaled_world_pos": (world * scale).reshape(3, 1),
                    "image_id": float(p * VIEWS + k + 1),
                    "camera_id": 1.0,
                    "cluster_id": float(fixture_cluster_id(p)),
                    "rotate_cw": annotations[n]["rotate_cw"],
                    "rotate_ccw": annotations[n]["rotate_ccw"],
                    "translate_forward": annotations[n]["forward"],
                    "translate_backward": annotations[n]["backward"],
                    "translate_right": annotations[n]["right"],
                    "translate_left": annotations[n]["left"],
                }
            )
    # AVD's annotations.json is keyed in image order; write it sorted by name
    (home / "annotations.json").write_text(json.dumps(dict(sorted(annotations.items()))))

    if with_mat:
        from scipy.io import savemat

        arr = np.zeros((1, len(structs)), dtype=[(f, object) for f in FIELDS])
        for i, s in enumerate(structs):
            for f in FIELDS:
                arr[0, i][f] = s[f]
        savemat(str(home / "image_structs.mat"), {"image_structs": arr, "scale": float(scale)})

    (home / "cameras.txt").write_text(
        "# Camera list with one line of data per camera:\n"
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
        f"1 OPENCV {image_size} {image_size} 1049.0 1049.0 {image_size / 2} {image_size / 2} 0 0 0 0\n"
    )

    if with_labels:
        labels: dict = {}
        if declare_labels:
            labels["labels"] = list(DEFAULT_LABEL_SET)
        if labels_by == "cluster":
            key = (lambda p: str(fixture_cluster_id(p))) if with_mat else (lambda p: min(vname(p, k) for k in range(VIEWS)))
            labels["points"] = {key(p): rooms[room[p]] for p in range(n_points)}
        elif labels_by == "name":
            labels["points"] = {vname(p, 3): rooms[room[p]] for p in range(n_points)}
        elif labels_by == "image":
            labels["images"] = {vname(p, k): rooms[room[p]] for p in range(n_points) for k in range(VIEWS)}
        else:
            raise ValueError(f"labels_by must be 'cluster', 'name' or 'image', not {labels_by!r}")
        (home / "scene_labels.json").write_text(json.dumps(labels, indent=1))
    return home


def write_small_homes(root: str | Path, scenes: tuple[int, ...]) -> Path:
    """Homes ``Home_<scene>_1`` of 12 points (a bathroom and a kitchen, 16 px views) under ``root``,
    the smallest that Gymnasium envs walk paths of 4-12 nodes in; returns ``root``."""
    for i, scene in enumerate(scenes):
        write_avd_folder(root, n_points=12, name=f"Home_{scene:03d}_1", scene=scene, cols=4, image_size=16,
                         rooms=("bathroom", "kitchen"), seed=i)
    return Path(root)
