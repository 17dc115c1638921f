"""What furnishes each room type, stated once, and ``furnish``, which applies it to one room.

``FURNISHING[room type]`` lists the builders (sim/furniture.py) run in order, each with the object
kinds it must leave in the room (alternatives: a bathroom needs a bathtub or a shower). A kind no
step requires (the kitchen's breakfast table, the living room's armchair) is optional. Any room
may also get a plant. ``REQUIRED`` is the same table seen per room type.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from scenepolicy.sim.furniture import (basin, bath_or_shower, bed_with_nightstands, bookshelf, dining_set, kitchen_run,
                                       living_room_set, plant, table_with_chairs, toilet, wardrobe)
from scenepolicy.sim.object_textures import ObjectMaterials
from scenepolicy.sim.placement import PlacementError, RoomSpace
from scenepolicy.sim.plan import Plan, Room
from scenepolicy.sim.primitives import Obj

Builder = Callable[[np.random.Generator, ObjectMaterials, RoomSpace, list[Obj]], None]


def breakfast_table(rng, mats: ObjectMaterials, space: RoomSpace, objs: list[Obj]) -> None:
    """Sometimes (35%) a small table with chairs: a deliberate confusion with dining rooms."""
    if rng.random() < 0.35:
        table_with_chairs(rng, mats, space, objs, "kitchen_table", (0.9, 0.7), 1)


@dataclass(frozen=True)
class Step:
    build: Builder
    requires: tuple[tuple[str, ...], ...] = ()  # kinds it must leave in the room, each a tuple of alternatives


FURNISHING: dict[str, tuple[Step, ...]] = {
    "bedroom": (Step(bed_with_nightstands, (("bed",), ("nightstand",))), Step(wardrobe, (("wardrobe",),))),
    "bathroom": (Step(bath_or_shower, (("bathtub", "shower"),)), Step(toilet, (("toilet",),)),
                 Step(basin, (("basin",),))),
    "kitchen": (Step(kitchen_run, (("counter",), ("fridge",), ("stove",), ("cabinets",))), Step(breakfast_table)),
    "living_room": (Step(living_room_set, (("sofa",), ("tv",), ("coffee_table",), ("rug",))),),
    "dining_room": (Step(dining_set, (("dining_table",), ("chair",), ("sideboard",))),),
}
# a room type with no rules of its own (an office, a lab, a shop): a table with chairs and a
# bookshelf, nothing required, so any room shape furnishes
def work_table(rng, mats: ObjectMaterials, space: RoomSpace, objs: list[Obj]) -> None:
    """A table with a chair on each long side, where one fits."""
    table_with_chairs(rng, mats, space, objs, "table", (1.2, 0.7), 1)


GENERIC: tuple[Step, ...] = (Step(work_table), Step(bookshelf))
PLANT_CHANCE = 0.4  # any room type: generic clutter, so no single object gives the room away

REQUIRED: dict[str, tuple[tuple[str, ...], ...]] = {
    room_type: tuple(alts for step in steps for alts in step.requires) for room_type, steps in FURNISHING.items()
}


def furnish(rng: np.random.Generator, mats: ObjectMaterials, plan: Plan, room: Room) -> list[Obj]:
    """Objects of one room; raises PlacementError when a required kind does not fit."""
    space = RoomSpace(plan, room)
    objs: list[Obj] = []
    for step in FURNISHING.get(room.type, GENERIC):
        step.build(rng, mats, space, objs)
    if rng.random() < PLANT_CHANCE:
        plant(rng, mats, space, objs)
    kinds = {o.kind for o in objs}
    for alts in REQUIRED.get(room.type, ()):
        if not kinds.intersection(alts):
            raise PlacementError("/".join(alts))
    return objs
