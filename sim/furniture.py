"""Furniture builders: one function per object type or set (a bed with its nightstands, a
kitchen run, a living-room set...), each placing its objects in a room's free space.

Each object type has a recognisable shape and colour scheme (a bed is a low wide box with
pillows and a headboard, a stove has burner rings...), jittered per home. Objects stand
against walls or in the open, never in front of a doorway, never overlapping. A builder
``(rng, mats, space, objs)`` appends the objects it made to ``objs`` and marks their floor taken
in ``space``; one whose object does not fit raises ``PlacementError``. Which builders furnish
which room type is sim/furnishing.py's table.
"""

from __future__ import annotations

from scenepolicy.sim import textures as tx
from scenepolicy.sim import object_textures as looks
from scenepolicy.sim.object_textures import ObjectMaterials
from scenepolicy.sim.placement import PlacementError, RoomSpace, wall_slot
from scenepolicy.sim.primitives import Cyl, Obj, box, with_front


def bed_with_nightstands(rng, mats: ObjectMaterials, space: RoomSpace, objs: list[Obj]) -> None:
    """A bed with its head against a wall, pillows and a headboard; a nightstand with a lamp on
    either side where there is room."""
    width = float(rng.choice([0.95, 1.4, 1.6, 1.8]))
    length = float(rng.uniform(1.95, 2.1))
    slot = wall_slot(rng, space, width + 1.1, length)  # room for nightstands
    if slot is None:
        raise PlacementError("bed")
    side, a0 = slot
    a0 += 0.55
    duvet = tx.hsv(rng.uniform(0, 1), rng.uniform(0.2, 0.7), rng.uniform(0.45, 0.9))
    sheet = tx.jitter(rng, (236, 236, 230), 8)
    frame_t = mats.flat("bedframe", mats.wood, 0.06)
    sheet_t = mats.flat("sheet%d" % len(objs), sheet, 0.03)
    duvet_side = mats.tex("duvet%d" % len(objs), lambda: tx.fabric(rng, duvet))
    top = mats.rotated("bedtop%d" % len(objs), side, looks.bed_top(rng, duvet, sheet))
    o = Obj("bed", space.room.index)
    o.parts.append(box(space.rect(side, a0, a0 + width, 0.0, length), 0.0, 0.3, frame_t, frame_t))
    o.parts.append(box(space.rect(side, a0 + 0.03, a0 + width - 0.03, 0.08, length - 0.02), 0.3, 0.56, duvet_side, top))
    hb = mats.tex("headboard", lambda: tx.fabric(rng, tx.jitter(rng, mats.wood2, 20)) if rng.random() < 0.5 else tx.wood(rng, mats.wood2, planks=2))
    o.parts.append(box(space.rect(side, a0 - 0.03, a0 + width + 0.03, 0.0, 0.08), 0.0, 1.05, hb, hb))
    n_p = 1 if width < 1.2 else 2
    pw = (width - 0.2) / n_p
    for k in range(n_p):
        p0 = a0 + 0.1 + k * pw
        o.parts.append(box(space.rect(side, p0 + 0.03, p0 + pw - 0.03, 0.12, 0.5), 0.56, 0.7, sheet_t, sheet_t))
    objs.append(o)
    space.block(space.rect(side, a0, a0 + width, 0.0, length))
    # nightstands with lamps on both sides of the bed head
    ns_t = mats.tex("nightstand", looks.front_doors(rng, mats.wood, 1, drawers=True))
    wood_t = mats.flat("wood", mats.wood)
    shade = mats.flat("shade", tx.jitter(rng, (240, 228, 200), 10), 0.02)
    lamp_base = mats.flat("lampbase", tx.jitter(rng, (120, 110, 100), 30))
    for k, (b0, b1) in enumerate(((a0 - 0.5, a0 - 0.05), (a0 + width + 0.05, a0 + width + 0.5))):
        if k == 1 and rng.random() < 0.3:
            continue
        r = space.rect(side, b0, b1, 0.0, 0.42)
        if b0 < 0 or b1 > space.wall_len(side) or not space.free(r):
            continue
        n = Obj("nightstand", space.room.index)
        n.parts.append(box(r, 0.0, 0.55, with_front(side, wood_t, ns_t), wood_t))
        cx, cz = (r[0] + r[2]) / 2, (r[1] + r[3]) / 2
        n.parts.append(Cyl(cx, cz, 0.05, 0.55, 0.85, lamp_base, lamp_base))
        n.parts.append(Cyl(cx, cz, 0.15, 0.85, 1.1, shade, shade))
        objs.append(n)
        space.block(r)


def wardrobe(rng, mats: ObjectMaterials, space: RoomSpace, objs: list[Obj]) -> None:
    """A tall cupboard with two or three doors against a wall."""
    w = float(rng.uniform(1.0, 1.8))
    slot = wall_slot(rng, space, w, 0.6)
    if slot is None:
        raise PlacementError("wardrobe")
    side, a0 = slot
    r = space.rect(side, a0, a0 + w, 0.0, 0.6)
    c = mats.wood if rng.random() < 0.6 else mats.front
    front = mats.tex("wardrobe%d" % int(w * 10 // 6), looks.front_doors(rng, c, 2 if w < 1.4 else 3))
    plain = mats.flat("wardrobe_side", c)
    objs.append(Obj("wardrobe", space.room.index, [box(r, 0.0, float(rng.uniform(1.95, 2.2)), with_front(side, plain, front), plain)]))
    space.block(r)


def toilet(rng, mats: ObjectMaterials, space: RoomSpace, objs: list[Obj]) -> None:
    """A cistern against a wall and a round bowl in front of it."""
    slot = wall_slot(rng, space, 0.55, 0.75)
    if slot is None:
        raise PlacementError("toilet")
    side, a0 = slot
    p = mats.flat("porcelain", mats.porcelain, 0.03)
    seat = mats.tex("seat", looks.seat_top(rng, mats.porcelain))
    tank = space.rect(side, a0 + 0.07, a0 + 0.48, 0.0, 0.2)
    bowl = space.rect(side, a0 + 0.08, a0 + 0.47, 0.2, 0.6)
    cx, cz = (bowl[0] + bowl[2]) / 2, (bowl[1] + bowl[3]) / 2
    objs.append(Obj("toilet", space.room.index, [box(tank, 0.0, 0.82, p, p), Cyl(cx, cz, 0.2, 0.0, 0.42, p, seat)]))
    space.block(space.rect(side, a0, a0 + 0.55, 0.0, 0.62))


def basin(rng, mats: ObjectMaterials, space: RoomSpace, objs: list[Obj]) -> None:
    """A pedestal basin with a mirror above it."""
    slot = wall_slot(rng, space, 0.65, 0.5)
    if slot is None:
        raise PlacementError("basin")
    side, a0 = slot
    p = mats.flat("porcelain", mats.porcelain, 0.03)
    top = mats.rotated("basintop", side, looks.basin_top(rng, mats.porcelain))
    b = space.rect(side, a0 + 0.05, a0 + 0.6, 0.0, 0.45)
    ped = space.rect(side, a0 + 0.25, a0 + 0.4, 0.0, 0.2)
    mirror = mats.tex("mirror", looks.mirror(rng))
    frame = mats.flat("mirror_edge", (200, 200, 205))
    o = Obj("basin", space.room.index, [box(ped, 0.0, 0.75, p, p), box(b, 0.75, 0.9, p, top),
                                    box(space.rect(side, a0 + 0.05, a0 + 0.6, 0.0, 0.025), 1.2, 1.85, with_front(side, frame, mirror), frame, frame)])
    objs.append(o)
    space.block(space.rect(side, a0, a0 + 0.65, 0.0, 0.5))


def bath_or_shower(rng, mats: ObjectMaterials, space: RoomSpace, objs: list[Obj]) -> None:
    """A bathtub in a corner (60% of bathrooms, where it fits), else a glass shower cubicle."""
    p = mats.flat("porcelain", mats.porcelain, 0.03)
    if rng.random() < 0.6:
        length = float(rng.uniform(1.5, 1.75))
        slot = wall_slot(rng, space, length, 0.75, at=lambda s, span: 0.0 if rng.random() < 0.5 else span - length)
        if slot is not None:
            side, a0 = slot
            r = space.rect(side, a0, a0 + length, 0.0, 0.75)
            top = mats.rotated("tubtop", side, looks.tub_top(rng, mats.porcelain))
            objs.append(Obj("bathtub", space.room.index, [box(r, 0.0, 0.56, p, top)]))
            space.block(r)
            return
    slot = wall_slot(rng, space, 0.9, 0.9, at=lambda s, span: 0.0 if rng.random() < 0.5 else span - 0.9)
    if slot is None:
        raise PlacementError("bathtub/shower")
    side, a0 = slot
    r = space.rect(side, a0, a0 + 0.9, 0.0, 0.9)
    glass = mats.tex("glass", looks.glass(rng))
    tray = mats.flat("tray", (215, 220, 225), 0.02)
    objs.append(Obj("shower", space.room.index, [box(r, 0.0, 0.08, p, tray), box(r, 0.08, 2.0, glass, tray, tray)]))
    space.block(r)


def kitchen_run(rng, mats: ObjectMaterials, space: RoomSpace, objs: list[Obj]) -> None:
    """Counters along one wall with a stove (and maybe a sink) in the run, wall cabinets above,
    a fridge at one end; sometimes a second run around the corner."""
    front = mats.tex("kfront", looks.front_doors(rng, mats.front, 1))
    plain = mats.flat("kside", mats.front)
    stone = mats.flat("stone", mats.stone, 0.08)
    upper = mats.tex("kupper", looks.front_doors(rng, tx.jitter(rng, mats.front, 8), 1))
    fridge_c = mats.steel if rng.random() < 0.5 else tx.jitter(rng, (240, 240, 238), 5)
    fridge_f = mats.tex("fridge", looks.fridge_front(rng, fridge_c))
    fridge_s = mats.flat("fridge_side", fridge_c, 0.03)
    for _ in range(60):
        side = int(rng.integers(4))
        span = space.wall_len(side)
        length = float(min(span, rng.uniform(2.2, 3.6)))
        a0 = 0.0 if rng.random() < 0.5 else span - length
        if length < 2.0 or not space.free(space.rect(side, a0, a0 + length, 0.0, 0.65)):
            continue
        fridge_first = rng.random() < 0.5
        f0 = a0 if fridge_first else a0 + length - 0.7
        c0, c1 = (a0 + 0.72, a0 + length) if fridge_first else (a0, a0 + length - 0.72)
        run = c1 - c0
        if run < 1.2:
            continue
        st0 = c0 + 0.6 * int(rng.integers(0, max(1, int(run / 0.6) - 1)))
        st0 = min(st0, c1 - 0.6)
        fridge = Obj("fridge", space.room.index, [box(space.rect(side, f0, f0 + 0.7, 0.0, 0.68), 0.0, float(rng.uniform(1.75, 1.95)), with_front(side, fridge_s, fridge_f), fridge_s)])
        counter = Obj("counter", space.room.index)
        for s0, s1 in ((c0, st0), (st0 + 0.6, c1)):
            if s1 - s0 > 0.05:
                counter.parts.append(box(space.rect(side, s0, s1, 0.0, 0.6), 0.0, 0.9, with_front(side, plain, front), stone, side_tile=0.6))
        sink_at = [s for s in ((c0, st0), (st0 + 0.6, c1)) if s[1] - s[0] >= 0.8]
        if sink_at and rng.random() < 0.8:
            s0, s1 = sink_at[int(rng.integers(len(sink_at)))]
            s0 = s0 + float(rng.uniform(0, s1 - s0 - 0.8))
            sink = mats.rotated("sink", side, looks.sink_top(rng, mats.stone, mats.steel))
            counter.parts.append(box(space.rect(side, s0, s0 + 0.8, 0.0, 0.6), 0.9, 0.905, stone, sink))
        st_front = mats.tex("oven", looks.oven_front(rng, mats.steel))
        st_side = mats.flat("steel", mats.steel, 0.03)
        stove = Obj("stove", space.room.index, [box(space.rect(side, st0, st0 + 0.6, 0.0, 0.6), 0.0, 0.92, with_front(side, st_side, st_front), mats.rotated("stovetop", side, looks.stove_top(rng)))])
        cab = Obj("cabinets", space.room.index)
        for s0, s1 in ((c0, st0), (st0 + 0.6, c1)):
            if s1 - s0 > 0.05:
                cab.parts.append(box(space.rect(side, s0, s1, 0.0, 0.35), 1.45, 2.2, with_front(side, plain, upper), plain, plain, side_tile=0.6))
        cab.parts.append(box(space.rect(side, st0, st0 + 0.6, 0.0, 0.45), 1.65, 2.2, st_side, st_side, st_side))  # range hood
        objs.extend([fridge, counter, stove, cab])
        space.block(space.rect(side, a0, a0 + length, 0.0, 0.68))
        # second run on a neighbouring wall (L-shaped kitchen)
        if rng.random() < 0.5:
            other = [s for s in range(4) if (s < 2) != (side < 2)]
            s2 = int(rng.choice(other))
            span2 = space.wall_len(s2)
            l2 = float(min(span2 - 0.7, rng.uniform(1.2, 2.4)))
            b0 = 0.0 if rng.random() < 0.5 else span2 - l2
            r2 = space.rect(s2, b0, b0 + l2, 0.0, 0.6)
            if l2 > 1.0 and space.free(r2):
                counter.parts.append(box(r2, 0.0, 0.9, with_front(s2, plain, front), stone, side_tile=0.6))
                cab.parts.append(box(space.rect(s2, b0, b0 + l2, 0.0, 0.35), 1.45, 2.2, with_front(s2, plain, upper), plain, plain, side_tile=0.6))
                space.block(r2)
        return
    raise PlacementError("kitchen counters")


def table_with_chairs(rng, mats: ObjectMaterials, space: RoomSpace, objs: list[Obj], kind: str, size: tuple[float, float], chairs_per_side: int) -> bool:
    """A table of ``kind`` in the open with chairs along its long sides (sometimes its ends too);
    False when none fits."""
    x0, z0, x1, z1 = space.inner
    w, d = size
    if rng.random() < 0.5:
        w, d = d, w
    wood_t = mats.flat("table" + kind, mats.wood)
    chair_c = mats.wood if rng.random() < 0.6 else tx.jitter(rng, mats.front, 10)
    chair_t = mats.flat("chair" + kind, chair_c)
    for _ in range(40):
        cx = float(rng.uniform(x0 + w / 2 + 0.55, x1 - w / 2 - 0.55)) if x1 - x0 > w + 1.1 else (x0 + x1) / 2
        cz = float(rng.uniform(z0 + d / 2 + 0.55, z1 - d / 2 - 0.55)) if z1 - z0 > d + 1.1 else (z0 + z1) / 2
        t = (cx - w / 2, cz - d / 2, cx + w / 2, cz + d / 2)
        outer = (t[0] - 0.5, t[1] - 0.5, t[2] + 0.5, t[3] + 0.5)
        if not space.free(outer, 0.0):
            continue
        table = Obj(kind, space.room.index, [box(t, 0.71, 0.76, wood_t, wood_t)])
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
            objs.append(chair(sx, sz, where, chair_t, space.room.index))
        space.block(outer)
        return True
    return False


def chair(cx: float, cz: float, where: str, tex: int, room: int) -> Obj:
    """A chair centred at ``(cx, cz)`` on the ``where`` side (zmin, zmax, xmin, xmax) of a table."""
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


def dining_set(rng, mats: ObjectMaterials, space: RoomSpace, objs: list[Obj]) -> None:
    """A dining table with chairs and a pendant lamp above it, and a sideboard with a vase."""
    size = (float(rng.uniform(1.4, 2.0)), float(rng.uniform(0.8, 1.0)))
    if not table_with_chairs(rng, mats, space, objs, "dining_table", size, 2 if size[0] < 1.7 else 3):
        raise PlacementError("dining table")
    lamp = mats.flat("pendant", tx.hsv(rng.uniform(0, 1), rng.uniform(0.0, 0.5), rng.uniform(0.3, 0.95)), 0.02)
    t = objs[-1] if objs[-1].kind == "dining_table" else next(o for o in reversed(objs) if o.kind == "dining_table")
    x0, z0, x1, z1 = t.parts[0].x0, t.parts[0].z0, t.parts[0].x1, t.parts[0].z1
    t.parts.append(Cyl((x0 + x1) / 2, (z0 + z1) / 2, 0.2, 1.75, 1.95, lamp, lamp))
    t.parts.append(Cyl((x0 + x1) / 2, (z0 + z1) / 2, 0.01, 1.95, 2.5, mats.flat("cord", (30, 30, 30)), mats.flat("cord", (30, 30, 30))))
    # sideboard
    w = float(rng.uniform(1.2, 1.8))
    slot = wall_slot(rng, space, w, 0.45)
    if slot is None:
        raise PlacementError("sideboard")
    side, a0 = slot
    r = space.rect(side, a0, a0 + w, 0.0, 0.45)
    front = mats.tex("sideboard%d" % int(w * 10 // 5), looks.front_doors(rng, mats.wood2, 3, drawers=True))
    plain = mats.flat("wood2", mats.wood2)
    sb = Obj("sideboard", space.room.index, [box(r, 0.0, 0.85, with_front(side, plain, front), plain)])
    vase = mats.flat("vase", tx.hsv(rng.uniform(0, 1), rng.uniform(0.3, 0.8), rng.uniform(0.4, 0.9)), 0.03)
    sb.parts.append(Cyl(r[0] + (r[2] - r[0]) * 0.3, (r[1] + r[3]) / 2, 0.07, 0.85, 1.15, vase, vase))
    objs.append(sb)
    space.block(r)


def living_room_set(rng, mats: ObjectMaterials, space: RoomSpace, objs: list[Obj]) -> None:
    """A sofa facing a TV on the opposite wall, a coffee table and a rug between them; maybe an
    armchair and a bookshelf."""
    fabric_c = tx.hsv(rng.uniform(0, 1), rng.uniform(0.15, 0.6), rng.uniform(0.25, 0.75))
    fab = mats.tex("sofa", lambda: tx.fabric(rng, fabric_c))
    for _ in range(40):
        side = int(rng.integers(4))
        opp = {0: 1, 1: 0, 2: 3, 3: 2}[side]
        span = space.wall_len(side)
        depth_room = space.wall_len(2 if side < 2 else 0)
        w = float(min(span - 0.2, rng.uniform(1.8, 2.4)))
        if w < 1.5 or depth_room < 3.0:
            continue
        a0 = float(rng.uniform(0, span - w))
        sofa_r = space.rect(side, a0, a0 + w, 0.0, 0.9)
        mid = a0 + w / 2
        tv_w = float(rng.uniform(1.2, 1.6))
        tv_a = min(max(mid - tv_w / 2, 0.0), span - tv_w)
        tv_r = space.rect(opp, tv_a, tv_a + tv_w, 0.0, 0.42)
        if not (space.free(sofa_r) and space.free(tv_r)):
            continue
        seat = mats.rotated("sofaseat", side, looks.sofa_seat(rng, fabric_c))
        sofa = Obj("sofa", space.room.index, [
            box(space.rect(side, a0 + 0.18, a0 + w - 0.18, 0.2, 0.9), 0.0, 0.46, fab, seat),
            box(space.rect(side, a0, a0 + w, 0.0, 0.22), 0.0, 0.86, fab, fab),
            box(space.rect(side, a0, a0 + 0.18, 0.0, 0.9), 0.0, 0.62, fab, fab),
            box(space.rect(side, a0 + w - 0.18, a0 + w, 0.0, 0.9), 0.0, 0.62, fab, fab),
        ])
        stand_t = mats.flat("tvstand", mats.wood2 if rng.random() < 0.5 else (40, 40, 42))
        screen = mats.tex("screen", looks.screen(rng))
        dark = mats.flat("tvback", (30, 30, 33), 0.02)
        sw = tv_w - 0.2
        tv = Obj("tv", space.room.index, [
            box(tv_r, 0.0, 0.5, stand_t, stand_t),
            box(space.rect(opp, tv_a + 0.1, tv_a + 0.1 + sw, 0.12, 0.17), 0.62, 0.62 + sw * 0.56, with_front(opp, dark, screen), dark, dark),
            box(space.rect(opp, tv_a + tv_w / 2 - 0.15, tv_a + tv_w / 2 + 0.15, 0.1, 0.25), 0.5, 0.62, dark, dark),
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
        if not space.free(ct, 0.0):
            continue
        x0, z0, x1, z1 = space.inner
        rug_r = (max(rug_r[0], x0), max(rug_r[1], z0), min(rug_r[2], x1), min(rug_r[3], z1))
        ct_t = mats.flat("coffee", mats.wood if rng.random() < 0.7 else (60, 60, 62))
        ct_top = mats.tex("coffeetop", lambda: tx.wood(rng, mats.wood, planks=2)) if rng.random() < 0.5 else ct_t
        coffee = Obj("coffee_table", space.room.index, [box(ct, 0.36, 0.42, ct_t, ct_top)])
        for lx, lz in ((ct[0] + 0.03, ct[1] + 0.03), (ct[2] - 0.08, ct[1] + 0.03), (ct[0] + 0.03, ct[3] - 0.08), (ct[2] - 0.08, ct[3] - 0.08)):
            coffee.parts.append(box((lx, lz, lx + 0.05, lz + 0.05), 0.0, 0.36, ct_t, ct_t))
        rug_t = mats.tex("rug", looks.rug(rng))
        rug = Obj("rug", space.room.index, [box(rug_r, 0.0, 0.012, rug_t, rug_t)], obstacle=False)
        objs.extend([rug, sofa, tv, coffee])
        space.block(sofa_r), space.block(tv_r), space.block(ct)
        # maybe an armchair and a bookshelf
        if rng.random() < 0.5:
            slot = wall_slot(rng, space, 0.85, 0.85)
            if slot is not None:
                s2, b0 = slot
                r = space.rect(s2, b0, b0 + 0.85, 0.0, 0.85)
                seat2 = mats.rotated("sofaseat1", s2, lambda: tx.fabric(rng, fabric_c))
                objs.append(Obj("armchair", space.room.index, [
                    box(space.rect(s2, b0 + 0.15, b0 + 0.7, 0.2, 0.85), 0.0, 0.45, fab, seat2),
                    box(space.rect(s2, b0, b0 + 0.85, 0.0, 0.2), 0.0, 0.85, fab, fab),
                    box(space.rect(s2, b0, b0 + 0.15, 0.0, 0.85), 0.0, 0.6, fab, fab),
                    box(space.rect(s2, b0 + 0.7, b0 + 0.85, 0.0, 0.85), 0.0, 0.6, fab, fab),
                ]))
                space.block(r)
        if rng.random() < 0.5:
            bookshelf(rng, mats, space, objs)
        return
    raise PlacementError("living room set")


def bookshelf(rng, mats: ObjectMaterials, space: RoomSpace, objs: list[Obj]) -> None:
    """Shelves of books against a wall, where one fits."""
    w = float(rng.uniform(0.8, 1.4))
    slot = wall_slot(rng, space, w, 0.35)
    if slot is None:
        return
    side, a0 = slot
    r = space.rect(side, a0, a0 + w, 0.0, 0.35)
    plain = mats.flat("wood", mats.wood)
    shelves = mats.tex("shelves%d" % len(objs), looks.shelves(rng, mats.wood))
    objs.append(Obj("bookshelf", space.room.index, [box(r, 0.0, float(rng.uniform(1.6, 2.0)), with_front(side, plain, shelves), plain)]))
    space.block(r)


def plant(rng, mats: ObjectMaterials, space: RoomSpace, objs: list[Obj]) -> None:
    """Generic clutter found in any room type (so no single object gives the room away)."""
    slot = wall_slot(rng, space, 0.45, 0.45, at=lambda s, span: 0.0 if rng.random() < 0.5 else span - 0.45)
    if slot is None:
        return
    side, a0 = slot
    r = space.rect(side, a0, a0 + 0.45, 0.0, 0.45)
    cx, cz = (r[0] + r[2]) / 2, (r[1] + r[3]) / 2
    pot = mats.flat("pot", tx.jitter(rng, (150, 80, 50), 25))
    leaves = mats.tex("leaves", lambda: tx.carpet(rng, tx.hsv(rng.uniform(0.25, 0.4), rng.uniform(0.45, 0.8), rng.uniform(0.25, 0.55))))
    h = float(rng.uniform(0.7, 1.4))
    objs.append(Obj("plant", space.room.index, [Cyl(cx, cz, 0.16, 0.0, 0.35, pot, pot), Cyl(cx, cz, 0.22, 0.35, h, leaves, leaves)]))
    space.block(r)
