"""Generate homes: build, render every view (on a pool of worker processes), write AVD folders.

Views are pure functions of (home, point, view), rendered in chunks of whole scan points and
collected in order, so the bytes do not depend on the number of workers. ``DEFAULT_SPLIT``
fixes the seeds and scene numbers of the default train/val/test homes.
"""

from __future__ import annotations

import io
import multiprocessing as mp
from dataclasses import dataclass, replace
from pathlib import Path

from PIL import Image

from scenepolicy.errors import UserError
from scenepolicy.sim.avd_writer import write_home
from scenepolicy.sim.home import VIEWS, HomeConfig, HomeModel, build_home, panel_density
from scenepolicy.sim.plan import SCENE_TYPES
from scenepolicy.sim.render import Camera, Renderer, bounding_boxes

JPEG_QUALITY = 90


@dataclass(frozen=True)
class GenConfig:
    home: HomeConfig = HomeConfig()
    camera: Camera = Camera()
    workers: int = 2


@dataclass(frozen=True)
class SplitPart:
    name: str
    seed: int
    homes: int
    first_scene: int
    photo_pool: str  # sub-folder of the split's photo root whose photos hang in these homes


# train 5, val 2 (checkpoint selection and tuning only), test 5; scene numbers unique across the split.
# The classifier homes add renders for the classifier's head only (`train head --extra-homes`):
# the policy never walks them. More rendered homes for the head lifted single-view accuracy on
# the test homes, for about 80 s of rendering.
# Training homes hang photos from the classifier's training pool; validation and test homes only
# photos it never trains on, so a panel cannot be recognised from memory.
DEFAULT_SPLIT: tuple[SplitPart, ...] = (
    SplitPart("train", 20261, 5, 1, "train"),
    SplitPart("val", 20262, 2, 6, "val"),
    SplitPart("test", 20263, 5, 8, "val"),
    SplitPart("classifier", 20264, 10, 13, "train"),
)
# what `make data` passes: the share of wall faces with a photo in the default homes
DEFAULT_SPLIT_PHOTO_PANELS = 1.0

_R: Renderer | None = None
_H: HomeModel | None = None


def _init(home: HomeModel, cam: Camera) -> None:
    global _R, _H
    _H, _R = home, Renderer(home.scene, cam)


def _render_point(p: int) -> list[tuple[bytes, list, dict]]:
    assert _R is not None and _H is not None
    x, z = _H.points[p]
    own = _H.point_room[p]
    out = []
    for k in range(VIEWS):
        r = _R.render(float(x), float(z), k * 30.0)
        buf = io.BytesIO()
        Image.fromarray(r.rgb).save(buf, "JPEG", quality=JPEG_QUALITY, optimize=False)
        boxes = bounding_boxes(r.obj)
        own_objs = sum(1 for b in boxes if _H.objs[b[4] - 1].room == own)
        info = {"own_objects": own_objs, "center_depth": round(r.center_depth, 3), "center_room": r.center_room,
                "through_door": bool(r.center_room >= 0 and r.center_room != own),
                "wall_min": round(r.wall_depth_min, 3), "objects": len(boxes)}
        out.append((buf.getvalue(), boxes, info))
    return out


def _build(job: tuple[int, int, HomeConfig]) -> HomeModel:
    return build_home(*job)


def build_homes(jobs: list[tuple[int, int]], cfg: GenConfig) -> list[HomeModel]:
    """``build_home(seed, index)`` for each job, on the worker pool (results in job order)."""
    full = [(seed, index, cfg.home) for seed, index in jobs]
    if cfg.workers <= 1 or len(full) <= 1:
        return [_build(j) for j in full]
    with mp.get_context("fork").Pool(min(cfg.workers, len(full))) as pool:
        return pool.map(_build, full, chunksize=1)


def render_home(home: HomeModel, cam: Camera, workers: int, progress=None) -> list[tuple[bytes, list, dict]]:
    """Every view of a home, point-major, rendered by ``workers`` processes (1: in this one)."""
    results: list[tuple[bytes, list, dict]] = []
    if workers <= 1:
        _init(home, cam)
        for p in range(home.n_points):
            results.extend(_render_point(p))
            if progress:
                progress.update(VIEWS)
        return results
    ctx = mp.get_context("fork")
    with ctx.Pool(workers, initializer=_init, initargs=(home, cam)) as pool:
        for views in pool.imap(_render_point, range(home.n_points), chunksize=4):
            results.extend(views)
            if progress:
                progress.update(VIEWS)
    return results


def generate(out: Path, n_homes: int, seed: int, cfg: GenConfig, first_scene: int = 1, desc: str = "homes",
             homes: list[HomeModel] | None = None) -> list[Path]:
    """Write ``n_homes`` homes (home i from ``(seed, i)``) under ``out``; returns their folders."""
    from scenepolicy.progress import progress_bar

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if homes is None:
        homes = build_homes([(seed, i) for i in range(n_homes)], cfg)
    total = sum(h.n_points for h in homes) * VIEWS
    paths = []
    with progress_bar(total=total, desc=f"rendering {desc}", unit="views", smoothing=0.1) as bar:
        for i, h in enumerate(homes):
            views = render_home(h, cfg.camera, cfg.workers, bar)
            extra = {"generator": {"seed": h.seed, "home_index": h.index, "photo_panels": round(panel_density(h.seed, h.index, cfg.home), 4),
                                   "photos": Path(cfg.home.photos).name if cfg.home.photos else None}}
            if cfg.home.label_map:
                extra["generator"]["label_map"] = dict(cfg.home.label_map)
            paths.append(write_home(out, first_scene + i, h, [v[0] for v in views], [v[1] for v in views],
                                    [v[2] for v in views], cfg.camera, extra))
    return paths


def check_split_types(part_homes: dict[str, list[HomeModel]]) -> None:
    """Every scene type must appear in the train and in the test homes."""
    for name in ("train", "test"):
        have = {r.type for h in part_homes.get(name, []) for r in h.plan.rooms}
        missing = sorted(set(SCENE_TYPES) - have)
        if missing:
            raise UserError(f"default split: the {name} homes have no {', '.join(missing)}; change DEFAULT_SPLIT seeds in sim/generate.py")


def split_photo_dirs(photo_root: str | Path, split: tuple[SplitPart, ...] = DEFAULT_SPLIT) -> dict[str, Path]:
    """Each part's photo folder under ``photo_root`` (e.g. places5/train for the training homes)."""
    root = Path(photo_root)
    dirs = {p.name: root / p.photo_pool for p in split}
    missing = sorted({str(d) for d in dirs.values() if not d.is_dir()})
    if missing:
        raise UserError(f"--photos {root}: with --split the folder needs the sub-folders "
                        f"{', '.join(sorted({p.photo_pool for p in split}))} (each with one folder per scene type); "
                        f"missing: {', '.join(missing)}")
    return dirs


def generate_split(out: Path, cfg: GenConfig, split: tuple[SplitPart, ...] = DEFAULT_SPLIT,
                   photo_root: str | Path | None = None) -> dict[str, list[Path]]:
    """Write the split's parts under ``out/<part>``; with ``photo_root``, each part's panels come from
    its own photo pool (``cfg.home.photo_panels`` of the wall faces)."""
    scenes = [p.first_scene + i for p in split for i in range(p.homes)]
    if len(set(scenes)) != len(scenes):
        raise UserError("default split: scene numbers repeat across parts")
    dirs = split_photo_dirs(photo_root, split) if photo_root is not None else {}
    cfgs = {p.name: replace(cfg, home=replace(cfg.home, photos=str(dirs[p.name]))) if dirs else cfg for p in split}
    homes = []
    for p in split:  # one pool per part: parts differ in their photo folder
        homes += build_homes([(p.seed, i) for i in range(p.homes)], cfgs[p.name])
    it = iter(homes)
    built = {p.name: [next(it) for _ in range(p.homes)] for p in split}
    check_split_types(built)
    return {p.name: generate(Path(out) / p.name, p.homes, p.seed, cfgs[p.name], p.first_scene, desc=p.name, homes=built[p.name])
            for p in split}

