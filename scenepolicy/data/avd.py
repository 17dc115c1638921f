"""Read home folders in the Active Vision Dataset (AVD) layout into :class:`scenepolicy.data.homes.Home`.

Real AVD scenes and the simulator's homes share one layout (``docs/FORMATS.md``) and are read
by the same code:

- scan points are the 12-view cycles of ``rotate_cw`` in ``annotations.json``;
- within a point the views run clockwise (``views[k + 1]`` is ``rotate_cw`` of ``views[k]``),
  starting at the view whose heading is closest to 0 degrees when ``image_structs.mat`` gives
  headings, else at the view with the smallest image name;
- positions are ``world_pos * scale`` (x, z) from ``image_structs.mat`` (the mean over the
  point's views), else (0, 0) with a note in ``Home.notes``;
- ``forward`` moves link a view to the view of another point the robot arrives at;
- labels come from ``scene_labels.json`` (AVD has none; see ``docs/FORMATS.md``).

Every problem a person can fix raises :class:`AVDError` naming the file and the fix.
No torch here (the serving install reads homes too); scipy is imported only to read
``image_structs.mat``.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path
from typing import Any

from scenepolicy.errors import UserError
from scenepolicy.data.homes import VIEWS_PER_POINT, Home, ScanPoint, ViewRef

MOVES: tuple[str, ...] = ("forward", "backward", "left", "right", "rotate_ccw", "rotate_cw")
LABELS_FILE = "scene_labels.json"
STRUCTS_FILE = "image_structs.mat"
FORMATS_DOC = "docs/FORMATS.md"
_FEW = 5  # how many offending names an error message lists


class AVDError(UserError):
    """A home folder that cannot be read; the message names the file and the fix."""


def is_home_dir(path: str | Path) -> bool:
    """A folder is a home when it has ``jpg_rgb/`` and ``annotations.json``."""
    path = Path(path)
    return (path / "jpg_rgb").is_dir() and (path / "annotations.json").is_file()


def _few(items: list[str] | set[str], n: int = _FEW) -> str:
    items = sorted(items)
    shown = ", ".join(items[:n])
    return shown + (f" (and {len(items) - n} more)" if len(items) > n else "")


# --------------------------------------------------------------------------- annotations


def _read_json(path: Path, what: str) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise AVDError(f"{path}: cannot read {what} ({e.strerror or e}); check the file's permissions") from e
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise AVDError(
            f"{path}: not valid JSON ({e.msg} at line {e.lineno}, column {e.colno}); "
            f"fix or re-create the file ({what}, see {FORMATS_DOC})"
        ) from e


def read_annotations(home_dir: Path) -> dict[str, dict[str, Any]]:
    """``annotations.json`` checked for shape: {image name: {move: name or '', ...}}."""
    path = home_dir / "annotations.json"
    if not path.is_file():
        raise AVDError(f"{path}: missing; a home folder needs annotations.json next to jpg_rgb/ (see {FORMATS_DOC})")
    data = _read_json(path, "the AVD annotations")
    if not isinstance(data, dict) or not data:
        raise AVDError(
            f"{path}: expected a JSON object keyed by image name "
            f"({{name: {{'rotate_cw': ..., 'forward': ..., ...}}}}), got "
            f"{'an empty object' if isinstance(data, dict) else type(data).__name__}; re-create the file"
        )
    for name, entry in data.items():
        if not isinstance(entry, dict):
            raise AVDError(f"{path}: entry {name!r} is {type(entry).__name__}, expected an object with the moves {', '.join(MOVES)}")
        for move in ("rotate_cw", "forward"):
            if move not in entry:
                raise AVDError(f"{path}: entry {name!r} has no {move!r}; every image needs the moves {', '.join(MOVES)} ('' where impossible)")
        for move in MOVES:
            target = entry.get(move, "")
            if target is None:
                target = ""
            if not isinstance(target, str):
                raise AVDError(f"{path}: entry {name!r}: {move!r} is {target!r}, expected an image name or ''")
    return data


# --------------------------------------------------------------------------- image_structs.mat


def _as_str(value: Any) -> str | None:
    import numpy as np

    if value is None:
        return None
    if isinstance(value, bytes):
        value = value.decode("utf-8", "replace")
    if isinstance(value, np.ndarray):
        if value.size != 1:
            return None
        value = value.reshape(-1)[0]
    if isinstance(value, (str, np.str_)):
        return str(value).strip() or None
    return None


def _cluster_key(value: Any) -> str | None:
    """A cluster id as the string a ``scene_labels.json`` key uses (``12.0`` -> ``"12"``)."""
    import numpy as np

    if isinstance(value, np.ndarray):
        if value.size != 1:
            return None
        value = value.reshape(-1)[0]
    if isinstance(value, (str, np.str_, bytes)):
        return _as_str(value)
    try:
        f = float(value)
    except (TypeError, ValueError):
        return None
    if not math.isfinite(f):
        return None
    return str(int(f)) if f == int(f) else repr(f)


def _vec3(value: Any) -> tuple[float, float, float] | None:
    import numpy as np

    try:
        a = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return None
    if a.size != 3 or not np.all(np.isfinite(a)):
        return None
    return float(a[0]), float(a[1]), float(a[2])


def _records(structs: Any) -> list[dict[str, Any]]:
    """Rows of an ``image_structs`` variable as dicts, whatever layout savemat/loadmat produced:
    a 1xN struct array (AVD's own), a cell array of structs, or one struct of per-field arrays."""
    import numpy as np
    from scipy.io.matlab import mat_struct

    def fields(s: Any) -> dict[str, Any]:
        if isinstance(s, mat_struct):
            return {f: getattr(s, f) for f in s._fieldnames}
        if isinstance(s, np.void) and s.dtype.names:
            return {f: s[f] for f in s.dtype.names}
        if isinstance(s, dict):
            return dict(s)
        raise TypeError(type(s).__name__)

    if isinstance(structs, np.ndarray) and structs.dtype.names:  # record array (struct_as_record=True)
        return [fields(s) for s in structs.reshape(-1)]
    if isinstance(structs, np.ndarray):
        return [fields(s) for s in structs.reshape(-1)]
    one = fields(structs)
    names = one.get("image_name")
    if isinstance(names, np.ndarray) and names.size > 1:  # one struct whose fields are columns
        n = names.size
        rows: list[dict[str, Any]] = []
        for i in range(n):
            row = {}
            for f, v in one.items():
                a = np.asarray(v)
                if a.dtype == object or a.dtype.kind in "US":
                    row[f] = a.reshape(-1)[i] if a.size == n else None
                elif a.ndim == 2 and a.shape[0] == n:
                    row[f] = a[i]
                elif a.ndim == 2 and a.shape[1] == n:
                    row[f] = a[:, i]
                elif a.size == n:
                    row[f] = a.reshape(-1)[i]
                else:
                    row[f] = None
            rows.append(row)
        return rows
    return [one]


def read_image_structs(path: Path) -> tuple[dict[str, dict[str, Any]], float]:
    """``image_structs.mat`` -> ({image name: {"world_pos", "direction", "cluster_id"}}, scale).

    Entries without a usable value for a field leave it None.
    """
    try:
        from scipy.io import loadmat
    except ModuleNotFoundError as e:
        raise AVDError(
            f"{path}: reading camera poses needs scipy, which is not installed; "
            f"pip install scipy (or the 'train' extra), or move the file away to load the home without poses"
        ) from e
    try:
        mat = loadmat(str(path), squeeze_me=True, struct_as_record=False)
    except Exception as e:  # scipy raises several types for a damaged file
        raise AVDError(f"{path}: cannot read this MATLAB file ({type(e).__name__}: {e}); re-create it or remove it") from e
    if "image_structs" not in mat:
        keys = sorted(k for k in mat if not k.startswith("__"))
        raise AVDError(f"{path}: no variable 'image_structs' (found {keys or 'none'}); AVD's file has image_structs and scale")
    scale_raw = mat.get("scale", 1.0)
    try:
        import numpy as np

        scale = float(np.asarray(scale_raw, dtype=float).reshape(-1)[0])
    except (TypeError, ValueError, IndexError) as e:
        raise AVDError(f"{path}: 'scale' is {scale_raw!r}, expected a number") from e
    if not math.isfinite(scale) or scale <= 0:
        raise AVDError(f"{path}: 'scale' is {scale}, expected a positive number")
    try:
        rows = _records(mat["image_structs"])
    except TypeError as e:
        raise AVDError(f"{path}: 'image_structs' is not a struct array ({e}); expected AVD's 1xN struct array") from e
    out: dict[str, dict[str, Any]] = {}
    for row in rows:
        name = _as_str(row.get("image_name"))
        if name is None:
            continue
        out[name] = {
            "world_pos": _vec3(row.get("world_pos")),
            "direction": _vec3(row.get("direction")),
            "cluster_id": _cluster_key(row.get("cluster_id")),
        }
    if not out:
        raise AVDError(f"{path}: 'image_structs' has no entry with an image_name; re-create the file or remove it")
    return out, scale


def heading_deg(direction: tuple[float, float, float]) -> float | None:
    """Yaw of a camera direction on the x-z ground plane, degrees in (-180, 180]."""
    dx, _, dz = direction
    if dx == 0.0 and dz == 0.0:
        return None
    h = math.degrees(math.atan2(dz, dx))
    return 180.0 if h == -180.0 else h


# --------------------------------------------------------------------------- scan points


def _rotation_cycles(ann_path: Path, ann: dict[str, dict[str, Any]]) -> list[list[str]]:
    """The ``rotate_cw`` cycles, each listed from its smallest name; errors unless all are 12 long."""
    assigned: set[str] = set()
    cycles: list[list[str]] = []
    for start in sorted(ann):
        if start in assigned:
            continue
        chain = [start]
        seen = {start}
        cur = start
        while True:
            nxt = ann[cur].get("rotate_cw") or ""
            if nxt == "":
                raise AVDError(
                    f"{ann_path}: the rotation chain from {start} stops after {len(chain)} view(s): "
                    f"{cur} has an empty 'rotate_cw'; every scan point needs {VIEWS_PER_POINT} views "
                    f"linked by rotate_cw in a closed cycle"
                )
            if nxt == start:
                break
            if nxt not in ann:
                raise AVDError(
                    f"{ann_path}: {cur} has rotate_cw {nxt}, which has no entry in annotations.json; "
                    f"add its entry (or fix the link) so the scan point of {start} closes after {VIEWS_PER_POINT} views"
                )
            if nxt in seen or nxt in assigned:
                raise AVDError(
                    f"{ann_path}: following rotate_cw from {start} reaches {nxt} again without returning to "
                    f"{start} (after {len(chain)} views); each image must be in exactly one cycle of "
                    f"{VIEWS_PER_POINT} views"
                )
            chain.append(nxt)
            seen.add(nxt)
            cur = nxt
            if len(chain) > VIEWS_PER_POINT:
                break
        if len(chain) != VIEWS_PER_POINT:
            size = f"{len(chain)} views" if len(chain) <= VIEWS_PER_POINT else f"more than {VIEWS_PER_POINT} views"
            raise AVDError(
                f"{ann_path}: the rotation cycle of {start} has {size}, expected {VIEWS_PER_POINT} "
                f"(30 degrees apart); fix the rotate_cw links of that scan point"
            )
        assigned.update(chain)
        cycles.append(chain)
    return cycles


def _check_images(home_dir: Path, ann_path: Path, ann: dict[str, dict[str, Any]]) -> list[str]:
    rgb = home_dir / "jpg_rgb"
    present = {p.name for p in rgb.iterdir() if p.is_file()}
    missing: set[str] = {n for n in ann if n not in present}
    refs: dict[str, str] = {}
    for name, entry in ann.items():
        for move in MOVES:
            target = entry.get(move) or ""
            if target and target not in present:
                missing.add(target)
                refs.setdefault(target, f"{name}.{move}")
    if missing:
        where = [f"{m} (from {refs[m]})" if m in refs and m not in ann else m for m in sorted(missing)]
        raise AVDError(
            f"{rgb}: {len(missing)} image(s) named in {ann_path.name} are absent: {_few(where)}; "
            f"copy the images into jpg_rgb/ or remove them from annotations.json"
        )
    notes = []
    extra = sorted(n for n in present if n.lower().endswith(".jpg") and n not in ann)
    if extra:
        notes.append(f"{len(extra)} image(s) in jpg_rgb/ without annotations were ignored: {_few(extra, 3)}")
    return notes


# --------------------------------------------------------------------------- labels


def _point_key(point_views: tuple[str, ...], cluster: str | None) -> str:
    return cluster if cluster is not None else min(point_views)


_SECTIONS = ("labels", "points", "images")
_FORMS = ('either flat, {"<image name>": "kitchen", ...} or {"<cluster_id>": "kitchen", ...}, or structured, '
          '{"labels": [...], "points": {"<cluster_id or image name>": "kitchen"}, "images": {"<image name>": "kitchen"}}')


def _structured_labels(path: Path, data: Any) -> dict[str, Any]:
    """``scene_labels.json`` in its structured form. The flat form (every key an image name or a
    cluster id, every value a label) becomes ``{"points": ...}`` for cluster ids and
    ``{"images": ...}`` for image names (which image of a point gets which key does not matter:
    the lookup below tells cluster ids from image names by the home's own ids and names)."""
    if not isinstance(data, dict):
        raise AVDError(f"{path}: expected a JSON object, got {type(data).__name__}; write it {_FORMS} (see {FORMATS_DOC})")
    if not data:
        raise AVDError(f"{path}: empty; give a label per scan point, {_FORMS} (see {FORMATS_DOC})")
    known = [k for k in data if k in _SECTIONS]
    others = [k for k in data if k not in _SECTIONS]
    if known and not others:
        return data
    if known and others:
        raise AVDError(
            f"{path}: mixes the structured form ({', '.join(repr(k) for k in known)}) with flat entries ({_few(others)}); "
            f"use one form: move the flat entries into \"points\" (cluster ids) or \"images\" (image names) (see {FORMATS_DOC})"
        )
    bad = [k for k, v in data.items() if not isinstance(v, str)]
    if bad:
        k = bad[0]
        raise AVDError(
            f"{path}: key {k!r} has a {type(data[k]).__name__} value, {data[k]!r:.60}; in the flat form every value is a label "
            f"string such as \"kitchen\", keyed by an image name or a cluster id; else write it structured, "
            f'{{"labels": [...], "points": {{...}}, "images": {{...}}}} (see {FORMATS_DOC})'
        )
    return {"flat": dict(data)}


def load_labels(
    path: str | Path,
    points: list[tuple[tuple[str, ...], list[str]]],
) -> tuple[list[str], tuple[str, ...]]:
    """Labels of scan points from ``scene_labels.json``.

    ``points``: per scan point, (its image names, its cluster ids as strings, maybe empty).
    Returns (label per point, declared label set or ()). See ``docs/FORMATS.md``.
    """
    path = Path(path)
    n = len(points)
    if not path.is_file():
        examples = [_point_key(v, c[0] if c else None) for v, c in points[:3]]
        raise AVDError(
            f"{path}: missing; AVD folders have no scene labels, so write this file with one entry per scan "
            f'point, e.g. {{"{examples[0] if examples else "<cluster_id>"}": "kitchen", ...}} '
            f"(keys: cluster_id from image_structs.mat or any image name of the point; see {FORMATS_DOC})"
        )
    data = _read_json(path, "scene labels")
    data = _structured_labels(path, data)

    declared: tuple[str, ...] = ()
    if "labels" in data:
        raw = data["labels"]
        if not isinstance(raw, list) or not raw or not all(isinstance(x, str) and x for x in raw):
            raise AVDError(f"{path}: 'labels' must be a non-empty list of label names, got {raw!r}")
        if len(set(raw)) != len(raw):
            dup = sorted(x for x, c in Counter(raw).items() if c > 1)
            raise AVDError(f"{path}: 'labels' lists {dup} more than once; list each label once")
        declared = tuple(raw)

    by_name: dict[str, int] = {}
    by_cluster: dict[str, list[int]] = {}
    for i, (views, clusters) in enumerate(points):
        for v in views:
            by_name[v] = i
            if v.lower().endswith(".jpg"):
                by_name.setdefault(v[:-4], i)
        for c in clusters:
            by_cluster.setdefault(c, []).append(i)

    def check_label(where: str, label: Any) -> str:
        if not isinstance(label, str) or not label:
            raise AVDError(f"{path}: {where} has label {label!r}; a label is a non-empty string such as 'kitchen'")
        if declared and label not in declared:
            raise AVDError(
                f"{path}: {where} has label {label!r}, which is not in the declared 'labels' {list(declared)}; "
                f"fix the label or add it to 'labels'"
            )
        return label

    def section(key: str) -> dict[str, Any]:
        value = data.get(key, {})
        if not isinstance(value, dict):
            raise AVDError(f"{path}: {key!r} must be an object {{key: label}}, got {type(value).__name__}")
        return value

    flat = "flat" in data

    def where(key: str, sec: str) -> str:
        return f"entry {key!r}" if flat else f"{sec}[{key!r}]"

    points_section, images_section = section("points"), section("images")
    if flat:  # the flat form: cluster ids as "points", image names as "images"
        points_section = {k: v for k, v in data["flat"].items() if k in by_cluster or k not in by_name}
        images_section = {k: v for k, v in data["flat"].items() if k not in points_section}

    from_points: dict[int, tuple[str, str]] = {}  # point -> (label, key)
    unmatched: list[str] = []
    for key, label in points_section.items():
        label = check_label(where(key, "points"), label)
        targets = by_cluster.get(key) or ([by_name[key]] if key in by_name else [])
        if not targets:
            unmatched.append(key)
            continue
        for i in targets:
            if i in from_points and from_points[i][0] != label:
                raise AVDError(
                    f"{path}: {where(from_points[i][1], 'points')} = {from_points[i][0]!r} and {where(key, 'points')} = {label!r} "
                    f"name the same scan point; keep one"
                )
            from_points[i] = (label, key)

    from_images: dict[int, tuple[str, str]] = {}  # point -> (label, image)
    for name, label in images_section.items():
        label = check_label(where(name, "images"), label)
        if name not in by_name:
            unmatched.append(name)
            continue
        i = by_name[name]
        if i in from_images and from_images[i][0] != label:
            raise AVDError(
                f"{path}: images {from_images[i][1]} ({from_images[i][0]!r}) and {name} ({label!r}) belong to one "
                f"scan point but disagree; a point has one label (the room the robot stands in)"
            )
        from_images[i] = (label, name)

    if unmatched:
        raise AVDError(
            f"{path}: {len(unmatched)} key(s) match no scan point of this home: {_few(unmatched)}; "
            f"keys are cluster_id values from image_structs.mat or image names from jpg_rgb/"
        )

    labels: list[str] = []
    missing: list[str] = []
    for i, (views, clusters) in enumerate(points):
        if i in from_images:
            labels.append(from_images[i][0])
        elif i in from_points:
            labels.append(from_points[i][0])
        else:
            labels.append("")
            missing.append(_point_key(views, clusters[0] if clusters else None))
    if missing:
        raise AVDError(
            f"{path}: {len(missing)} of {n} scan points have no label: {_few(missing)}; add an entry per point"
            + (f' (e.g. "{missing[0]}": "kitchen")' if flat else f' to "points" (e.g. "{missing[0]}": "kitchen")')
            + f", keyed by cluster_id or any image name of the point (see {FORMATS_DOC})"
        )
    return labels, declared


# --------------------------------------------------------------------------- homes


def _position_unit(points_raw: list) -> float:
    """1.0 when ``world_pos * scale`` is in metres, 0.001 when it is evidently in millimetres.

    AVD's own code comments disagree on the unit. Scan points of a home are 0.2-1 m apart: a
    median nearest-neighbour distance above 20 can only be millimetres."""
    xy = [pos for _, _, pos, _ in points_raw if pos != (0.0, 0.0)]
    if len(xy) < 2:
        return 1.0
    nearest = []
    for i, (x, z) in enumerate(xy):
        nearest.append(min(math.hypot(x - x2, z - z2) for j, (x2, z2) in enumerate(xy) if j != i))
    nearest.sort()
    return 0.001 if nearest[len(nearest) // 2] > 20.0 else 1.0


def load_home(path: str | Path) -> Home:
    """Read one home folder (real AVD or simulated) into a :class:`Home`."""
    home_dir = Path(path)
    if not home_dir.exists():
        raise AVDError(f"{home_dir}: no such folder; pass a home folder (with jpg_rgb/ and annotations.json, see {FORMATS_DOC})")
    if not home_dir.is_dir():
        raise AVDError(f"{home_dir}: not a folder; pass a home folder (with jpg_rgb/ and annotations.json)")
    if not (home_dir / "jpg_rgb").is_dir():
        raise AVDError(f"{home_dir}: no jpg_rgb/ folder; a home folder keeps its RGB views in jpg_rgb/ (see {FORMATS_DOC})")
    ann_path = home_dir / "annotations.json"
    ann = read_annotations(home_dir)
    notes = _check_images(home_dir, ann_path, ann)
    cycles = _rotation_cycles(ann_path, ann)

    structs: dict[str, dict[str, Any]] = {}
    scale = 1.0
    mat_path = home_dir / STRUCTS_FILE
    if mat_path.is_file():
        raw, scale = read_image_structs(mat_path)
        for name, rec in raw.items():  # AVD names carry .jpg; accept names without it too
            key = name if name in ann or not (name + ".jpg") in ann else name + ".jpg"
            structs[key] = rec
    else:
        notes.append(f"no {STRUCTS_FILE}: positions are (0, 0), headings unknown, labels keyed by image name")

    points_raw: list[tuple[tuple[str, ...], list[str], tuple[float, float], tuple[float, ...]]] = []
    no_pose = 0
    no_heading = 0
    for cycle in cycles:
        recs = [structs.get(v) for v in cycle]
        headings = [heading_deg(r["direction"]) if r and r["direction"] else None for r in recs]
        if structs and all(h is not None for h in headings):
            start = min(range(VIEWS_PER_POINT), key=lambda k: (abs(headings[k]), cycle[k]))
        else:
            if structs:
                no_heading += 1
            start = 0  # cycle lists start at their smallest name
        views = tuple(cycle[start:] + cycle[:start])
        hs = tuple(headings[start:] + headings[:start]) if all(h is not None for h in headings) and structs else ()
        poses = [r["world_pos"] for r in recs if r and r["world_pos"]]
        if poses:
            position = (
                sum(p[0] for p in poses) / len(poses) * scale,
                sum(p[2] for p in poses) / len(poses) * scale,
            )
        else:
            position = (0.0, 0.0)
            if structs:
                no_pose += 1
        clusters = [r["cluster_id"] for r in recs if r and r["cluster_id"] is not None]
        ordered_clusters = [c for c, _ in Counter(clusters).most_common()]
        points_raw.append((views, ordered_clusters, position, hs))
    if no_heading:
        notes.append(f"{no_heading} scan point(s) lack directions in {STRUCTS_FILE}: views start at the smallest image name")
    if no_pose:
        notes.append(f"{no_pose} scan point(s) lack world_pos in {STRUCTS_FILE}: their position is (0, 0)")
    split = sum(1 for _, c, _, _ in points_raw if len(c) > 1)
    if split:
        notes.append(f"{split} scan point(s) have views with different cluster_id values; the most common one is used")

    unit = _position_unit(points_raw)
    if unit != 1.0:
        points_raw = [(v, c, (pos[0] * unit, pos[1] * unit), hs) for v, c, pos, hs in points_raw]
        notes.append(
            f"world_pos * scale in {STRUCTS_FILE} looks like millimetres (neighbouring points are metres apart "
            f"only after dividing by 1000): positions were converted to metres"
        )
    points_raw.sort(key=lambda p: min(p[0]))
    labels, declared = load_labels(home_dir / LABELS_FILE, [(v, c) for v, c, _, _ in points_raw])

    points = [
        ScanPoint(
            index=i,
            cluster_id=clusters[0] if clusters else min(views),
            views=views,
            position=position,
            label=labels[i],
            headings_deg=hs,
        )
        for i, (views, clusters, position, hs) in enumerate(points_raw)
    ]
    view_of: dict[str, ViewRef] = {name: (p.index, k) for p in points for k, name in enumerate(p.views)}
    forward: dict[ViewRef, ViewRef] = {}
    same_point = 0
    for name, ref in view_of.items():
        target = ann[name].get("forward") or ""
        if not target:
            continue
        if target not in view_of:  # present in jpg_rgb (checked) but not annotated
            raise AVDError(f"{ann_path}: {name} moves forward to {target}, which has no entry; add its entry or clear the link")
        dest = view_of[target]
        if dest[0] == ref[0]:
            same_point += 1
            continue
        forward[ref] = dest
    if same_point:
        notes.append(f"{same_point} forward move(s) inside one scan point were ignored")

    home = Home(
        name=home_dir.name,
        root=home_dir,
        points=points,
        forward=forward,
        view_of=view_of,
        labels=declared,
    )
    home.notes.extend(notes)
    return home


def load_homes(root: str | Path) -> list[Home]:
    """Every home folder directly under ``root`` (sorted by name); ``root`` may itself be a home."""
    root = Path(root)
    if not root.exists():
        raise AVDError(f"{root}: no such folder; pass a home folder or a folder of home folders (make data writes data/homes/...)")
    if not root.is_dir():
        raise AVDError(f"{root}: not a folder; pass a home folder or a folder of home folders")
    if is_home_dir(root):
        return [load_home(root)]
    children = sorted((p for p in root.iterdir() if p.is_dir()), key=lambda p: p.name)
    homes = [load_home(p) for p in children if is_home_dir(p)]
    if homes:
        return homes
    partial = [p.name for p in children if (p / "jpg_rgb").is_dir() or (p / "annotations.json").is_file()]
    nested = [p.name for p in children if any(is_home_dir(q) for q in p.iterdir() if q.is_dir())]
    hint = ""
    if partial:
        hint += f"; these lack jpg_rgb/ or annotations.json: {_few(partial)}"
    if nested:
        hint += f"; these sub-folders hold homes, pass one of them: {_few([str(root / n) for n in nested])}"
    raise AVDError(f"{root}: no home folder (with jpg_rgb/ and annotations.json) in it or directly under it{hint}")
