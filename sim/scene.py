"""A home compiled into flat numpy arrays: what the ray caster intersects and samples.

Three primitive families, all axis-aligned or upright so a ray per image column suffices:

- vertical faces (segments on the ground plane with a height range): room-side wall faces,
  door jambs, and the four sides of every furniture box; ``full`` marks floor-to-ceiling
  opaque ones (walls), which bound what a column can see;
- upright cylinders (lamps, toilet bowls, plant pots);
- horizontal faces (box tops/bottoms and cylinder caps) at a fixed height.

Floors and ceilings come from a room-index raster of the plan, each room with its own surface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scenepolicy.sim.materials import Palette, Surface
from scenepolicy.sim.plan import WALL_T, Plan
from scenepolicy.sim.primitives import Box, Obj

RASTER_RES = 0.05  # metres per cell of the room-index raster


@dataclass
class Panel:
    """A framed photo on a wall face: u (metres from the face's start) and height ranges."""

    face: int
    u0: float
    u1: float
    y0: float
    y1: float
    tex: int
    source: str  # photo file name (for home.json)


@dataclass
class Scene:
    atlas: np.ndarray  # (N*T*T, 3) uint8
    T: int
    ceiling: float
    # vertical faces
    s_p0: np.ndarray  # (S, 2)
    s_p1: np.ndarray
    s_y: np.ndarray  # (S, 2) bottom, top
    s_tex: np.ndarray  # (S,) int
    s_tile: np.ndarray  # (S, 2) metres per repeat along u, v (0 = stretch)
    s_uoff: np.ndarray  # (S,) metres added to u (continuous wall textures)
    s_light: np.ndarray  # (S,)
    s_obj: np.ndarray  # (S,) object index, -1 for walls
    s_full: np.ndarray  # (S,) bool
    s_panel: np.ndarray  # (S, 5): u0, u1, y0, y1, tex (tex -1: none)
    # cylinders
    c_geom: np.ndarray  # (C, 5): cx, cz, r, y0, y1
    c_tex: np.ndarray  # (C,)
    c_obj: np.ndarray
    # horizontal faces
    h_geom: np.ndarray  # (F, 5): x0, z0, x1, z1, y   (disk: cx, cz, r, r, y)
    h_disk: np.ndarray  # (F,) bool
    h_tex: np.ndarray
    h_obj: np.ndarray
    # floor/ceiling raster
    r_origin: tuple[float, float]
    r_room: np.ndarray  # (nz, nx) int16, -1 outside
    room_floor: np.ndarray  # (R+1, 3): tex, tile_u, tile_v (last row: outside)
    room_ceil: np.ndarray
    light_dir: tuple[float, float]
    tint: tuple[float, float, float]
    fog: float


def _face_light(nx: float, nz: float, light: tuple[float, float]) -> float:
    return float(0.7 + 0.3 * (nx * light[0] + nz * light[1]))


def box_faces(b: Box) -> list[tuple[tuple[float, float], tuple[float, float], int]]:
    """The four side segments of a box, oriented so the normal (-ez, ex) points outwards,
    with the index into ``Box.sides`` (-x, +x, -z, +z)."""
    return [
        ((b.x0, b.z0), (b.x0, b.z1), 0),
        ((b.x1, b.z1), (b.x1, b.z0), 1),
        ((b.x1, b.z0), (b.x0, b.z0), 2),
        ((b.x0, b.z1), (b.x1, b.z1), 3),
    ]


def compile_scene(plan: Plan, objs: list[Obj], palette: Palette, room_wall: list[Surface],
                  room_floor: list[Surface], room_ceil: list[Surface], panels: list[Panel],
                  atlas: np.ndarray, T: int) -> Scene:
    segs: list[tuple] = []  # p0, p1, y0, y1, tex, tile_u, tile_v, uoff, light, obj, full
    L = palette.light_dir
    H = plan.ceiling

    def add_seg(p0, p1, y0, y1, tex, tu, tv, obj, full, uoff=None):
        ex, ez = p1[0] - p0[0], p1[1] - p0[1]
        n = float(np.hypot(ex, ez))
        if n < 1e-6:
            return
        nx, nz = -ez / n, ex / n
        if uoff is None:
            uoff = (p0[0] * ex + p0[1] * ez) / n  # position of p0 along the face direction
        segs.append((p0, p1, y0, y1, tex, tu, tv, uoff, _face_light(nx, nz, L), obj, full))

    for f in plan.faces:
        s = room_wall[f.room] if f.room >= 0 else room_wall[0]
        add_seg((f.x0, f.z0), (f.x1, f.z1), 0.0, H, s.tex, s.tile_u, s.tile_v, -1, True)
    n_wall_faces = len(segs)

    horiz: list[tuple] = []  # x0, z0, x1, z1, y, disk, tex, obj
    cyls: list[tuple] = []
    boxes: list[tuple[Box, int]] = []
    # lintels above doorways, one surface per side like the walls
    h = WALL_T / 2
    for d in plan.doors:
        ra, rb = plan.rooms[d.rooms[0]], plan.rooms[d.rooms[1]]
        if d.axis == "x":
            low, high = (ra, rb) if ra.x0 < d.line else (rb, ra)  # room at x < line, at x > line
            b = Box(d.line - h, d.a, d.line + h, d.b, 2.05, H, (0, 0, 0, 0), 0)
            sides = (room_wall[low.index].tex, room_wall[high.index].tex, room_wall[low.index].tex, room_wall[low.index].tex)
        else:
            low, high = (ra, rb) if ra.z0 < d.line else (rb, ra)
            b = Box(d.a, d.line - h, d.b, d.line + h, 2.05, H, (0, 0, 0, 0), 0)
            sides = (room_wall[low.index].tex, room_wall[low.index].tex, room_wall[low.index].tex, room_wall[high.index].tex)
        b.sides, b.top, b.bottom, b.side_tile = sides, sides[0], sides[0], 2.0
        boxes.append((b, -1))
    for i, o in enumerate(objs):
        for p in o.parts:
            if isinstance(p, Box):
                boxes.append((p, i))
            else:
                cyls.append((p.cx, p.cz, p.r, p.y0, p.y1, p.side, i))
                if p.y1 < H - 1e-3:
                    horiz.append((p.cx, p.cz, p.r, p.r, p.y1, True, p.top, i))
                if p.y0 > 1e-3:
                    horiz.append((p.cx, p.cz, p.r, p.r, p.y0, True, p.top, i))
    for b, i in boxes:
        for p0, p1, k in box_faces(b):
            add_seg(p0, p1, b.y0, b.y1, b.sides[k], b.side_tile, 0.0, i, False, uoff=0.0 if b.side_tile == 0 else None)
        if b.y1 < H - 1e-3:
            horiz.append((b.x0, b.z0, b.x1, b.z1, b.y1, False, b.top, i))
        if b.y0 > 1e-3:
            horiz.append((b.x0, b.z0, b.x1, b.z1, b.y0, False, b.bottom if b.bottom >= 0 else b.top, i))

    S = len(segs)
    s_panel = np.full((S, 5), -1.0, np.float32)
    for p in panels:
        assert p.face < n_wall_faces
        s_panel[p.face] = (p.u0, p.u1, p.y0, p.y1, p.tex)

    x0, z0, x1, z1 = plan.bounds
    nx, nz = int(np.ceil((x1 - x0) / RASTER_RES)) + 1, int(np.ceil((z1 - z0) / RASTER_RES)) + 1
    gx = x0 + (np.arange(nx) + 0.5) * RASTER_RES
    gz = z0 + (np.arange(nz) + 0.5) * RASTER_RES
    raster = np.full((nz, nx), -1, np.int16)
    for r in plan.rooms:
        mz = (gz >= r.z0) & (gz < r.z1)
        mx = (gx >= r.x0) & (gx < r.x1)
        raster[np.ix_(mz, mx)] = r.index
    outside = room_floor[0]
    rf = np.array([(s.tex, s.tile_u, s.tile_v) for s in list(room_floor) + [outside]], np.float32)
    rc = np.array([(s.tex, s.tile_u, s.tile_v) for s in list(room_ceil) + [room_ceil[0]]], np.float32)

    f32 = lambda v: np.asarray(v, np.float32)  # noqa: E731
    return Scene(
        atlas=atlas, T=T, ceiling=H,
        s_p0=f32([s[0] for s in segs]), s_p1=f32([s[1] for s in segs]),
        s_y=f32([(s[2], s[3]) for s in segs]), s_tex=np.asarray([s[4] for s in segs], np.int64),
        s_tile=f32([(s[5], s[6]) for s in segs]), s_uoff=f32([s[7] for s in segs]),
        s_light=f32([s[8] for s in segs]), s_obj=np.asarray([s[9] for s in segs], np.int32),
        s_full=np.asarray([s[10] for s in segs], bool), s_panel=s_panel,
        c_geom=f32([c[:5] for c in cyls]).reshape(-1, 5), c_tex=np.asarray([c[5] for c in cyls], np.int64),
        c_obj=np.asarray([c[6] for c in cyls], np.int32),
        h_geom=f32([hh[:5] for hh in horiz]).reshape(-1, 5), h_disk=np.asarray([hh[5] for hh in horiz], bool),
        h_tex=np.asarray([hh[6] for hh in horiz], np.int64), h_obj=np.asarray([hh[7] for hh in horiz], np.int32),
        r_origin=(x0, z0), r_room=raster, room_floor=rf, room_ceil=rc,
        light_dir=palette.light_dir, tint=palette.tint, fog=palette.fog,
    )
