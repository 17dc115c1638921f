"""The semantic map as a self-contained SVG picture.

What it draws:

- every node at its pose (``x``, ``y`` in metres, y up), the picture's ``viewBox`` fitted to the
  poses with a scale bar; when some node has no pose, the nodes are laid out in rows in their
  order instead (and the picture says so);
- the path: an arrow from each node to the next one of its path, the first node of each path
  marked "start";
- nodes coloured by label: filled with a dark outline where the classifier ran (recognised),
  a coloured ring with a dashed outline where the label was inherited;
- the label written on the picture beside the first node of each run of one label along a path
  (every node's label, score and decision also in its hover tooltip);
- optionally the ground truth (``truth``: node id -> label, or a ``truth`` field on the nodes):
  a square in the true label's colour behind each node, a red cross on nodes labelled wrong,
  and the count of right nodes in the caption;
- a legend of the label colours and the marks, the pending node if one waits for a view.
"""

from __future__ import annotations

import math
from typing import Mapping
from xml.sax.saxutils import escape

PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")
WRONG = "#d62728"
MAP_PX = 560.0  # the longer side of the drawn map area, in pixels, for up to MAP_PX_NODES nodes
MAP_PX_NODES = 200  # past it the area grows with the square root of the node count (as many nodes per pixel)
NEAR_CAP = 1024  # boxes summed per overlap query: past it (one spot visited that often) the first ones
MIN_W = 460.0  # narrowest picture (room for the legend)


def _text_w(text: str, size: float, bold: bool = True) -> float:
    """About how wide ``text`` is in a sans-serif font (no font metrics in a self-contained SVG)."""
    return len(text) * size * (0.64 if bold else 0.56)


def _overlap(a: tuple[float, float, float, float], b: tuple[float, float, float, float]) -> float:
    return max(0.0, min(a[2], b[2]) - max(a[0], b[0])) * max(0.0, min(a[3], b[3]) - max(a[1], b[1]))


class _Boxes:
    """Boxes in a uniform grid of ``cell`` pixels: ``overlap`` sums a box's overlap with the boxes
    it may touch (those sharing a cell), in the order they were added, as the sum over every box
    would (the others add exactly 0.0), so a label's placement costs the boxes near it, not all of
    them. Many near boxes (a robot that came back to one spot) are summed with numpy: ``cumsum``
    adds left to right as Python's ``sum`` does, so the result is the same float; past
    ``NEAR_CAP`` of them only the first are counted, so a query's cost is bounded.""" 

    def __init__(self, cell: float = 48.0):
        self.cell = cell
        self.boxes: list[tuple[float, float, float, float]] = []
        self.grid: dict[tuple[int, int], list[int]] = {}
        self._arr = None
        self._cell_arr: dict = {}  # cell -> its indices as an array, until the cell gets another box
        self.examined = 0  # boxes looked at by the queries, in all (a test checks it grows linearly)

    def _cells(self, b: tuple[float, float, float, float]):
        c = self.cell
        for gx in range(math.floor(b[0] / c), math.floor(b[2] / c) + 1):
            for gy in range(math.floor(b[1] / c), math.floor(b[3] / c) + 1):
                yield gx, gy

    def add(self, b: tuple[float, float, float, float]) -> None:
        i = len(self.boxes)
        self.boxes.append(b)
        if self._arr is not None:
            if i >= len(self._arr):  # grown by doubling: adding a box costs O(1) on average
                import numpy as np

                grown = np.empty((2 * len(self._arr), 4), np.float64)
                grown[:i] = self._arr[:i]
                self._arr = grown
            self._arr[i] = b
        for k in self._cells(b):
            self.grid.setdefault(k, []).append(i)
            self._cell_arr.pop(k, None)

    def _indices(self, k):
        a = self._cell_arr.get(k)
        if a is None:
            import numpy as np

            a = self._cell_arr[k] = np.asarray(self.grid[k], np.int64)
        return a

    def overlap(self, b: tuple[float, float, float, float]) -> float:
        cells = [k for k in self._cells(b) if k in self.grid]
        lists = [self.grid[k] for k in cells]
        if not lists:
            return 0
        n = sum(len(x) for x in lists)
        self.examined += n
        if n <= 12:
            near = sorted(set().union(*lists))
            return sum(_overlap(b, self.boxes[i]) for i in near)
        import numpy as np

        if self._arr is None:
            self._arr = np.empty((max(64, 2 * len(self.boxes)), 4), np.float64)
            self._arr[:len(self.boxes)] = np.asarray(self.boxes, np.float64).reshape(-1, 4)
        idx = np.unique(np.concatenate([self._indices(k) for k in cells]))[:NEAR_CAP]
        a = self._arr[idx]
        w = np.maximum(0.0, np.minimum(a[:, 2], b[2]) - np.maximum(a[:, 0], b[0]))
        h = np.maximum(0.0, np.minimum(a[:, 3], b[3]) - np.maximum(a[:, 1], b[1]))
        return float(np.cumsum(w * h)[-1])


def _nice_metres(target: float) -> float:
    """1, 2 or 5 times a power of ten, close below ``target``."""
    if target <= 0:
        return 1.0
    p = 10 ** math.floor(math.log10(target))
    return max(m * p for m in (1, 2, 5) if m * p <= target)


def _layout(nodes: list[dict]) -> tuple[dict[str, tuple[float, float]], float, float, float | None]:
    """Node positions in picture pixels (map area from (0, 0)), the area's size, and pixels per
    metre (None for the row layout)."""
    pad = 34.0  # room for the labels written beside the outer nodes
    poses = [n.get("pose") for n in nodes]
    pos: dict[str, tuple[float, float]] = {}
    if nodes and all(p is not None for p in poses):
        xs = [float(p["x"]) for p in poses]
        ys = [float(p["y"]) for p in poses]
        span = max(max(xs) - min(xs), max(ys) - min(ys))
        side = MAP_PX * math.sqrt(max(1.0, len(nodes) / MAP_PX_NODES))
        s = min(120.0, side / span) if span > 1e-9 else 60.0  # px per metre; never more than 120
        x_min, y_max = min(xs), max(ys)  # once, not once per node
        for n, x, y in zip(nodes, xs, ys):  # y up in the world, down in SVG
            pos[n["node_id"]] = (pad + (x - x_min) * s, pad + (y_max - y) * s)
        return pos, 2 * pad + (max(xs) - min(xs)) * s, 2 * pad + (max(ys) - min(ys)) * s, s
    per_row = max(1, min(12, int(math.ceil(math.sqrt(max(1, len(nodes)) * 1.5)))))
    step_x, step_y = 76.0, 64.0  # room for a label between nodes
    for i, n in enumerate(nodes):
        r, c = divmod(i, per_row)
        c = c if r % 2 == 0 else per_row - 1 - c  # serpentine
        pos[n["node_id"]] = (pad + c * step_x, pad + r * step_y)
    rows = (len(nodes) - 1) // per_row + 1 if nodes else 1
    return pos, 2 * pad + (min(per_row, max(1, len(nodes))) - 1) * step_x, 2 * pad + (rows - 1) * step_y, None


UNKNOWN, UNKNOWN_COLOUR = "unknown", "#9e9e9e"  # a node below the robot's unknown_below: grey, whatever the label set
LEGEND_ALL_UP_TO = 24  # a larger label set (Places365's 365) lists only the labels the map shows


def legend_labels(labels: list[str], nodes: list[dict]) -> list[str]:
    """The labels the legend shows: all of a small label set, else those on the map; ``unknown`` last when a node has it."""
    shown = {n["label"] for n in nodes}
    out = labels if len(labels) <= LEGEND_ALL_UP_TO else [lab for lab in labels if lab in shown]
    return out + [UNKNOWN] if UNKNOWN in shown else out


def _top_probs(probs: Mapping[str, float], k: int = 3) -> str:
    return ", ".join(f"{lab} {p:.2f}" for lab, p in sorted(probs.items(), key=lambda kv: -kv[1])[:k])

WORK: dict[str, int] = {"examined": 0}  # boxes the label placement looked at, summed over renders


def render(m: dict, truth: Mapping[str, str] | None = None) -> str:
    """The SVG text of map ``m`` (the ``GET /v1/robots/{id}/map`` answer). ``truth``: optional
    ground-truth label per node id (nodes may also carry a ``truth`` field)."""
    nodes = list(m["nodes"])
    labels = legend_labels(list(m["labels"]), nodes)
    colour = {lab: PALETTE[i % len(PALETTE)] for i, lab in enumerate(m["labels"])}
    colour[UNKNOWN] = UNKNOWN_COLOUR
    truth = dict(truth or {})
    for n in nodes:
        if n.get("truth") is not None and n["node_id"] not in truth:
            truth[n["node_id"]] = n["truth"]
    ids = {n["node_id"] for n in nodes}
    truth = {k: v for k, v in truth.items() if k in ids}
    pending = m.get("pending")
    pos, map_w, map_h, px_per_m = _layout(nodes)

    n_paths = len({n.get("path") for n in nodes})
    head = f'semantic map of {m["robot_id"]}: {len(nodes)} node{"s" * (len(nodes) != 1)}, {n_paths} path{"s" * (n_paths != 1)}'
    sub = ("positions: the poses sent (x right, y up)" if px_per_m else
           "no poses sent: nodes laid out in rows in their order")
    if truth:
        right = sum(1 for n in nodes if truth.get(n["node_id"]) == n["label"])
        sub += f"; {right}/{len(truth)} right against the ground truth"
    if m.get("dropped_nodes"):
        sub += f'; {m["dropped_nodes"]} oldest nodes dropped'
    title_h = 40.0
    W = max(MIN_W, map_w, 20 + _text_w(head, 14), 20 + _text_w(sub, 11, bold=False))
    x_off = (W - map_w) / 2
    pos = {k: (x + x_off, y + title_h) for k, (x, y) in pos.items()}
    legend_rows = (len(labels) + 3) // 4
    legend_h = 22.0 * legend_rows + 22.0 * 2 + (22.0 if truth else 0.0) + (20.0 if pending else 0.0) + 16.0
    H = title_h + map_h + legend_h

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{W:.0f}" height="{H:.0f}" viewBox="0 0 {W:.1f} {H:.1f}" '
           'font-family="sans-serif" font-size="11">',
           f'<title>{escape("semantic map of " + str(m["robot_id"]))}</title>',
           '<defs><marker id="arrow" viewBox="0 0 10 10" refX="10" refY="5" markerWidth="7" markerHeight="7" '
           'orient="auto-start-reverse"><path d="M 0 0 L 10 5 L 0 10 z" fill="#888"/></marker></defs>',
           '<rect width="100%" height="100%" fill="white"/>']

    out.append(f'<text x="10" y="18" font-size="14" font-weight="bold">{escape(head)}</text>')
    out.append(f'<text x="10" y="33" fill="#555">{escape(sub)}</text>')
    out.append(f'<rect x="{x_off:.1f}" y="{title_h:.1f}" width="{map_w:.1f}" height="{map_h:.1f}" fill="#fafafa" stroke="#ddd"/>')

    # the path: arrows between consecutive nodes
    for e in m["edges"]:
        if e["source"] in pos and e["target"] in pos:
            (x1, y1), (x2, y2) = pos[e["source"]], pos[e["target"]]
            d = math.hypot(x2 - x1, y2 - y1)
            if d < 1e-6:
                continue
            ux, uy = (x2 - x1) / d, (y2 - y1) / d
            r = min(12.0, d / 2)
            out.append(f'<line x1="{x1 + ux * r:.1f}" y1="{y1 + uy * r:.1f}" x2="{x2 - ux * r:.1f}" y2="{y2 - uy * r:.1f}" '
                       'stroke="#888" stroke-width="1.6" marker-end="url(#arrow)" class="edge"/>')

    # ground truth behind the nodes
    for n in nodes:
        t = truth.get(n["node_id"])
        if t is not None:
            x, y = pos[n["node_id"]]
            out.append(f'<rect x="{x - 13:.1f}" y="{y - 13:.1f}" width="26" height="26" rx="4" fill="{colour.get(t, "#000")}" '
                       f'fill-opacity="0.35" stroke="{colour.get(t, "#000")}" class="truth"><title>{escape("truth: " + t)}</title></rect>')

    starts = set()
    seen_paths = set()
    for n in nodes:
        if n.get("path") not in seen_paths:
            seen_paths.add(n.get("path"))
            starts.add(n["node_id"])
    for n in nodes:
        x, y = pos[n["node_id"]]
        c = colour.get(n["label"], "#000")
        angle = "" if n.get("angle_deg") is None else " %+d" % n["angle_deg"]
        tip = escape(f'{n["node_id"]}: {n["label"]} {n["score"]:.2f} ({n["decision"]}{angle})'
                     + (f'; truth {truth[n["node_id"]]}' if n["node_id"] in truth else "")
                     + (f"; top: {_top_probs(n.get('probs') or {})}" if n["label"] == UNKNOWN else ""))
        if n["inherited"]:
            out.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="8" fill="white" stroke="{c}" stroke-width="4" class="inherited"><title>{tip}</title></circle>')
            out.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="11" fill="none" stroke="#333" stroke-dasharray="3,2"/>')
        else:
            out.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="9" fill="{c}" stroke="#111" stroke-width="2" class="recognized"><title>{tip}</title></circle>')
        t = truth.get(n["node_id"])
        if t is not None and t != n["label"]:
            out.append(f'<path d="M {x - 5:.1f} {y - 5:.1f} L {x + 5:.1f} {y + 5:.1f} M {x - 5:.1f} {y + 5:.1f} L {x + 5:.1f} {y - 5:.1f}" '
                       f'stroke="{WRONG}" stroke-width="2.5" class="wrong"/>')
        if n["node_id"] in starts:
            out.append(f'<text x="{x:.1f}" y="{y + 24:.1f}" text-anchor="middle" font-size="10" fill="#333">start</text>')

    # labels on the picture: at the first node of each run of one label along a path, each put
    # where it overlaps no other label and no node (else where it overlaps least)
    obstacles, placed = _Boxes(), _Boxes()
    for x, y in pos.values():
        obstacles.add((x - 12, y - 12, x + 12, y + 12))
    for k in starts:
        obstacles.add((pos[k][0] - 14, pos[k][1] + 14, pos[k][0] + 14, pos[k][1] + 26))
    area = (x_off, title_h, x_off + map_w, title_h + map_h)
    prev: dict[object, str] = {}
    for n in nodes:
        key = n.get("path")
        if prev.get(key) != n["label"]:
            x, y = pos[n["node_id"]]
            w, h = _text_w(n["label"], 12), 13.0
            best = None
            for dx, dy, anchor in ((13, -9, "start"), (13, 17, "start"), (-13, -9, "end"), (-13, 17, "end"),
                                   (0, -16, "middle"), (0, 28, "middle"), (15, 4, "start"), (-15, 4, "end")):
                x0 = x + dx - (w if anchor == "end" else w / 2 if anchor == "middle" else 0)
                box = (x0, y + dy - h + 2, x0 + w, y + dy + 2)
                cost = placed.overlap(box) * 3
                if best is not None and cost >= best[0]:  # the rest only adds: this one cannot win
                    continue
                cost = cost + obstacles.overlap(box)
                cost += 1e4 * (box[0] < area[0] or box[2] > area[2] or box[1] < area[1] or box[3] > area[3])
                if best is None or cost < best[0]:
                    best = (cost, dx, dy, anchor, box)
                if cost == 0:
                    break
            _, dx, dy, anchor, box = best
            placed.add(box)
            out.append(f'<text x="{x + dx:.1f}" y="{y + dy:.1f}" text-anchor="{anchor}" font-size="12" font-weight="bold" '
                       f'fill="{colour.get(n["label"], "#000")}" stroke="white" stroke-width="3" paint-order="stroke" '
                       f'class="label">{escape(n["label"])}</text>')
        prev[key] = n["label"]

    WORK["examined"] += obstacles.examined + placed.examined

    # scale bar
    if px_per_m:
        metres = _nice_metres(min(map_w * 0.3, 160.0) / px_per_m)
        bar = metres * px_per_m
        bx, by = x_off + map_w - bar - 10, title_h + map_h - 10
        out.append(f'<path d="M {bx:.1f} {by - 4:.1f} V {by:.1f} H {bx + bar:.1f} V {by - 4:.1f}" stroke="#333" fill="none" stroke-width="1.5"/>')
        out.append(f'<text x="{bx + bar / 2:.1f}" y="{by - 6:.1f}" text-anchor="middle" font-size="10">{metres:g} m</text>')

    # legend
    y0 = title_h + map_h + 16
    for i, lab in enumerate(labels):
        r, c = divmod(i, 4)
        x, y = 14 + c * ((W - 20) / 4), y0 + r * 22
        out.append(f'<circle cx="{x + 6:.1f}" cy="{y + 6:.1f}" r="6" fill="{colour[lab]}"/><text x="{x + 16:.1f}" y="{y + 10:.1f}">{escape(lab)}</text>')
    y = y0 + 22 * legend_rows
    out.append(f'<circle cx="20" cy="{y + 6}" r="6" fill="#777" stroke="#111" stroke-width="2"/>'
               f'<text x="32" y="{y + 10}">recognised (classifier ran)</text>'
               f'<circle cx="216" cy="{y + 6}" r="5" fill="white" stroke="#777" stroke-width="3"/>'
               f'<circle cx="216" cy="{y + 6}" r="7.5" fill="none" stroke="#333" stroke-dasharray="3,2"/>'
               f'<text x="230" y="{y + 10}">inherited (no classifier run)</text>')
    y += 22
    out.append(f'<line x1="14" y1="{y + 6}" x2="34" y2="{y + 6}" stroke="#888" stroke-width="1.6" marker-end="url(#arrow)"/>'
               f'<text x="40" y="{y + 10}">path, in the order the nodes came</text>')
    if truth:
        y += 22
        out.append(f'<rect x="14" y="{y}" width="12" height="12" rx="2" fill="#777" fill-opacity="0.35" stroke="#777"/>'
                   f'<text x="32" y="{y + 10}">square: ground-truth label</text>'
                   f'<path d="M 211 {y + 1} L 221 {y + 11} M 211 {y + 11} L 221 {y + 1}" stroke="{WRONG}" stroke-width="2.5"/>'
                   f'<text x="230" y="{y + 10}">labelled wrong</text>')
    if pending is not None:
        y += 20
        out.append(f'<text x="14" y="{y + 10}" fill="#666">{escape("pending: " + str(pending["node_id"]) + " awaits a %+d deg view" % pending["angle_deg"])}</text>')
    out.append("</svg>")
    return "\n".join(out)
