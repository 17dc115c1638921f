"""The 2D floor plan of a procedural home: rooms, doorways and the wall faces between them.

Coordinates are metres on the ground plane ``(x, z)`` (AVD's convention: y is up). Wall centre
lines lie on half-grid lines ``spacing * (k + 0.5)`` so that scan points (on ``spacing * k``)
sit symmetrically on both sides of a wall: the point rows flanking a doorway are then one grid
step apart and forward moves cross doorways. A rectangular footprint is split recursively
(binary space partition) into 3-8 rooms; a random spanning tree over the rooms that share a
long enough wall (plus sometimes one extra) gets doorways.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SCENE_TYPES: tuple[str, ...] = ("bathroom", "bedroom", "dining_room", "kitchen", "living_room")
WALL_T = 0.10  # wall thickness, metres
DOOR_MARGIN = 0.15  # doorway points keep this far from a jamb (along the wall)


@dataclass(frozen=True)
class Room:
    index: int
    type: str
    x0: float
    z0: float
    x1: float
    z1: float  # wall centre lines

    @property
    def inner(self) -> tuple[float, float, float, float]:
        h = WALL_T / 2
        return (self.x0 + h, self.z0 + h, self.x1 - h, self.z1 - h)

    @property
    def area(self) -> float:
        return (self.x1 - self.x0) * (self.z1 - self.z0)


@dataclass(frozen=True)
class Door:
    """A doorway in the wall line ``axis == 'x'``: line x = ``line``, spanning z in [a, b]
    (``axis == 'z'``: line z = ``line``, spanning x in [a, b])."""

    rooms: tuple[int, int]
    axis: str
    line: float
    a: float
    b: float

    @property
    def center(self) -> tuple[float, float]:
        m = (self.a + self.b) / 2
        return (self.line, m) if self.axis == "x" else (m, self.line)


@dataclass(frozen=True)
class Face:
    """One side of a wall, facing ``room`` (a jamb face has ``room == -1``). The segment runs
    p0 -> p1 so that its normal (-ez, ex) points into the space it is seen from."""

    x0: float
    z0: float
    x1: float
    z1: float
    room: int
    kind: str  # "wall" | "jamb"


@dataclass
class Plan:
    rooms: list[Room]
    doors: list[Door]
    faces: list[Face]
    spacing: float
    ceiling: float

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        return (
            min(r.x0 for r in self.rooms),
            min(r.z0 for r in self.rooms),
            max(r.x1 for r in self.rooms),
            max(r.z1 for r in self.rooms),
        )

    def room_at(self, x: float, z: float) -> int:
        for r in self.rooms:
            if r.x0 <= x < r.x1 and r.z0 <= z < r.z1:
                return r.index
        return -1


def _split(rng: np.random.Generator, rect: tuple[int, int, int, int], n: int, min_cells: int) -> list[tuple[int, int, int, int]]:
    """Split a rectangle of grid cells into ``n`` rectangles, none thinner than ``min_cells``."""
    if n == 1:
        return [rect]
    c0, r0, c1, r1 = rect
    w, h = c1 - c0, r1 - r0
    n_a = n // 2 if rng.random() < 0.5 else n - n // 2
    n_a = max(1, min(n - 1, n_a))
    frac = n_a / n
    vertical = w >= h if abs(w - h) > 2 else bool(rng.random() < 0.5)
    for attempt in range(2):
        length = w if vertical else h
        cut = int(round(length * (frac + rng.uniform(-0.08, 0.08))))
        lo, hi = min_cells, length - min_cells
        if lo <= hi:
            cut = min(max(cut, lo), hi)
            if vertical:
                a, b = (c0, r0, c0 + cut, r1), (c0 + cut, r0, c1, r1)
            else:
                a, b = (c0, r0, c1, r0 + cut), (c0, r0 + cut, c1, r1)
            try:
                return _split(rng, a, n_a, min_cells) + _split(rng, b, n - n_a, min_cells)
            except ValueError:
                pass
        vertical = not vertical
    raise ValueError("footprint too small for the rooms")


def _shared_edge(a: Room, b: Room) -> tuple[str, float, float, float] | None:
    """(axis, line, lo, hi) of the wall two rooms share, or None."""
    eps = 1e-6
    for (xa, xb) in ((a.x1, b.x0), (b.x1, a.x0)):
        if abs(xa - xb) < eps:
            lo, hi = max(a.z0, b.z0), min(a.z1, b.z1)
            if hi > lo:
                return ("x", xa, lo, hi)
    for (za, zb) in ((a.z1, b.z0), (b.z1, a.z0)):
        if abs(za - zb) < eps:
            lo, hi = max(a.x0, b.x0), min(a.x1, b.x1)
            if hi > lo:
                return ("z", za, lo, hi)
    return None


def room_types(rng: np.random.Generator, n: int, kinds: tuple[str, ...] = SCENE_TYPES) -> list[str]:
    """A mix of the room types: all different up to len(kinds) rooms, then repeats (the five scene
    types repeat in their own proportions; any other list uniformly)."""
    if tuple(kinds) != SCENE_TYPES:
        types = [kinds[i] for i in rng.permutation(len(kinds))][: min(n, len(kinds))]
        while len(types) < n:
            types.append(kinds[int(rng.integers(len(kinds)))])
        return [types[i] for i in rng.permutation(n)]
    types = [SCENE_TYPES[i] for i in rng.permutation(len(SCENE_TYPES))][: min(n, 5)]
    extra = ["bedroom", "bedroom", "bathroom", "living_room", "kitchen", "dining_room"]
    while len(types) < n:
        types.append(extra[int(rng.integers(len(extra)))])
    return [types[i] for i in rng.permutation(n)]


def make_plan(rng: np.random.Generator, n_rooms: int, spacing: float = 0.4, ceiling: float = 2.5,
              room_area: float = 14.0, kinds: tuple[str, ...] = SCENE_TYPES) -> Plan:
    """Rooms, doors and wall faces of one home (``room_area``: mean m^2 per room)."""
    min_cells = max(3, int(np.ceil(2.4 / spacing)))
    total = n_rooms * room_area * rng.uniform(0.85, 1.15)
    aspect = rng.uniform(1.0, 1.7)
    w_m, h_m = np.sqrt(total * aspect), np.sqrt(total / aspect)
    if rng.random() < 0.5:
        w_m, h_m = h_m, w_m
    wc, hc = max(min_cells, int(round(w_m / spacing))), max(min_cells, int(round(h_m / spacing)))
    rects = _split(rng, (0, 0, wc, hc), n_rooms, min_cells)
    types = room_types(rng, n_rooms, kinds)
    # cell edge c -> metres on a half-grid line
    def m(c: int) -> float:
        return round(spacing * (c + 0.5), 6)

    rooms = [Room(i, types[i], m(c0), m(r0), m(c1), m(r1)) for i, (c0, r0, c1, r1) in enumerate(rects)]

    door_w_min = 0.9
    pairs = []
    for i in range(n_rooms):
        for j in range(i + 1, n_rooms):
            e = _shared_edge(rooms[i], rooms[j])
            if e is not None and e[3] - e[2] >= door_w_min + 2 * (WALL_T + 0.25):
                pairs.append((i, j, e))
    # random spanning tree (Kruskal over shuffled edges), then maybe one extra door
    parent = list(range(n_rooms))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    order = rng.permutation(len(pairs))
    chosen, rest = [], []
    for k in order:
        i, j, e = pairs[k]
        ri, rj = find(i), find(j)
        if ri != rj:
            parent[ri] = rj
            chosen.append(pairs[k])
        else:
            rest.append(pairs[k])
    if len({find(i) for i in range(n_rooms)}) != 1:
        raise ValueError("rooms not connected")
    if rest and rng.random() < 0.35:
        chosen.append(rest[0])

    doors = []
    for i, j, (axis, line, lo, hi) in chosen:
        width = float(rng.uniform(0.9, 1.1))
        # the door centre sits on a grid line so a column of scan points passes through it
        k_lo = int(np.ceil((lo + WALL_T + 0.2 + width / 2) / spacing))
        k_hi = int(np.floor((hi - WALL_T - 0.2 - width / 2) / spacing))
        if k_hi < k_lo:
            k_lo = k_hi = int(round((lo + hi) / 2 / spacing))
        c = spacing * int(rng.integers(k_lo, k_hi + 1))
        doors.append(Door((i, j), axis, line, round(c - width / 2, 6), round(c + width / 2, 6)))

    faces = _faces(rooms, doors)
    return Plan(rooms=rooms, doors=doors, faces=faces, spacing=spacing, ceiling=ceiling)


def _subtract(lo: float, hi: float, gaps: list[tuple[float, float]]) -> list[tuple[float, float]]:
    pieces = [(lo, hi)]
    for a, b in gaps:
        nxt = []
        for p, q in pieces:
            if b <= p or a >= q:
                nxt.append((p, q))
                continue
            if a > p:
                nxt.append((p, a))
            if b < q:
                nxt.append((b, q))
        pieces = nxt
    return [(p, q) for p, q in pieces if q - p > 1e-6]


def _faces(rooms: list[Room], doors: list[Door]) -> list[Face]:
    """Each room's four inner wall faces minus doorways, plus the jamb faces of each doorway."""
    h = WALL_T / 2
    faces: list[Face] = []
    for r in rooms:
        x0, z0, x1, z1 = r.inner
        # (axis of the wall line, line, fixed inner coord, span lo, hi, direction)
        sides = [
            ("z", r.z0, z0, x0, x1, "zmin"),
            ("z", r.z1, z1, x0, x1, "zmax"),
            ("x", r.x0, x0, z0, z1, "xmin"),
            ("x", r.x1, x1, z0, z1, "xmax"),
        ]
        for axis, line, fixed, lo, hi, side in sides:
            gaps = [(d.a, d.b) for d in doors if r.index in d.rooms and d.axis == axis and abs(d.line - line) < 1e-6]
            for p, q in _subtract(lo, hi, gaps):
                # orient so the normal (-ez, ex) points into the room
                if side == "zmin":  # normal +z: ex > 0
                    faces.append(Face(p, fixed, q, fixed, r.index, "wall"))
                elif side == "zmax":  # normal -z: ex < 0
                    faces.append(Face(q, fixed, p, fixed, r.index, "wall"))
                elif side == "xmin":  # normal +x: ez < 0
                    faces.append(Face(fixed, q, fixed, p, r.index, "wall"))
                else:  # normal -x: ez > 0
                    faces.append(Face(fixed, p, fixed, q, r.index, "wall"))
    for d in doors:
        lo, hi = d.line - h, d.line + h
        for end, into in ((d.a, +1), (d.b, -1)):  # the jamb at d.a faces +along, at d.b -along
            if d.axis == "x":  # jamb segment along x at z = end; normal +-z
                faces.append(Face(lo, end, hi, end, -1, "jamb") if into > 0 else Face(hi, end, lo, end, -1, "jamb"))
            else:  # along z at x = end; normal +-x
                faces.append(Face(end, hi, end, lo, -1, "jamb") if into > 0 else Face(end, lo, end, hi, -1, "jamb"))
    return faces
