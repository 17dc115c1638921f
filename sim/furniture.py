"""Furniture: per scene type, objects built from axis-aligned boxes and upright cylinders.

Each object type has a recognisable shape and colour scheme (a bed is a low wide box with
pillows and a headboard, a stove has burner rings...), jittered per home. Objects stand
against walls or in the open, never in front of a doorway, never overlapping. The required
object kinds per room type are in ``REQUIRED``; ``furnish`` raises ``PlacementError`` when it
cannot place them, and the home generator then draws again.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from scenepolicy.sim import textures as tx
from scenepolicy.sim.plan import Plan, Room

REQUIRED: dict[str, tuple[tuple[str, ...], ...]] = {
    "bedroom": (("bed",), ("nightstand",), ("wardrobe",)),
    "bathroom": (("toilet",), ("basin",), ("bathtub", "shower")),
    "kitchen": (("counter",), ("fridge",), ("stove",), ("cabinets",)),
    "living_room": (("sofa",), ("tv",), ("coffee_table",), ("rug",)),
    "dining_room": (("dining_table",), ("chair",), ("sideboard",)),
}


class PlacementError(RuntimeError):
    pass


@dataclass
class Box:
    x0: float
    z0: float
    x1: float
    z1: float
    y0: float
    y1: float
    sides: tuple[int, int, int, int]  # atlas index of the faces facing -x, +x, -z, +z
    top: int  # top face (seen when y1 < camera height)
    bottom: int = -1  # bottom face (seen when y0 > camera height); -1 = same as top
    side_tile: float = 0.0  # 0: stretch textures over each face; > 0: repeat every side_tile metres


@dataclass
class Cyl:
    cx: float
    cz: float
    r: float
    y0: float
    y1: float
    side: int
    top: int


@dataclass
class Obj:
    kind: str
    room: int
    parts: list = field(default_factory=list)
    obstacle: bool = True  # False for rugs: the robot may stand on them

    @property
    def footprint(self) -> tuple[float, float, float, float]:
        xs0, zs0, xs1, zs1 = [], [], [], []
        for p in self.parts:
            if isinstance(p, Box):
                xs0.append(p.x0), zs0.append(p.z0), xs1.append(p.x1), zs1.append(p.z1)
            else:
                xs0.append(p.cx - p.r), zs0.append(p.cz - p.r), xs1.append(p.cx + p.r), zs1.append(p.cz + p.r)
        return (min(xs0), min(zs0), max(xs1), max(zs1))


# wall sides of a room: 0 = z-min wall, 1 = z-max, 2 = x-min, 3 = x-max
FRONT_FACE = {0: 3, 1: 2, 2: 1, 3: 0}  # index in Box.sides of the face looking into the room
TOP_ROT = {0: 0, 1: 2, 2: 1, 3: -1}  # np.rot90 turns that put a top texture's row 0 at the wall


class Mats:
    """Texture factory of one home: object materials jittered once per home and cached."""

    def __init__(self, rng: np.random.Generator, atlas: tx.Atlas):
        self.rng, self.atlas = rng, atlas
        r = rng
        self.wood = tx.hsv(r.uniform(0.05, 0.11), r.uniform(0.4, 0.7), r.uniform(0.3, 0.7))
        self.wood2 = tx.hsv(r.uniform(0.04, 0.12), r.uniform(0.3, 0.7), r.uniform(0.2, 0.6))
        self.porcelain = tx.jitter(r, (238, 238, 234), 6)
        self.steel = tx.jitter(r, (175, 178, 182), 10)
        self.front = tx.jitter(r, [(235, 232, 225), (70, 90, 120), (150, 60, 50), (120, 135, 110), (60, 60, 62)][int(r.integers(5))], 10)
        self.stone = tx.jitter(r, [(90, 88, 85), (200, 195, 185), (40, 40, 45), (150, 120, 90)][int(r.integers(4))], 10)

    def tex(self, key: str, make) -> int:
        if key in self.atlas.keys:
            return self.atlas.keys[key]
        return self.atlas.add(make(), key)

    def flat(self, key: str, c, grain: float = 0.05) -> int:
        return self.tex("flat:" + key, lambda: tx.flat(self.rng, c, grain))

    def rotated(self, key: str, side: int, make) -> int:
        return self.tex(f"{key}@{side}", lambda: np.ascontiguousarray(np.rot90(make(), TOP_ROT[side])))


class Room_:
    """Free-space bookkeeping while furnishing one room."""

    def __init__(self, plan: Plan, room: Room):
        self.room = room
        self.inner = room.inner
        self.blocked: list[tuple[float, float, float, float]] = []
        x0, z0, x1, z1 = self.inner
        for d in plan.doors:
            if room.index not in d.rooms:
                continue
            a, b = d.a - 0.25, d.b + 0.25
            if d.axis == "x":  # wall x = line: keep 0.9 m free on the room side
                self.blocked.append((d.line - 0.9, a, d.line + 0.9, b))
            else:
                self.blocked.append((a, d.line - 0.9, b, d.line + 0.9))

    def wall_len(self, side: int) -> float:
        x0, z0, x1, z1 = self.inner
        return (x1 - x0) if side < 2 else (z1 - z0)

    def rect(self, side: int, a0: float, a1: float, d0: float, d1: float) -> tuple[float, float, float, float]:
        """World rectangle of along-wall interval [a0, a1] (from the wall's low end) and
        depth-from-wall interval [d0, d1]."""
        x0, z0, x1, z1 = self.inner
        if side == 0:
            return (x0 + a0, z0 + d0, x0 + a1, z0 + d1)
        if side == 1:
            return (x0 + a0, z1 - d1, x0 + a1, z1 - d0)
        if side == 2:
            return (x0 + d0, z0 + a0, x0 + d1, z0 + a1)
        return (x1 - d1, z0 + a0, x1 - d0, z0 + a1)

    def free(self, r: tuple[float, float, float, float], margin: float = 0.05) -> bool:
        x0, z0, x1, z1 = self.inner
        if r[0] < x0 - 1e-6 or r[1] < z0 - 1e-6 or r[2] > x1 + 1e-6 or r[3] > z1 + 1e-6:
            return False
        for b in self.blocked:
            if r[0] < b[2] + margin and r[2] > b[0] - margin and r[1] < b[3] + margin and r[3] > b[1] - margin:
                return False
        return True

    def block(self, r: tuple[float, float, float, float]) -> None:
        self.blocked.append(r)


def box(r, y0, y1, sides, top, bottom=-1, side_tile=0.0) -> Box:
    if isinstance(sides, int):
        sides = (sides, sides, sides, sides)
    return Box(r[0], r[1], r[2], r[3], y0, y1, tuple(sides), top, bottom, side_tile)


def with_front(side: int, plain: int, front: int) -> tuple[int, int, int, int]:
    s = [plain] * 4
    s[FRONT_FACE[side]] = front
    return tuple(s)  # type: ignore[return-value]


# ---------------------------------------------------------------- textures of object types

def _front_doors(rng, c, n: int, handle=(45, 45, 48), drawers: bool = False):
    def make():
        a = tx.flat(rng, c, 0.04)
        for i in range(1, n):
            tx.draw_rect(a, i / n - 0.006, 0.0, i / n + 0.006, 1.0, (0.55, 0.55, 0.55), mul=True)
        tx.draw_rect(a, 0, 0, 1, 0.015, (0.6, 0.6, 0.6), mul=True)
        for i in range(n):
            cu = (i + (0.85 if i % 2 == 0 else 0.15)) / n if not drawers else (i + 0.5) / n
            if drawers:
                for k in range(3):
                    tx.draw_rect(a, i / n + 0.01, k / 3 + 0.005, (i + 1) / n - 0.01, k / 3 + 0.012, (0.6, 0.6, 0.6), mul=True)
                    tx.draw_rect(a, cu - 0.08 / n * 2, k / 3 + 0.14, cu + 0.08 / n * 2, k / 3 + 0.17, handle)
            else:
                tx.draw_rect(a, cu - 0.012, 0.35, cu + 0.012, 0.6, handle)
        return a

    return make


def _stove_top(rng):
    def make():
        a = tx.flat(rng, (28, 28, 30), 0.03)
        for cu, cv, r in ((0.28, 0.3, 0.16), (0.72, 0.3, 0.12), (0.28, 0.72, 0.12), (0.72, 0.72, 0.16)):
            tx.draw_disk(a, cu, cv, r, (120, 120, 125), ring=0.03)
            tx.draw_disk(a, cu, cv, r * 0.45, (80, 80, 85), ring=0.02)
        return a

    return make


def _oven_front(rng, steel):
    def make():
        a = tx.metal(rng, steel)
        tx.draw_rect(a, 0.12, 0.3, 0.88, 0.85, (25, 25, 28))
        tx.draw_rect(a, 0.18, 0.36, 0.82, 0.79, (45, 40, 38))
        tx.draw_rect(a, 0.15, 0.2, 0.85, 0.24, (60, 60, 62))
        for k in range(4):
            tx.draw_disk(a, 0.2 + 0.2 * k, 0.08, 0.035, (30, 30, 30))
        return a

    return make


def _sink_top(rng, stone, steel):
    def make():
        a = tx.flat(rng, stone, 0.06)
        tx.draw_rect(a, 0.15, 0.22, 0.85, 0.85, tuple(int(c * 0.75) for c in steel))
        tx.draw_rect(a, 0.2, 0.27, 0.8, 0.8, steel)
        tx.draw_disk(a, 0.5, 0.6, 0.04, (40, 40, 40))
        tx.draw_rect(a, 0.47, 0.02, 0.53, 0.22, (200, 200, 205))
        return a

    return make


def _fridge_front(rng, c):
    def make():
        a = tx.metal(rng, c) if sum(c) < 600 else tx.flat(rng, c, 0.03)
        tx.draw_rect(a, 0, 0.33, 1, 0.345, (0.5, 0.5, 0.5), mul=True)
        tx.draw_rect(a, 0.08, 0.05, 0.12, 0.3, (70, 70, 75))
        tx.draw_rect(a, 0.08, 0.4, 0.12, 0.75, (70, 70, 75))
        return a

    return make


def _screen(rng):
    def make():
        a = tx.flat(rng, (12, 12, 16), 0.02)
        y, x = np.mgrid[0:tx.T, 0:tx.T] / tx.T
        glare = np.clip(1.0 - np.abs((x + y) - 0.8) * 3, 0, 1) * 22
        a = np.clip(a + glare[..., None], 0, 255).astype(np.uint8)
        b = 4
        a[:b], a[-b:], a[:, :b], a[:, -b:] = (35, 35, 38), (35, 35, 38), (35, 35, 38), (35, 35, 38)
        return a

    return make


def _bed_top(rng, duvet, sheet):
    def make():
        a = tx.fabric(rng, duvet)
        tx.draw_rect(a, 0, 0, 1, 0.3, sheet)  # folded sheet at the head end
        tx.draw_rect(a, 0, 0.3, 1, 0.33, (0.8, 0.8, 0.8), mul=True)
        tx.draw_rect(a, 0.0, 0.0, 0.03, 1.0, (0.8, 0.8, 0.8), mul=True)
        tx.draw_rect(a, 0.97, 0.0, 1.0, 1.0, (0.8, 0.8, 0.8), mul=True)
        return a

    return make


def _tub_top(rng, porcelain):
    def make():
        a = tx.flat(rng, porcelain, 0.03)
        tx.draw_rect(a, 0.08, 0.1, 0.92, 0.92, (0.82, 0.85, 0.9), mul=True)
        tx.draw_rect(a, 0.12, 0.14, 0.88, 0.88, (170, 195, 210))
        tx.draw_disk(a, 0.5, 0.22, 0.03, (60, 60, 60))
        return a

    return make


def _basin_top(rng, porcelain):
    def make():
        a = tx.flat(rng, porcelain, 0.03)
        tx.draw_disk(a, 0.5, 0.58, 0.34, (200, 205, 210))
        tx.draw_disk(a, 0.5, 0.58, 0.05, (60, 60, 60))
        tx.draw_rect(a, 0.45, 0.04, 0.55, 0.22, (190, 190, 198))
        return a

    return make


def _seat_top(rng, porcelain):
    def make():
        a = tx.flat(rng, porcelain, 0.03)
        tx.draw_disk(a, 0.5, 0.5, 0.33, (150, 160, 170))
        tx.draw_disk(a, 0.5, 0.5, 0.46, (215, 215, 212), ring=0.05)
        return a

    return make


def _mirror(rng):
    def make():
        y = np.linspace(0, 1, tx.T, dtype=np.float32)
        g = np.clip((np.add.outer(y, y) * 0.5) * 80 + 120, 0, 255)
        a = np.stack([g * 0.9, g * 0.97, g * 1.05], -1).clip(0, 255).astype(np.uint8)
        b = 5
        a[:b], a[-b:], a[:, :b], a[:, -b:] = (200, 200, 205), (200, 200, 205), (200, 200, 205), (200, 200, 205)
        return a

    return make


def _glass(rng):
    def make():
        a = tx.flat(rng, (190, 215, 222), 0.05)
        b = 5
        a[:b], a[-b:], a[:, :b], a[:, -b:] = (150, 150, 155), (150, 150, 155), (150, 150, 155), (150, 150, 155)
        tx.draw_rect(a, 0.2, 0.1, 0.24, 0.9, (225, 240, 245))
        return a

    return make


def _rug(rng):
    def make():
        c1 = tx.hsv(rng.uniform(0, 1), rng.uniform(0.4, 0.8), rng.uniform(0.35, 0.7))
        c2 = tx.hsv(rng.uniform(0, 1), rng.uniform(0.2, 0.6), rng.uniform(0.6, 0.9))
        a = tx.carpet(rng, c1)
        tx.draw_rect(a, 0.1, 0.1, 0.9, 0.9, c2)
        tx.draw_rect(a, 0.16, 0.16, 0.84, 0.84, c1)
        tx.draw_disk(a, 0.5, 0.5, 0.2, c2)
        return a

    return make


def _sofa_seat(rng, c):
    def make():
        a = tx.fabric(rng, c)
        for k in (1, 2):
            tx.draw_rect(a, k / 3 - 0.008, 0, k / 3 + 0.008, 1, (0.7, 0.7, 0.7), mul=True)
        return a

    return make


def _shelves(rng, wood):
    def make():
        a = tx.wood(rng, wood, planks=1, seams=False)
        for k in range(1, 5):
            tx.draw_rect(a, 0.04, k / 5 - 0.17, 0.96, k / 5 - 0.01, (0.35, 0.35, 0.35), mul=True)
            for j in range(8):
                c = tx.hsv(rng.uniform(0, 1), rng.uniform(0.3, 0.7), rng.uniform(0.3, 0.8))
                u = 0.06 + j * 0.11
                tx.draw_rect(a, u, k / 5 - 0.15 + rng.uniform(0, 0.04), u + 0.08, k / 5 - 0.01, c)
        return a

    return make


# ---------------------------------------------------------------- object builders

def _wall_slot(rng, R: Room_, width: float, depth: float, sides=(0, 1, 2, 3), tries: int = 40, at=None):
    """Random free (side, a0) for an item of ``width`` x ``depth`` standing against a wall."""
    for _ in range(tries):
        side = int(rng.choice(sides))
        L = R.wall_len(side)
        if width > L:
            continue
        a0 = float(rng.uniform(0, L - width)) if at is None else at(side, L)
        if rng.random() < 0.35:  # often tucked into a corner
            a0 = 0.0 if rng.random() < 0.5 else L - width
        r = R.rect(side, a0, a0 + width, 0.0, depth)
        if R.free(r):
            return side, a0
    return None


def bed(rng, M: Mats, R: Room_, objs: list[Obj]) -> None:
    width = float(rng.choice([0.95, 1.4, 1.6, 1.8]))
    length = float(rng.uniform(1.95, 2.1))
    slot = _wall_slot(rng, R, width + 1.1, length)  # room for nightstands
    if slot is None:
        raise PlacementError("bed")
    side, a0 = slot
    a0 += 0.55
    duvet = tx.hsv(rng.uniform(0, 1), rng.uniform(0.2, 0.7), rng.uniform(0.45, 0.9))
    sheet = tx.jitter(rng, (236, 236, 230), 8)
    frame_t = M.flat("bedframe", M.wood, 0.06)
    sheet_t = M.flat("sheet%d" % len(objs), sheet, 0.03)
    duvet_side = M.tex("duvet%d" % len(objs), lambda: tx.fabric(rng, duvet))
    top = M.rotated("bedtop%d" % len(objs), side, _bed_top(rng, duvet, sheet))
    o = Obj("bed", R.room.index)
    o.parts.append(box(R.rect(side, a0, a0 + width, 0.0, length), 0.0, 0.3, frame_t, frame_t))
    o.parts.append(box(R.rect(side, a0 + 0.03, a0 + width - 0.03, 0.08, length - 0.02), 0.3, 0.56, duvet_side, top))
    hb = M.tex("headboard", lambda: tx.fabric(rng, tx.jitter(rng, M.wood2, 20)) if rng.random() < 0.5 else tx.wood(rng, M.wood2, planks=2))
    o.parts.append(box(R.rect(side, a0 - 0.03, a0 + width + 0.03, 0.0, 0.08), 0.0, 1.05, hb, hb))
    n_p = 1 if width < 1.2 else 2
    pw = (width - 0.2) / n_p
    for k in range(n_p):
        p0 = a0 + 0.1 + k * pw
        o.parts.append(box(R.rect(side, p0 + 0.03, p0 + pw - 0.03, 0.12, 0.5), 0.56, 0.7, sheet_t, sheet_t))
    objs.append(o)
    R.block(R.rect(side, a0, a0 + width, 0.0, length))
    # nightstands with lamps on both sides of the bed head
    ns_t = M.tex("nightstand", _front_doors(rng, M.wood, 1, drawers=True))
    wood_t = M.flat("wood", M.wood)
    shade = M.flat("shade", tx.jitter(rng, (240, 228, 200), 10), 0.02)
    lamp_base = M.flat("lampbase", tx.jitter(rng, (120, 110, 100), 30))
    for k, (b0, b1) in enumerate(((a0 - 0.5, a0 - 0.05), (a0 + width + 0.05, a0 + width + 0.5))):
        if k == 1 and rng.random() < 0.3:
            continue
        r = R.rect(side, b0, b1, 0.0, 0.42)
        if b0 < 0 or b1 > R.wall_len(side) or not R.free(r):
            continue
        n = Obj("nightstand", R.room.index)
        n.parts.append(box(r, 0.0, 0.55, with_front(side, wood_t, ns_t), wood_t))
        cx, cz = (r[0] + r[2]) / 2, (r[1] + r[3]) / 2
        n.parts.append(Cyl(cx, cz, 0.05, 0.55, 0.85, lamp_base, lamp_base))
        n.parts.append(Cyl(cx, cz, 0.15, 0.85, 1.1, shade, shade))
        objs.append(n)
        R.block(r)


def wardrobe(rng, M: Mats, R: Room_, objs: list[Obj]) -> None:
    w = float(rng.uniform(1.0, 1.8))
    slot = _wall_slot(rng, R, w, 0.6)
    if slot is None:
        raise PlacementError("wardrobe")
    side, a0 = slot
    r = R.rect(side, a0, a0 + w, 0.0, 0.6)
    c = M.wood if rng.random() < 0.6 else M.front
    front = M.tex("wardrobe%d" % int(w * 10 // 6), _front_doors(rng, c, 2 if w < 1.4 else 3))
    plain = M.flat("wardrobe_side", c)
    objs.append(Obj("wardrobe", R.room.index, [box(r, 0.0, float(rng.uniform(1.95, 2.2)), with_front(side, plain, front), plain)]))
    R.block(r)


def toilet(rng, M: Mats, R: Room_, objs: list[Obj]) -> None:
    slot = _wall_slot(rng, R, 0.55, 0.75)
    if slot is None:
        raise PlacementError("toilet")
    side, a0 = slot
    p = M.flat("porcelain", M.porcelain, 0.03)
    seat = M.tex("seat", _seat_top(rng, M.porcelain))
    tank = R.rect(side, a0 + 0.07, a0 + 0.48, 0.0, 0.2)
    bowl = R.rect(side, a0 + 0.08, a0 + 0.47, 0.2, 0.6)
    cx, cz = (bowl[0] + bowl[2]) / 2, (bowl[1] + bowl[3]) / 2
    objs.append(Obj("toilet", R.room.index, [box(tank, 0.0, 0.82, p, p), Cyl(cx, cz, 0.2, 0.0, 0.42, p, seat)]))
    R.block(R.rect(side, a0, a0 + 0.55, 0.0, 0.62))


def basin(rng, M: Mats, R: Room_, objs: list[Obj]) -> None:
    slot = _wall_slot(rng, R, 0.65, 0.5)
    if slot is None:
        raise PlacementError("basin")
    side, a0 = slot
    p = M.flat("porcelain", M.porcelain, 0.03)
    top = M.rotated("basintop", side, _basin_top(rng, M.porcelain))
    b = R.rect(side, a0 + 0.05, a0 + 0.6, 0.0, 0.45)
    ped = R.rect(side, a0 + 0.25, a0 + 0.4, 0.0, 0.2)
    mirror = M.tex("mirror", _mirror(rng))
    frame = M.flat("mirror_edge", (200, 200, 205))
    o = Obj("basin", R.room.index, [box(ped, 0.0, 0.75, p, p), box(b, 0.75, 0.9, p, top),
                                    box(R.rect(side, a0 + 0.05, a0 + 0.6, 0.0, 0.025), 1.2, 1.85, with_front(side, frame, mirror), frame, frame)])
    objs.append(o)
    R.block(R.rect(side, a0, a0 + 0.65, 0.0, 0.5))


def bath_or_shower(rng, M: Mats, R: Room_, objs: list[Obj]) -> None:
    p = M.flat("porcelain", M.porcelain, 0.03)
    if rng.random() < 0.6:
        length = float(rng.uniform(1.5, 1.75))
        slot = _wall_slot(rng, R, length, 0.75, at=lambda s, L: 0.0 if rng.random() < 0.5 else L - length)
        if slot is not None:
            side, a0 = slot
            r = R.rect(side, a0, a0 + length, 0.0, 0.75)
            top = M.rotated("tubtop", side, _tub_top(rng, M.porcelain))
            objs.append(Obj("bathtub", R.room.index, [box(r, 0.0, 0.56, p, top)]))
            R.block(r)
            return
    slot = _wall_slot(rng, R, 0.9, 0.9, at=lambda s, L: 0.0 if rng.random() < 0.5 else L - 0.9)
    if slot is None:
        raise PlacementError("bathtub/shower")
    side, a0 = slot
    r = R.rect(side, a0, a0 + 0.9, 0.0, 0.9)
    glass = M.tex("glass", _glass(rng))
    tray = M.flat("tray", (215, 220, 225), 0.02)
    objs.append(Obj("shower", R.room.index, [box(r, 0.0, 0.08, p, tray), box(r, 0.08, 2.0, glass, tray, tray)]))
    R.block(r)


def kitchen_run(rng, M: Mats, R: Room_, objs: list[Obj]) -> None:
    """Counters along one wall with a stove (and maybe a sink) in the run, wall cabinets above,
    a fridge at one end; sometimes a second run around the corner."""
    front = M.tex("kfront", _front_doors(rng, M.front, 1))
    plain = M.flat("kside", M.front)
    stone = M.flat("stone", M.stone, 0.08)
    upper = M.tex("kupper", _front_doors(rng, tx.jitter(rng, M.front, 8), 1))
    fridge_c = M.steel if rng.random() < 0.5 else tx.jitter(rng, (240, 240, 238), 5)
    fridge_f = M.tex("fridge", _fridge_front(rng, fridge_c))
    fridge_s = M.flat("fridge_side", fridge_c, 0.03)
    for _ in range(60):
        side = int(rng.integers(4))
        L = R.wall_len(side)
        length = float(min(L, rng.uniform(2.2, 3.6)))
        a0 = 0.0 if rng.random() < 0.5 else L - length
        if length < 2.0 or not R.free(R.rect(side, a0, a0 + length, 0.0, 0.65)):
            continue
        fridge_first = rng.random() < 0.5
        f0 = a0 if fridge_first else a0 + length - 0.7
        c0, c1 = (a0 + 0.72, a0 + length) if fridge_first else (a0, a0 + length - 0.72)
        run = c1 - c0
        if run < 1.2:
            continue
        st0 = c0 + 0.6 * int(rng.integers(0, max(1, int(run / 0.6) - 1)))
        st0 = min(st0, c1 - 0.6)
        fridge = Obj("fridge", R.room.index, [box(R.rect(side, f0, f0 + 0.7, 0.0, 0.68), 0.0, float(rng.uniform(1.75, 1.95)), with_front(side, fridge_s, fridge_f), fridge_s)])
        counter = Obj("counter", R.room.index)
        for s0, s1 in ((c0, st0), (st0 + 0.6, c1)):
            if s1 - s0 > 0.05:
                counter.parts.append(box(R.rect(side, s0, s1, 0.0, 0.6), 0.0, 0.9, with_front(side, plain, front), stone, side_tile=0.6))
        sink_at = [s for s in ((c0, st0), (st0 + 0.6, c1)) if s[1] - s[0] >= 0.8]
        if sink_at and rng.random() < 0.8:
            s0, s1 = sink_at[int(rng.integers(len(sink_at)))]
            s0 = s0 + float(rng.uniform(0, s1 - s0 - 0.8))
            sink = M.rotated("sink", side, _sink_top(rng, M.stone, M.steel))
            counter.parts.append(box(R.rect(side, s0, s0 + 0.8, 0.0, 0.6), 0.9, 0.905, stone, sink))
        st_front = M.tex("oven", _oven_front(rng, M.steel))
        st_side = M.flat("steel", M.steel, 0.03)
        stove = Obj("stove", R.room.index, [box(R.rect(side, st0, st0 + 0.6, 0.0, 0.6), 0.0, 0.92, with_front(side, st_side, st_front), M.rotated("stovetop", side, _stove_top(rng)))])
        cab = Obj("cabinets", R.room.index)
        for s0, s1 in ((c0, st0), (st0 + 0.6, c1)):
            if s1 - s0 > 0.05:
                cab.parts.append(box(R.rect(side, s0, s1, 0.0, 0.35), 1.45, 2.2, with_front(side, plain, upper), plain, plain, side_tile=0.6))
        cab.parts.append(box(R.rect(side, st0, st0 + 0.6, 0.0, 0.45), 1.65, 2.2, st_side, st_side, st_side))  # range hood
        objs.extend([fridge, counter, stove, cab])
        R.block(R.rect(side, a0, a0 + length, 0.0, 0.68))
        # second run on a neighbouring wall (L-shaped kitchen)
        if rng.random() < 0.5:
            other = [s for s in range(4) if (s < 2) != (side < 2)]
            s2 = int(rng.choice(other))
            L2 = R.wall_len(s2)
            l2 = float(min(L2 - 0.7, rng.uniform(1.2, 2.4)))
            b0 = 0.0 if rng.random() < 0.5 else L2 - l2
            r2 = R.rect(s2, b0, b0 + l2, 0.0, 0.6)
            if l2 > 1.0 and R.free(r2):
                counter.parts.append(box(r2, 0.0, 0.9, with_front(s2, plain, front), stone, side_tile=0.6))
                cab.parts.append(box(R.rect(s2, b0, b0 + l2, 0.0, 0.35), 1.45, 2.2, with_front(s2, plain, upper), plain, plain, side_tile=0.6))
                R.block(r2)
        return
    raise PlacementError("kitchen counters")


def _table_with_chairs(rng, M: Mats, R: Room_, objs: list[Obj], kind: str, size: tuple[float, float], chairs_per_side: int) -> bool:
    x0, z0, x1, z1 = R.inner
    w, d = size
    if rng.random() < 0.5:
        w, d = d, w
    wood_t = M.flat("table" + kind, M.wood)
    chair_c = M.wood if rng.random() < 0.6 else tx.jitter(rng, M.front, 10)
    chair_t = M.flat("chair" + kind, chair_c)
    for _ in range(40):
        cx = float(rng.uniform(x0 + w / 2 + 0.55, x1 - w / 2 - 0.55)) if x1 - x0 > w + 1.1 else (x0 + x1) / 2
        cz = float(rng.uniform(z0 + d / 2 + 0.55, z1 - d / 2 - 0.55)) if z1 - z0 > d + 1.1 else (z0 + z1) / 2
        t = (cx - w / 2, cz - d / 2, cx + w / 2, cz + d / 2)
        outer = (t[0] - 0.5, t[1] - 0.5, t[2] + 0.5, t[3] + 0.5)
        if not R.free(outer, 0.0):
            continue
        table = Obj(kind, R.room.index, [box(t, 0.71, 0.76, wood_t, wood_t)])
        for lx, lz in ((t[0] + 0.05, t[1] + 0.05), (t[2] - 0.11, t[1] + 0.05), (t[0] + 0.05, t[3] - 0.11), (t[2] - 0.11, t[3] - 0.11)):
            table.parts.append(box((lx, lz, lx + 0.06, lz + 0.06), 0.0, 0.71, wood_t, wood_t))
        objs.append(table)
        # chairs along the long sides (and sometimes the ends)
        long_x = w >= d
        seats = []
        n = chairs_per_side
        for k in range(n):
            f = (k + 0.5) / n
            if long_x:
                seats += [(t[0] + f * w, t[1] - 0.22, "zmin"), (t[0] + f * w, t[3] + 0.22, "zmax")]
            else:
                seats += [(t[0] - 0.22, t[1] + f * d, "xmin"), (t[2] + 0.22, t[1] + f * d, "xmax")]
        if rng.random() < 0.5:
            if long_x:
                seats += [(t[0] - 0.22, cz, "xmin"), (t[2] + 0.22, cz, "xmax")]
            else:
                seats += [(cx, t[1] - 0.22, "zmin"), (cx, t[3] + 0.22, "zmax")]
        for sx, sz, where in seats:
            if rng.random() < 0.12:
                continue  # a chair pulled away
            objs.append(_chair(sx, sz, where, chair_t, R.room.index))
        R.block(outer)
        return True
    return False


def _chair(cx: float, cz: float, where: str, tex: int, room: int) -> Obj:
    h = 0.21
    seat = (cx - h, cz - h, cx + h, cz + h)
    o = Obj("chair", room, [box(seat, 0.42, 0.47, tex, tex)])
    # back on the side away from the table, two sled legs
    if where == "zmin":
        back, legs = (seat[0], seat[1], seat[2], seat[1] + 0.04), [(seat[0], seat[1], seat[0] + 0.03, seat[3]), (seat[2] - 0.03, seat[1], seat[2], seat[3])]
    elif where == "zmax":
        back, legs = (seat[0], seat[3] - 0.04, seat[2], seat[3]), [(seat[0], seat[1], seat[0] + 0.03, seat[3]), (seat[2] - 0.03, seat[1], seat[2], seat[3])]
    elif where == "xmin":
        back, legs = (seat[0], seat[1], seat[0] + 0.04, seat[3]), [(seat[0], seat[1], seat[2], seat[1] + 0.03), (seat[0], seat[3] - 0.03, seat[2], seat[3])]
    else:
        back, legs = (seat[2] - 0.04, seat[1], seat[2], seat[3]), [(seat[0], seat[1], seat[2], seat[1] + 0.03), (seat[0], seat[3] - 0.03, seat[2], seat[3])]
    o.parts.append(box(back, 0.47, 0.95, tex, tex))
    for leg in legs:
        o.parts.append(box(leg, 0.0, 0.42, tex, tex))
    return o


def dining(rng, M: Mats, R: Room_, objs: list[Obj]) -> None:
    size = (float(rng.uniform(1.4, 2.0)), float(rng.uniform(0.8, 1.0)))
    if not _table_with_chairs(rng, M, R, objs, "dining_table", size, 2 if size[0] < 1.7 else 3):
        raise PlacementError("dining table")
    lamp = M.flat("pendant", tx.hsv(rng.uniform(0, 1), rng.uniform(0.0, 0.5), rng.uniform(0.3, 0.95)), 0.02)
    t = objs[-1] if objs[-1].kind == "dining_table" else next(o for o in reversed(objs) if o.kind == "dining_table")
    x0, z0, x1, z1 = t.parts[0].x0, t.parts[0].z0, t.parts[0].x1, t.parts[0].z1
    t.parts.append(Cyl((x0 + x1) / 2, (z0 + z1) / 2, 0.2, 1.75, 1.95, lamp, lamp))
    t.parts.append(Cyl((x0 + x1) / 2, (z0 + z1) / 2, 0.01, 1.95, 2.5, M.flat("cord", (30, 30, 30)), M.flat("cord", (30, 30, 30))))
    # sideboard
    w = float(rng.uniform(1.2, 1.8))
    slot = _wall_slot(rng, R, w, 0.45)
    if slot is None:
        raise PlacementError("sideboard")
    side, a0 = slot
    r = R.rect(side, a0, a0 + w, 0.0, 0.45)
    front = M.tex("sideboard%d" % int(w * 10 // 5), _front_doors(rng, M.wood2, 3, drawers=True))
    plain = M.flat("wood2", M.wood2)
    sb = Obj("sideboard", R.room.index, [box(r, 0.0, 0.85, with_front(side, plain, front), plain)])
    vase = M.flat("vase", tx.hsv(rng.uniform(0, 1), rng.uniform(0.3, 0.8), rng.uniform(0.4, 0.9)), 0.03)
    sb.parts.append(Cyl(r[0] + (r[2] - r[0]) * 0.3, (r[1] + r[3]) / 2, 0.07, 0.85, 1.15, vase, vase))
    objs.append(sb)
    R.block(r)


def living(rng, M: Mats, R: Room_, objs: list[Obj]) -> None:
    fabric_c = tx.hsv(rng.uniform(0, 1), rng.uniform(0.15, 0.6), rng.uniform(0.25, 0.75))
    fab = M.tex("sofa", lambda: tx.fabric(rng, fabric_c))
    for _ in range(40):
        side = int(rng.integers(4))
        opp = {0: 1, 1: 0, 2: 3, 3: 2}[side]
        L = R.wall_len(side)
        depth_room = R.wall_len(2 if side < 2 else 0)
        w = float(min(L - 0.2, rng.uniform(1.8, 2.4)))
        if w < 1.5 or depth_room < 3.0:
            continue
        a0 = float(rng.uniform(0, L - w))
        sofa_r = R.rect(side, a0, a0 + w, 0.0, 0.9)
        mid = a0 + w / 2
        tv_w = float(rng.uniform(1.2, 1.6))
        tv_a = min(max(mid - tv_w / 2, 0.0), L - tv_w)
        tv_r = R.rect(opp, tv_a, tv_a + tv_w, 0.0, 0.42)
        if not (R.free(sofa_r) and R.free(tv_r)):
            continue
        seat = M.rotated("sofaseat", side, _sofa_seat(rng, fabric_c))
        sofa = Obj("sofa", R.room.index, [
            box(R.rect(side, a0 + 0.18, a0 + w - 0.18, 0.2, 0.9), 0.0, 0.46, fab, seat),
            box(R.rect(side, a0, a0 + w, 0.0, 0.22), 0.0, 0.86, fab, fab),
            box(R.rect(side, a0, a0 + 0.18, 0.0, 0.9), 0.0, 0.62, fab, fab),
            box(R.rect(side, a0 + w - 0.18, a0 + w, 0.0, 0.9), 0.0, 0.62, fab, fab),
        ])
        stand_t = M.flat("tvstand", M.wood2 if rng.random() < 0.5 else (40, 40, 42))
        screen = M.tex("screen", _screen(rng))
        dark = M.flat("tvback", (30, 30, 33), 0.02)
        sw = tv_w - 0.2
        tv = Obj("tv", R.room.index, [
            box(tv_r, 0.0, 0.5, stand_t, stand_t),
            box(R.rect(opp, tv_a + 0.1, tv_a + 0.1 + sw, 0.12, 0.17), 0.62, 0.62 + sw * 0.56, with_front(opp, dark, screen), dark, dark),
            box(R.rect(opp, tv_a + tv_w / 2 - 0.15, tv_a + tv_w / 2 + 0.15, 0.1, 0.25), 0.5, 0.62, dark, dark),
        ])
        # coffee table and rug between sofa and TV
        sx0, sz0, sx1, sz1 = sofa_r
        tx0, tz0, tx1, tz1 = tv_r
        gap0, gap1 = (sz1, tz0) if side == 0 else (tz1, sz0) if side == 1 else (sx1, tx0) if side == 2 else (tx1, sx0)
        if gap1 - gap0 < 1.2:
            continue
        c_mid = (gap0 + gap1) / 2
        ct_w, ct_d = min(1.1, w - 0.5), 0.55
        along_mid = (sx0 + sx1) / 2 if side < 2 else (sz0 + sz1) / 2
        if side < 2:
            ct = (along_mid - ct_w / 2, c_mid - ct_d / 2, along_mid + ct_w / 2, c_mid + ct_d / 2)
            rug_r = (along_mid - w / 2 - 0.1, gap0 + 0.05, along_mid + w / 2 + 0.1, gap1 - 0.15)
        else:
            ct = (c_mid - ct_d / 2, along_mid - ct_w / 2, c_mid + ct_d / 2, along_mid + ct_w / 2)
            rug_r = (gap0 + 0.05, along_mid - w / 2 - 0.1, gap1 - 0.15, along_mid + w / 2 + 0.1)
        if not R.free(ct, 0.0):
            continue
        x0, z0, x1, z1 = R.inner
        rug_r = (max(rug_r[0], x0), max(rug_r[1], z0), min(rug_r[2], x1), min(rug_r[3], z1))
        ct_t = M.flat("coffee", M.wood if rng.random() < 0.7 else (60, 60, 62))
        ct_top = M.tex("coffeetop", lambda: tx.wood(rng, M.wood, planks=2)) if rng.random() < 0.5 else ct_t
        coffee = Obj("coffee_table", R.room.index, [box(ct, 0.36, 0.42, ct_t, ct_top)])
        for lx, lz in ((ct[0] + 0.03, ct[1] + 0.03), (ct[2] - 0.08, ct[1] + 0.03), (ct[0] + 0.03, ct[3] - 0.08), (ct[2] - 0.08, ct[3] - 0.08)):
            coffee.parts.append(box((lx, lz, lx + 0.05, lz + 0.05), 0.0, 0.36, ct_t, ct_t))
        rug_t = M.tex("rug", _rug(rng))
        rug = Obj("rug", R.room.index, [box(rug_r, 0.0, 0.012, rug_t, rug_t)], obstacle=False)
        objs.extend([rug, sofa, tv, coffee])
        R.block(sofa_r), R.block(tv_r), R.block(ct)
        # maybe an armchair and a bookshelf
        if rng.random() < 0.5:
            slot = _wall_slot(rng, R, 0.85, 0.85)
            if slot is not None:
                s2, b0 = slot
                r = R.rect(s2, b0, b0 + 0.85, 0.0, 0.85)
                seat2 = M.rotated("sofaseat1", s2, lambda: tx.fabric(rng, fabric_c))
                objs.append(Obj("armchair", R.room.index, [
                    box(R.rect(s2, b0 + 0.15, b0 + 0.7, 0.2, 0.85), 0.0, 0.45, fab, seat2),
                    box(R.rect(s2, b0, b0 + 0.85, 0.0, 0.2), 0.0, 0.85, fab, fab),
                    box(R.rect(s2, b0, b0 + 0.15, 0.0, 0.85), 0.0, 0.6, fab, fab),
                    box(R.rect(s2, b0 + 0.7, b0 + 0.85, 0.0, 0.85), 0.0, 0.6, fab, fab),
                ]))
                R.block(r)
        if rng.random() < 0.5:
            bookshelf(rng, M, R, objs)
        return
    raise PlacementError("living room set")


def bookshelf(rng, M: Mats, R: Room_, objs: list[Obj]) -> None:
    w = float(rng.uniform(0.8, 1.4))
    slot = _wall_slot(rng, R, w, 0.35)
    if slot is None:
        return
    side, a0 = slot
    r = R.rect(side, a0, a0 + w, 0.0, 0.35)
    plain = M.flat("wood", M.wood)
    shelves = M.tex("shelves%d" % len(objs), _shelves(rng, M.wood))
    objs.append(Obj("bookshelf", R.room.index, [box(r, 0.0, float(rng.uniform(1.6, 2.0)), with_front(side, plain, shelves), plain)]))
    R.block(r)


def plant(rng, M: Mats, R: Room_, objs: list[Obj]) -> None:
    """Generic clutter found in any room type (so no single object gives the room away)."""
    slot = _wall_slot(rng, R, 0.45, 0.45, at=lambda s, L: 0.0 if rng.random() < 0.5 else L - 0.45)
    if slot is None:
        return
    side, a0 = slot
    r = R.rect(side, a0, a0 + 0.45, 0.0, 0.45)
    cx, cz = (r[0] + r[2]) / 2, (r[1] + r[3]) / 2
    pot = M.flat("pot", tx.jitter(rng, (150, 80, 50), 25))
    leaves = M.tex("leaves", lambda: tx.carpet(rng, tx.hsv(rng.uniform(0.25, 0.4), rng.uniform(0.45, 0.8), rng.uniform(0.25, 0.55))))
    h = float(rng.uniform(0.7, 1.4))
    objs.append(Obj("plant", R.room.index, [Cyl(cx, cz, 0.16, 0.0, 0.35, pot, pot), Cyl(cx, cz, 0.22, 0.35, h, leaves, leaves)]))
    R.block(r)


def furnish(rng: np.random.Generator, M: Mats, plan: Plan, room: Room) -> list[Obj]:
    """Objects of one room; raises PlacementError when a required kind does not fit."""
    R = Room_(plan, room)
    objs: list[Obj] = []
    t = room.type
    if t == "bedroom":
        bed(rng, M, R, objs)
        wardrobe(rng, M, R, objs)
    elif t == "bathroom":
        bath_or_shower(rng, M, R, objs)
        toilet(rng, M, R, objs)
        basin(rng, M, R, objs)
    elif t == "kitchen":
        kitchen_run(rng, M, R, objs)
        if rng.random() < 0.35:  # a small breakfast table: a deliberate confusion with dining rooms
            _table_with_chairs(rng, M, R, objs, "kitchen_table", (0.9, 0.7), 1)
    elif t == "living_room":
        living(rng, M, R, objs)
    elif t == "dining_room":
        dining(rng, M, R, objs)
    if rng.random() < 0.4:
        plant(rng, M, R, objs)
    kinds = {o.kind for o in objs}
    for alts in REQUIRED[t]:
        if not kinds.intersection(alts):
            raise PlacementError("/".join(alts))
    return objs
