"""The semantic map as an SVG picture: nodes coloured by label, recognised nodes filled with a
dark outline, inherited nodes drawn as a coloured ring with a dashed outline, the pending node
grey, edges between consecutive nodes of a path. Uses the poses when every node has one,
else lays the nodes out in rows in their order."""

from __future__ import annotations

import math
from xml.sax.saxutils import escape

PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")


def render(m: dict) -> str:
    labels = m["labels"]
    colour = {lab: PALETTE[i % len(PALETTE)] for i, lab in enumerate(labels)}
    nodes = list(m["nodes"])
    pending = m.get("pending")
    items = [(n["node_id"], n.get("pose")) for n in nodes]
    W, H, pad, legend_h = 640, 480, 30, 22 * ((len(labels) + 3) // 4) + 30
    pos: dict[str, tuple[float, float]] = {}
    if items and all(p is not None for _, p in items):
        xs = [p["x"] for _, p in items]
        ys = [p["y"] for _, p in items]
        span = max(max(xs) - min(xs), max(ys) - min(ys), 1e-6)
        s = min(W - 2 * pad, H - 2 * pad) / span
        for nid, p in items:  # y up in the world, down in SVG
            pos[nid] = (pad + (p["x"] - min(xs)) * s, pad + (max(ys) - p["y"]) * s)
    else:
        per_row = max(1, int(math.sqrt(max(1, len(items))) * 1.5))
        step = (W - 2 * pad) / max(1, per_row - 1) if per_row > 1 else 0
        for i, (nid, _) in enumerate(items):
            r, c = divmod(i, per_row)
            c = c if r % 2 == 0 else per_row - 1 - c  # serpentine
            pos[nid] = (pad + c * step, pad + r * 40)
        H = max(H, pad * 2 + 40 * ((len(items) - 1) // per_row + 1))
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H + legend_h}" viewBox="0 0 {W} {H + legend_h}" font-family="sans-serif" font-size="11">',
           f'<title>{escape("semantic map of " + m["robot_id"])}</title>',
           '<rect width="100%" height="100%" fill="white"/>']
    for e in m["edges"]:
        if e["source"] in pos and e["target"] in pos:
            (x1, y1), (x2, y2) = pos[e["source"]], pos[e["target"]]
            out.append(f'<line x1="{x1:.1f}" y1="{y1:.1f}" x2="{x2:.1f}" y2="{y2:.1f}" stroke="#999" stroke-width="2"/>')
    for n in nodes:
        x, y = pos[n["node_id"]]
        c = colour.get(n["label"], "#000")
        tip = escape(f'{n["node_id"]}: {n["label"]} {n["score"]:.2f} ({n["decision"]}{"" if n["angle_deg"] is None else " %+d" % n["angle_deg"]})')
        if n["inherited"]:
            out.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="8" fill="white" stroke="{c}" stroke-width="4" class="inherited"><title>{tip}</title></circle>')
            out.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="11" fill="none" stroke="#333" stroke-dasharray="3,2"/>')
        else:
            out.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="10" fill="{c}" stroke="#111" stroke-width="2" class="recognized"><title>{tip}</title></circle>')
    if pending is not None:
        out.append(f'<text x="{pad}" y="{H - 8}" fill="#666">{escape("pending: " + pending["node_id"] + " awaits a %+d deg view" % pending["angle_deg"])}</text>')
    y0 = H + 10
    for i, lab in enumerate(labels):
        r, c = divmod(i, 4)
        x, y = pad + c * 150, y0 + r * 22
        out.append(f'<circle cx="{x}" cy="{y + 6}" r="6" fill="{colour[lab]}"/><text x="{x + 12}" y="{y + 10}">{escape(lab)}</text>')
    yl = y0 + 22 * ((len(labels) + 3) // 4)
    out.append(f'<text x="{pad}" y="{yl + 4}">filled: recognised (classifier ran); ring, dashed: inherited</text>')
    out.append("</svg>")
    return "\n".join(out)
