"""Where furniture may stand in one room: the free floor left, kept clear in front of doorways.

A ``RoomSpace`` holds the room's inner rectangle and the rectangles already taken (objects placed,
and 0.9 m in front of each doorway, 0.25 m wider than it on both sides). Positions against a wall
are given along the wall from its low end and as a depth from the wall (wall sides as in
sim/primitives.py). ``PlacementError`` says a required object did not fit; the home generator
then draws the room again.
"""

from __future__ import annotations

from scenepolicy.sim.plan import Plan, Room


class PlacementError(RuntimeError):
    """An object a room type requires does not fit in the room as drawn."""


class RoomSpace:
    """Free-space bookkeeping while furnishing one room."""

    def __init__(self, plan: Plan, room: Room):
        self.room = room
        self.inner = room.inner
        self.blocked: list[tuple[float, float, float, float]] = []
        for d in plan.doors:
            if room.index not in d.rooms:
                continue
            a, b = d.a - 0.25, d.b + 0.25
            if d.axis == "x":  # wall x = line: keep 0.9 m free on the room side
                self.blocked.append((d.line - 0.9, a, d.line + 0.9, b))
            else:
                self.blocked.append((a, d.line - 0.9, b, d.line + 0.9))

    def wall_len(self, side: int) -> float:
        """Length of the room's inner wall on ``side``."""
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

    def free(self, rect: tuple[float, float, float, float], margin: float = 0.05) -> bool:
        """Whether ``rect`` lies inside the room and keeps ``margin`` from everything taken."""
        x0, z0, x1, z1 = self.inner
        if rect[0] < x0 - 1e-6 or rect[1] < z0 - 1e-6 or rect[2] > x1 + 1e-6 or rect[3] > z1 + 1e-6:
            return False
        for b in self.blocked:
            if rect[0] < b[2] + margin and rect[2] > b[0] - margin and rect[1] < b[3] + margin and rect[3] > b[1] - margin:
                return False
        return True

    def block(self, rect: tuple[float, float, float, float]) -> None:
        """Mark ``rect`` taken."""
        self.blocked.append(rect)


def wall_slot(rng, space: RoomSpace, width: float, depth: float, sides=(0, 1, 2, 3), tries: int = 40, at=None):
    """Random free ``(side, a0)`` for an object of ``width`` x ``depth`` standing against a wall
    (``at(side, span)`` picks ``a0`` instead of a uniform draw); None after ``tries`` draws."""
    for _ in range(tries):
        side = int(rng.choice(sides))
        span = space.wall_len(side)
        if width > span:
            continue
        a0 = float(rng.uniform(0, span - width)) if at is None else at(side, span)
        if rng.random() < 0.35:  # often tucked into a corner
            a0 = 0.0 if rng.random() < 0.5 else span - width
        r = space.rect(side, a0, a0 + width, 0.0, depth)
        if space.free(r):
            return side, a0
    return None
