"""Contact sheets of a generated home: the 12 views of one scan point, or a showcase of views
from every room type plus a near-wall view and a doorway view, each captioned."""

from __future__ import annotations

import json
from pathlib import Path

from PIL import Image, ImageDraw, ImageFont

from scenepolicy.errors import UserError
from scenepolicy.sim.home import VIEWS

NBSP = "\u00a0"

def _font(size: int = 13):
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow without FreeType
        return ImageFont.load_default()


def _json(path: Path, what: str):
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"{path}: missing; {what}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise UserError(f"{path}: cannot read this file ({e}); regenerate the home with `scenepolicy sim generate`") from None


def _read(home_dir: Path) -> tuple[dict, list[list[str]]]:
    home_dir = Path(home_dir)
    if not home_dir.is_dir():
        raise UserError(f"{home_dir}: home folder not found (make one with `scenepolicy sim generate`)")
    plan = _json(home_dir / "home.json", "contact sheets need a simulated home (written by `scenepolicy sim generate`)")
    from scenepolicy.sim.avd_writer import image_name

    names = [[image_name(plan["scene"], p["index"], k) for k in range(VIEWS)] for p in plan["points"]]
    return plan, names


def _image(path: Path, size: int) -> Image.Image:
    if not path.is_file():
        raise UserError(f"{path}: image missing (regenerate the home with `scenepolicy sim generate`)")
    try:
        with Image.open(path) as im:
            return im.convert("RGB").resize((size, size), Image.BILINEAR)
    except (OSError, SyntaxError, ValueError) as e:  # PIL: unidentified, truncated or corrupt image data
        detail = str(e).replace(f" {str(path)!r}", "") or type(e).__name__
        raise UserError(f"{path}: cannot read this image ({detail}); regenerate the home with `scenepolicy sim generate` "
                        "or replace the file") from None


def _wrap(text: str, font, width: int) -> list[str]:
    """Caption lines that fit ``width`` pixels. Words wrap at plain spaces (a no-break space,
    ``\\u00a0``, keeps "view 3" together); a word too long on its own is cut with an ellipsis,
    which only happens for tiles under about 60 px."""
    lines: list[str] = []
    for para in text.split("\n"):
        line = ""
        for word in (w for w in para.split(" ") if w):
            cand = f"{line} {word}".strip()
            if not line or font.getlength(cand) <= width:
                line = cand
            else:
                lines.append(line)
                line = word
        lines.append(line)
    out = []
    for ln in lines:
        ln = ln.replace(NBSP, " ")
        while font.getlength(ln) > width and len(ln) > 1:
            ln = ln[:-2] + "\u2026"
        out.append(ln)
    return out


def _tiles(items: list[tuple[Path, str]], size: int) -> list[Image.Image]:
    """One tile per (image, caption); every caption wrapped to the tile width, and every tile as
    tall as the longest caption needs, so no caption is clipped."""
    f = _font(12 if size >= 160 else 10)
    line_h = (f.getbbox("Ag")[3] - f.getbbox("Ag")[1]) + 4
    wrapped = [_wrap(cap, f, size - 8) for _, cap in items]
    cap_h = max(len(w) for w in wrapped) * line_h + 6
    out = []
    for (path, _), lines in zip(items, wrapped):
        tile = Image.new("RGB", (size, size + cap_h), (250, 250, 250))
        tile.paste(_image(path, size), (0, 0))
        d = ImageDraw.Draw(tile)
        for i, line in enumerate(lines):
            d.text((4, size + 3 + i * line_h), line, fill=(20, 20, 20), font=f)
        out.append(tile)
    return out


def _grid(tiles: list[Image.Image], cols: int, title: str) -> Image.Image:
    w, h = tiles[0].size
    rows = (len(tiles) + cols - 1) // cols
    f = _font(14)
    title_lines = _wrap(title, f, max(cols * w, 200) - 8)
    top = 8 + 18 * len(title_lines)
    sheet = Image.new("RGB", (cols * w + (cols + 1) * 4, rows * h + (rows + 1) * 4 + top), (255, 255, 255))
    d = ImageDraw.Draw(sheet)
    for i, line in enumerate(title_lines):
        d.text((6, 4 + 18 * i), line, fill=(0, 0, 0), font=f)
    for i, t in enumerate(tiles):
        sheet.paste(t, (4 + (i % cols) * (w + 4), top + 4 + (i // cols) * (h + 4)))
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
    items = []
    for k in range(VIEWS):
        v = p["views"][k]
        seen = plan["rooms"][v["center_room"]]["type"] if v["through_door"] else ""
        cap = f"view{NBSP}{k}, yaw{NBSP}{30 * k}{NBSP}deg\n{p['label']}" + (f" (sees{NBSP}{seen})" if seen else "")
        items.append((Path(home_dir) / "jpg_rgb" / names[point][k], cap))
    tiles = _tiles(items, size)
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
        ann = _json(root / "annotations.json", "regenerate the home with `scenepolicy sim generate`")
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
                picks.append((root, names[point][k], f"{t}\n{root.name} point{NBSP}{point}, view{NBSP}{k}"))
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
    tiles = _tiles([(r / "jpg_rgb" / name, cap) for r, name, cap in picks], size)
    title = "simulated homes: caption = label (the room the camera stands in)"
    return _save(_grid(tiles, min(4, len(tiles)), title), out, max_kb)
