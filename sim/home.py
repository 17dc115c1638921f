"""One procedural home end to end, before rendering: plan, materials, furniture, photo panels,
scan points and the move links between them.

Randomness is split into independent streams (plan, materials, furniture, panels) seeded from
``(seed, attempt, stream)``, so turning photo panels on does not change the home's layout, and a
home whose scan-point count falls outside the wanted range is simply drawn again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from scenepolicy.errors import UserError
from scenepolicy.sim import textures as tx
from scenepolicy.sim.furnishing import furnish
from scenepolicy.sim.materials import Palette, make_palette
from scenepolicy.sim.object_textures import ObjectMaterials
from scenepolicy.sim.placement import PlacementError
from scenepolicy.sim.plan import DOOR_MARGIN, SCENE_TYPES, Plan, make_plan
from scenepolicy.sim.primitives import Box, Obj
from scenepolicy.sim.scene import Panel, Scene, compile_scene

VIEWS = 12


class NoHomeError(UserError, RuntimeError):
    """The constraints (rooms, scan points, spacing) admit no home."""

MOVES = {"forward": 0.0, "backward": 180.0, "left": -90.0, "right": 90.0}
PHOTO_EXTS = (".jpg", ".jpeg", ".png")
# Photo panels are large, like a view into a real room. On test homes 8 and 9, with one
# classifier: 0.8-1.4 m frames at most 1 m high on 70% of the faces gave single views 0.528;
# these sizes gave 0.554 on 70% and 0.603 on every face.
PANEL_WIDTH = (1.4, 2.4)  # metres, capped by the face's length less 0.3 m
PANEL_HEIGHT_MAX = 1.4


@dataclass(frozen=True)
class HomeConfig:
    spacing: float = 0.4  # scan grid step, metres
    rooms: tuple[int, int] = (3, 8)  # inclusive range of room counts
    points: tuple[int, int] = (150, 300)  # wanted scan points per home (at spacing 0.4; scaled otherwise)
    wall_clear: float = 0.3  # scan points keep this far from wall faces (doorway points excepted)
    furniture_clear: float = 0.2  # ... and from furniture footprints
    ceiling: float = 2.5
    camera_height: float = 1.3
    photo_panels: float = 0.0  # fraction of wall faces with a photo
    # when set, each home draws its own fraction uniformly from this range (photo_panels ignored)
    photo_panels_range: tuple[float, float] | None = None
    photos: str | None = None  # folder with one sub-folder of photos per label
    # room type -> label (sim.label_map); None: the five scene types, each its own label
    label_map: tuple[tuple[str, str], ...] | None = None
    link_radius: float = 1.6  # forward moves reach at most link_radius * spacing
    link_angle: float = 20.0  # ... within this many degrees of the heading


@dataclass
class HomeModel:
    seed: int
    index: int
    attempt: int
    plan: Plan
    palette: Palette
    objs: list[Obj]
    panels: list[Panel]
    scene: Scene
    points: np.ndarray  # (N, 2) x, z
    point_room: list[int]
    links: dict[str, np.ndarray] = field(default_factory=dict)  # move -> (N, 12) target point or -1
    label_map: tuple[tuple[str, str], ...] | None = None  # room type -> label (None: the type is the label)

    @property
    def n_points(self) -> int:
        return len(self.points)

    def label_of_type(self, room_type: str) -> str:
        return dict(self.label_map).get(room_type, room_type) if self.label_map else room_type

    def label(self, p: int) -> str:
        return self.label_of_type(self.plan.rooms[self.point_room[p]].type)

    @property
    def labels(self) -> tuple[str, ...]:
        """The home's label set: every label of its map (absent labels included), sorted."""
        if self.label_map:
            return tuple(sorted({lab for _, lab in self.label_map}))
        from scenepolicy.actions import DEFAULT_LABELS

        return tuple(DEFAULT_LABELS)


def _rng(seed: int, index: int, attempt: int, stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, index, attempt, stream]))


def list_photos(photos: str | Path, labels) -> dict[str, list[Path]]:
    """Photo files per scene type, sorted by name (deterministic)."""
    root = Path(photos)
    out = {}
    for lab in labels:
        d = root / lab
        files = sorted(p for p in d.iterdir() if p.suffix.lower() in PHOTO_EXTS) if d.is_dir() else []
        out[lab] = files
    return out


def _blocking_rects(objs: list[Obj], cam_h: float) -> list[tuple[float, float, float, float]]:
    """Footprints of parts the robot cannot stand in (rugs, wall cabinets, lamps overhead excepted)."""
    out = []
    for o in objs:
        if not o.obstacle:
            continue
        for p in o.parts:
            if p.y0 >= cam_h + 0.1:
                continue
            if isinstance(p, Box):
                out.append((p.x0, p.z0, p.x1, p.z1))
            else:
                out.append((p.cx - p.r, p.cz - p.r, p.cx + p.r, p.cz + p.r))
    return out


def scan_points(plan: Plan, objs: list[Obj], cfg: HomeConfig) -> tuple[np.ndarray, list[int]]:
    """Grid points (spacing * k) in each room, clear of walls and furniture; the point rows on
    both sides of a doorway are kept even though they are close to the wall line."""
    s = plan.spacing
    rects = np.asarray(_blocking_rects(objs, cfg.camera_height), np.float64).reshape(-1, 4)
    fc = cfg.furniture_clear
    pts, rooms = [], []
    for r in plan.rooms:
        ix0, iz0, ix1, iz1 = r.inner
        xs = [k * s for k in range(math.ceil(r.x0 / s), math.floor(r.x1 / s) + 1) if r.x0 < k * s < r.x1]
        zs = [k * s for k in range(math.ceil(r.z0 / s), math.floor(r.z1 / s) + 1) if r.z0 < k * s < r.z1]
        doors = [d for d in plan.doors if r.index in d.rooms]
        for z in zs:
            for x in xs:
                dxm, dxp, dzm, dzp = x - ix0, ix1 - x, z - iz0, iz1 - z
                ok_x = min(dxm, dxp) >= cfg.wall_clear
                ok_z = min(dzm, dzp) >= cfg.wall_clear
                if not (ok_x and ok_z):
                    door_ok = False
                    for d in doors:
                        if d.axis == "x" and ok_z and abs(x - d.line) <= s * 0.5 + 1e-6 and d.a + DOOR_MARGIN <= z <= d.b - DOOR_MARGIN:
                            door_ok = True
                        if d.axis == "z" and ok_x and abs(z - d.line) <= s * 0.5 + 1e-6 and d.a + DOOR_MARGIN <= x <= d.b - DOOR_MARGIN:
                            door_ok = True
                    if not door_ok:
                        continue
                if len(rects) and np.any((x > rects[:, 0] - fc) & (x < rects[:, 2] + fc) & (z > rects[:, 1] - fc) & (z < rects[:, 3] + fc)):
                    continue
                pts.append((round(x, 6), round(z, 6)))
                rooms.append(r.index)
    return np.asarray(pts, np.float64).reshape(-1, 2), rooms


def _seg_rect(p, q, r) -> bool:
    """Does segment p-q pass through the rectangle r (Liang-Barsky)?"""
    t0, t1 = 0.0, 1.0
    dx, dz = q[0] - p[0], q[1] - p[1]
    for pk, qk in ((-dx, p[0] - r[0]), (dx, r[2] - p[0]), (-dz, p[1] - r[1]), (dz, r[3] - p[1])):
        if abs(pk) < 1e-12:
            if qk < 0:
                return False
            continue
        t = qk / pk
        if pk < 0:
            t0 = max(t0, t)
        else:
            t1 = min(t1, t)
        if t0 > t1:
            return False
    return True


def _segs_crossed(a, b, f0: np.ndarray, f1: np.ndarray) -> np.ndarray:
    """Does segment a-b intersect segment f0[i]-f1[i] (touching counts), for every i?"""
    eps = 1e-9

    def cross(o, u, v):
        return (u[..., 0] - o[..., 0]) * (v[..., 1] - o[..., 1]) - (u[..., 1] - o[..., 1]) * (v[..., 0] - o[..., 0])

    A, B = np.asarray(a, float), np.asarray(b, float)
    d1, d2 = cross(f0, f1, A), cross(f0, f1, B)
    d3, d4 = cross(A, B, f0), cross(A, B, f1)
    proper = (((d1 > eps) & (d2 < -eps)) | ((d1 < -eps) & (d2 > eps))) & (((d3 > eps) & (d4 < -eps)) | ((d3 < -eps) & (d4 > eps)))

    def on(o, u, v, c):
        lo, hi = np.minimum(o, u) - eps, np.maximum(o, u) + eps
        return (np.abs(c) <= eps) & (lo[..., 0] <= v[..., 0]) & (v[..., 0] <= hi[..., 0]) & (lo[..., 1] <= v[..., 1]) & (v[..., 1] <= hi[..., 1])

    Ab, Bb = np.broadcast_to(A, f0.shape), np.broadcast_to(B, f0.shape)
    touch = on(f0, f1, Ab, d1) | on(f0, f1, Bb, d2) | on(Ab, Bb, f0, d3) | on(Ab, Bb, f1, d4)
    return proper | touch


def move_links(plan: Plan, objs: list[Obj], points: np.ndarray, cfg: HomeConfig) -> dict[str, np.ndarray]:
    """For each move and view k: the nearest other point whose bearing is within
    ``link_angle`` of the move's heading (yaw 30k + offset) and within ``link_radius * spacing``,
    reached without crossing a wall (doorways are gaps in the walls) or furniture; -1 if none."""
    n = len(points)
    radius = cfg.link_radius * plan.spacing + 1e-6
    f0 = np.asarray([(f.x0, f.z0) for f in plan.faces], float)
    f1 = np.asarray([(f.x1, f.z1) for f in plan.faces], float)
    rects = _blocking_rects(objs, cfg.camera_height)
    ra = np.asarray(rects, float).reshape(-1, 4)
    out = {m: np.full((n, VIEWS), -1, np.int64) for m in MOVES}
    for p in range(n):
        d = points - points[p]
        dist = np.hypot(d[:, 0], d[:, 1])
        near = [q for q in np.nonzero((dist <= radius) & (dist > 1e-9))[0]]
        cands = []
        for q in near:
            a, b = tuple(points[p]), tuple(points[q])
            near_r = np.nonzero((ra[:, 0] <= max(a[0], b[0])) & (ra[:, 2] >= min(a[0], b[0]))
                                & (ra[:, 1] <= max(a[1], b[1])) & (ra[:, 3] >= min(a[1], b[1])))[0]
            if _segs_crossed(a, b, f0, f1).any() or any(_seg_rect(a, b, rects[i]) for i in near_r):
                continue
            cands.append((float(dist[q]), int(q), math.degrees(math.atan2(d[q, 1], d[q, 0]))))
        cands.sort()
        for m, off in MOVES.items():
            for k in range(VIEWS):
                yaw = k * 30.0 + off
                for _, q, bearing in cands:
                    if abs((bearing - yaw + 180.0) % 360.0 - 180.0) <= cfg.link_angle + 1e-9:
                        out[m][p, k] = q
                        break
    return out


def panel_density(seed: int, index: int, cfg: HomeConfig) -> float:
    """The share of wall faces that carry a photo in home ``(seed, index)``: fixed, or drawn per home
    from ``photo_panels_range`` (its own stream, so layouts do not depend on it)."""
    if cfg.photo_panels_range is None:
        return cfg.photo_panels
    lo, hi = cfg.photo_panels_range
    return float(_rng(seed, index, 0, 6).uniform(lo, hi))


def _panels(rng: np.random.Generator, plan: Plan, cfg: HomeConfig, atlas: tx.Atlas, density: float) -> list[Panel]:
    if density <= 0:
        return []
    label = dict(cfg.label_map or ()).get
    photos = list_photos(cfg.photos, sorted({label(r.type, r.type) for r in plan.rooms}))
    panels = []
    for i, f in enumerate(plan.faces):
        if f.kind != "wall" or f.room < 0:
            continue
        ex, ez = f.x1 - f.x0, f.z1 - f.z0
        length = math.hypot(ex, ez)
        draw = rng.random()
        if length < 1.0 or draw >= density:
            continue
        room_label = label(plan.rooms[f.room].type, plan.rooms[f.room].type)
        files = photos[room_label]
        if not files:
            continue
        path = files[int(rng.integers(len(files)))]
        width = min(length - 0.3, float(rng.uniform(*PANEL_WIDTH)))
        height = min(PANEL_HEIGHT_MAX, width * float(rng.uniform(0.6, 0.8)))
        yc = float(rng.uniform(1.35, 1.6))
        uoff = (f.x0 * ex + f.z0 * ez) / length
        a0 = uoff + float(rng.uniform(0.15, max(0.15, length - 0.15 - width)))
        with Image.open(path) as img:
            tex = atlas.add(tx.frame_image(img))
        panels.append(Panel(i, a0, a0 + width, yc - height / 2, yc + height / 2, tex, f"{room_label}/{path.name}"))
    return panels


def build_home(seed: int, index: int, cfg: HomeConfig = HomeConfig(), max_attempts: int = 200) -> HomeModel:
    """Draw homes from (seed, index) until one furnishes and has an acceptable number of points."""
    scale = (0.4 / cfg.spacing) ** 2
    lo, hi = cfg.points[0] * scale, cfg.points[1] * scale
    # the room count is fixed per home; the floor area adapts until the point count fits
    counts = np.arange(cfg.rooms[0], cfg.rooms[1] + 1)
    weights = np.where(counts <= 5, 3.0, np.where(counts == 6, 2.0, 1.0))  # big homes are rarer
    n_rooms = int(_rng(seed, index, 0, 5).choice(counts, p=weights / weights.sum()))
    hi = max(hi, 45 * scale * n_rooms)  # an 8-room home may have a few more points
    area_scale = 1.0
    kinds = tuple(t for t, _ in cfg.label_map) if cfg.label_map else SCENE_TYPES
    for attempt in range(max_attempts):
        r_plan = _rng(seed, index, attempt, 0)
        room_area = float(np.clip(66.0 / n_rooms, 10.0, 21.0)) * area_scale
        try:
            plan = make_plan(r_plan, n_rooms, cfg.spacing, cfg.ceiling, room_area, kinds)
        except ValueError:
            area_scale *= 1.05
            continue
        atlas = tx.Atlas()
        palette = make_palette(_rng(seed, index, attempt, 1), atlas)
        r_mat = _rng(seed, index, attempt, 4)
        room_wall = [palette.walls[int(r_mat.integers(len(palette.walls)))] for _ in plan.rooms]
        room_floor = [palette.floors[int(r_mat.integers(len(palette.floors)))] for _ in plan.rooms]
        room_ceil = [palette.ceilings[int(r_mat.integers(len(palette.ceilings)))] for _ in plan.rooms]
        r_furn = _rng(seed, index, attempt, 2)
        mats = ObjectMaterials(r_furn, atlas)
        objs = []
        try:
            for room in plan.rooms:  # a room that does not furnish gets a few more draws
                for tries in range(12):
                    try:
                        objs.extend(furnish(r_furn, mats, plan, room))
                        break
                    except PlacementError:
                        if tries == 11:
                            raise
        except PlacementError:
            area_scale *= 1.02
            continue
        points, rooms = scan_points(plan, objs, cfg)
        if len(points) < lo:
            area_scale *= 1.08
            continue
        if len(points) > hi:
            area_scale /= 1.08
            continue
        if len(set(rooms)) != len(plan.rooms):
            continue
        panels = _panels(_rng(seed, index, attempt, 3), plan, cfg, atlas, panel_density(seed, index, cfg))
        scene = compile_scene(plan, objs, palette, room_wall, room_floor, room_ceil, panels, atlas.array(), tx.T)
        home = HomeModel(seed, index, attempt, plan, palette, objs, panels, scene, points, rooms, label_map=cfg.label_map)
        home.links = move_links(plan, objs, points, cfg)
        return home
    raise NoHomeError(f"no acceptable home for seed {seed}, index {index} in {max_attempts} attempts "
                      f"(wanted {lo:.0f}-{hi:.0f} scan points with {n_rooms} rooms at spacing {cfg.spacing} m): "
                      f"widen --points or narrow --rooms")

