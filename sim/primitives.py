"""The shapes furniture is made of: axis-aligned boxes and upright cylinders, grouped into objects.

Coordinates are metres on the ground plane ``(x, z)`` with ``y`` up (sim/plan.py). Wall sides of
a room are numbered 0 = z-min wall, 1 = z-max, 2 = x-min, 3 = x-max; a box's four side faces are
indexed -x, +x, -z, +z (``Box.sides``). Texture indices point into the home's atlas
(sim/textures.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class Box:
    """An axis-aligned box: footprint ``[x0, x1] x [z0, z1]``, from height ``y0`` to ``y1``."""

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
    """An upright cylinder: centre ``(cx, cz)``, radius ``r``, from height ``y0`` to ``y1``."""

    cx: float
    cz: float
    r: float
    y0: float
    y1: float
    side: int
    top: int


@dataclass
class Obj:
    """One piece of furniture (a bed, a fridge...) of a room: its kind and the parts it is made of."""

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


FRONT_FACE = {0: 3, 1: 2, 2: 1, 3: 0}  # index in Box.sides of the face looking into the room


def box(rect, y0, y1, sides, top, bottom=-1, side_tile=0.0) -> Box:
    """A ``Box`` on the footprint ``rect = (x0, z0, x1, z1)``; ``sides`` is one texture or four."""
    if isinstance(sides, int):
        sides = (sides, sides, sides, sides)
    return Box(rect[0], rect[1], rect[2], rect[3], y0, y1, tuple(sides), top, bottom, side_tile)


def with_front(side: int, plain: int, front: int) -> tuple[int, int, int, int]:
    """Side textures of a box standing against wall ``side``: ``front`` on the face looking into
    the room, ``plain`` on the other three."""
    s = [plain] * 4
    s[FRONT_FACE[side]] = front
    return tuple(s)  # type: ignore[return-value]

