"""Contact sheets of a generated home: the 12 views of one scan point, or a showcase of views
from every room type plus a near-wall view and a doorway view, each captioned."""

from __future__ import annotations

import json
from pathlib import Path

from PIL import Image, ImageDraw, ImageFont

from scenepolicy.errors import UserError
from scenepolicy.sim.home import VIEWS

CAPTION = 30


def _font(size: int = 13):
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow without FreeType
        return ImageFont.load_default()


def _read(home_dir: Path) -> tuple[dict, list[list[str]]]:
    home_dir = Path(home_dir)
    if not home_dir.is_dir():
        raise UserError(f"{home_dir}: home folder not found (make one with `scenepolicy sim generate`)")
    hj = home_dir / "home.json"
    if not hj.is_file():
        raise UserError(f"{hj}: missing; contact sheets need a simulated home (written by `scenepolicy sim generate`)")
    plan = json.loads(hj.read_text())
    from scenepolicy.sim.avd_writer import image_name

    names = [[image_name(plan["scene"], p["index"], k) for k in range(VIEWS)] for p in plan["points"]]
    return plan, names


def _tile(path: Path, caption: str, size: int) -> Image.Image:
    if not path.is_file():
        raise UserError(f"{path}: image missing (regenerate the home)")
    with Image.open(path) as im:
        img = im.convert("RGB").resize((size, size), Image.BILINEAR)
    tile = Image.new("RGB", (size, size + CAPTION), (250, 250, 250))
    tile.paste(img, (0, 0))
    d = ImageDraw.Draw(tile)
    f = _font(12 if size >= 160 else 10)
    for i, line in enumerate(caption.split("\n")[:2]):
        d.text((4, size + 2 + i * 13), line, fill=(20, 20, 20), font=f)
    return tile


def _grid(tiles: list[Image.Image], cols: int, title: str) -> Image.Image:
    w, h = tiles[0].size
    rows = (len(tiles) + cols - 1) // cols
    sheet = Image.new("RGB", (cols * w + (cols + 1) * 4, rows * h + (rows + 1) * 4 + 22), (255, 255, 255))
    ImageDraw.Draw(sheet).text((6, 4), title, fill=(0, 0, 0), font=_font(14))
    for i, t in enumerate(tiles):
        sheet.paste(t, (4 + (i % cols) * (w + 4), 26 + (i // cols) * (h + 4)))
    return sheet


def _save(sheet: Image.Image, out: Path, max_kb: int) -> Path:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out, optimize=True)
    if max_kb and out.stat().st_size > max_kb * 1024:
        sheet.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(out, optimize=True)
    return out


def point_sheet(home_dir: Path, point: int, out: Path, size: int = 160, max_kb: int = 0) -> Path:
    plan, names = _read(home_dir)
    if not 0 <= point < len(names):
        raise UserError(f"--point {point}: the home has points 0..{len(names) - 1}")
    p = plan["points"][point]
    tiles = []
    for k in range(VIEWS):
        v = p["views"][k]
        seen = plan["rooms"][v["center_room"]]["type"] if v["through_door"] else ""
        cap = f"view {k}  yaw {30 * k} deg\n{p['label']}" + (f" (sees {seen})" if seen else "")
        tiles.append(_tile(Path(home_dir) / "jpg_rgb" / names[point][k], cap, size))
    title = f"{Path(home_dir).name} point {point} ({p['label']}) at x={p['position'][0]:.2f} z={p['position'][1]:.2f}: views clockwise"
    return _save(_grid(tiles, 6, title), out, max_kb)


def showcase(home_dirs: list[Path], out: Path, size: int = 160, max_kb: int = 500) -> Path:
    """One informative view per room type (from the first home that has it), the view nearest a
    blank wall and a doorway view (from the first home)."""
    if isinstance(home_dirs, (str, Path)):
        home_dirs = [Path(home_dirs)]
    homes = [(Path(h), *_read(Path(h))) for h in home_dirs]
    picks: list[tuple[Path, str, str]] = []
    done: set[str] = set()
    for root, plan, names in homes:
        ann = json.loads((root / "annotations.json").read_text())
        room_of = {f["id"]: f["room"] for f in plan["furniture"]}

        n_px = plan["camera"]["width"] * plan["camera"]["height"]

        def coverage(p: dict, k: int) -> float:
            """Several objects of the camera's own room, covering a fair part of the image
            without one of them filling it."""
            boxes = [b for b in ann[names[p["index"]][k]]["bounding_boxes"] if room_of.get(b[4]) == p["room"]]
            frac = sum((b[2] - b[0] + 1) * (b[3] - b[1] + 1) for b in boxes) / n_px
            big = max(((b[2] - b[0] + 1) * (b[3] - b[1] + 1) / n_px for b in boxes), default=0.0)
            return len(boxes) + 3.0 * min(frac, 0.35) - 3.0 * (big > 0.45)

        for t in sorted({r["type"] for r in plan["rooms"]} - done):
            best = max(((coverage(p, k), p["index"], k) for p in plan["points"] if p["label"] == t
                        for k, v in enumerate(p["views"]) if not v["through_door"]), default=None)
            if best:
                _, point, k = best
                done.add(t)
                picks.append((root, names[point][k], f"{t}\n{root.name} point {point} view {k}"))
    root, plan, names = homes[0]
    rooms = plan["rooms"]
    wall = min(((v["center_depth"], p["index"], k) for p in plan["points"] for k, v in enumerate(p["views"]) if v["objects"] == 0),
               default=None)
    if wall:
        p = plan["points"][wall[1]]
        picks.append((root, names[wall[1]][wall[2]], f"near wall ({wall[0]:.2f} m)\nin {p['label']}"))
    door = max(((v["center_depth"], p["index"], k) for p in plan["points"] for k, v in enumerate(p["views"]) if v["through_door"]),
               default=None)
    if door:
        p = plan["points"][door[1]]
        v = p["views"][door[2]]
        picks.append((root, names[door[1]][door[2]], f"doorway: in {p['label']}\nsees {rooms[v['center_room']]['type']}"))
    tiles = [_tile(r / "jpg_rgb" / name, cap, size) for r, name, cap in picks]
    title = "simulated homes: caption = label (the room the camera stands in)"
    return _save(_grid(tiles, min(4, len(tiles)), title), out, max_kb)
