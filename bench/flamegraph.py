"""A flame graph as a self-contained SVG, from collapsed stacks (``root;caller;leaf`` -> samples,
as py-spy's ``raw`` format writes them): one box per frame, as wide as the samples under it,
callers below callees; each box's tooltip gives its samples and share. Boxes narrower than
``min_share`` of the whole are left out, so the file stays small."""

from __future__ import annotations

from html import escape
from pathlib import Path

WIDTH = 1200
ROW = 16
FONT = 11
CHAR_PX = 6.2  # about one character of an 11 px sans-serif font


def _tree(stacks: dict[tuple[str, ...], int]) -> dict:
    root: dict = {"n": 0, "kids": {}}
    for frames, n in stacks.items():
        node = root
        node["n"] += n
        for f in frames:
            node = node["kids"].setdefault(f, {"n": 0, "kids": {}})
            node["n"] += n
    return root


def _depth(node: dict) -> int:
    return 1 + max((_depth(k) for k in node["kids"].values()), default=0)


def write_svg(stacks: dict[tuple[str, ...], int], out: Path, title: str, colour_of=None, min_share: float = 0.001) -> Path:
    """Write the flame graph of ``stacks``; ``colour_of(frame) -> '#rrggbb'`` colours the boxes."""
    root = _tree(stacks)
    total = max(root["n"], 1)
    height = (_depth(root) + 2) * ROW + 30
    boxes: list[str] = []

    def draw(node: dict, name: str, x: float, level: int) -> None:
        w = WIDTH * node["n"] / total
        if node["n"] / total < min_share:
            return
        y = height - (level + 1) * ROW - 10
        label = name if name else "all"
        fill = "#c8c8c8" if not name or colour_of is None else colour_of(name)
        text = label[: int((w - 4) / CHAR_PX)] if w > 4 * CHAR_PX else ""
        boxes.append(f'<g><title>{escape(label)}: {node["n"]} samples, {100 * node["n"] / total:.1f} %</title>'
                     f'<rect x="{x:.1f}" y="{y}" width="{max(w - 0.5, 0.1):.1f}" height="{ROW - 1}" fill="{fill}"/>'
                     + (f'<text x="{x + 2:.1f}" y="{y + ROW - 4}">{escape(text)}</text>' if text else "") + "</g>")
        for kid_name, kid in sorted(node["kids"].items(), key=lambda kv: -kv[1]["n"]):
            draw(kid, kid_name, x, level + 1)
            x += WIDTH * kid["n"] / total

    draw(root, "", 0.0, 0)
    svg = (f'<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{height}" '
           f'font-family="sans-serif" font-size="{FONT}">'
           f'<rect width="100%" height="100%" fill="#ffffff"/>'
           f'<text x="4" y="16" font-size="13">{escape(title)}</text>' + "".join(boxes) + "</svg>\n")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(svg)
    return out
