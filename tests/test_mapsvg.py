"""The map picture (service/mapsvg.py): fitted to the poses, labels written on it, a legend, the
path as arrows, an optional ground-truth layer; valid XML either way."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

from scenepolicy.service.mapsvg import render

LABELS = ["bathroom", "bedroom", "dining_room", "kitchen", "living_room"]
NS = "{http://www.w3.org/2000/svg}"


def _map(poses: bool = True, n: int = 6) -> dict:
    nodes, edges = [], []
    for i in range(n):
        lab = "kitchen" if i < 3 else "living_room"
        nodes.append({"node_id": f"n{i}", "index": i, "path": 0, "label": lab, "score": 0.8, "probs": {},
                      "decision": "inherit" if i % 2 else "recognize", "angle_deg": None if i % 2 else 0,
                      "inherited": bool(i % 2), "recognized": not i % 2, "view": "initial",
                      "pose": {"x": 10.0 + 0.5 * i, "y": -3.0 + 0.25 * i, "yaw": 0.0} if poses else None,
                      "seen_at": 0.0, "labelled_at": 0.0})
        if i:
            edges.append({"source": f"n{i - 1}", "target": f"n{i}", "path": 0})
    return {"robot_id": "r1", "labels": LABELS, "nodes": nodes, "edges": edges, "pending": None, "dropped_nodes": 0}


def _root(svg: str) -> ET.Element:
    return ET.fromstring(svg)


def test_fitted_to_the_poses_with_labels_legend_and_path():
    svg = render(_map())
    root = _root(svg)
    w, h = float(root.get("width")), float(root.get("height"))
    vb = [float(v) for v in root.get("viewBox").split()]
    assert vb[2:] == [w, h]
    circles = [c for c in root.iter(f"{NS}circle") if c.get("class") in ("recognized", "inherited")]
    xs = [float(c.get("cx")) for c in circles]
    ys = [float(c.get("cy")) for c in circles]
    # the nodes fill the map: their spread spans most of the picture's width (a 2.5 m x 1.25 m walk)
    assert (max(xs) - min(xs)) / w > 0.6
    # y up in the world: the last node (largest y) is drawn highest
    assert ys[-1] < ys[0]
    texts = ["".join(t.itertext()) for t in root.iter(f"{NS}text")]
    on_map = [t for t in root.iter(f"{NS}text") if t.get("class") == "label"]
    assert [t.text for t in on_map] == ["kitchen", "living_room"]  # one per run of a label along the path
    for lab in LABELS:  # the legend names every label colour
        assert lab in texts
    assert any("recognised" in t for t in texts) and any("inherited" in t for t in texts)
    assert any(re.fullmatch(r"[\d.]+ m", t) for t in texts)  # a scale bar
    assert len([e for e in root.iter(f"{NS}line") if e.get("class") == "edge"]) == 5
    assert 'marker-end="url(#arrow)"' in svg and "start" in texts


def test_ground_truth_layer():
    m = _map()
    truth = {f"n{i}": "kitchen" for i in range(6)}  # n3..n5 were labelled living_room: wrong
    root = _root(render(m, truth))
    assert len([r for r in root.iter(f"{NS}rect") if r.get("class") == "truth"]) == 6
    assert len([p for p in root.iter(f"{NS}path") if p.get("class") == "wrong"]) == 3
    texts = ["".join(t.itertext()) for t in root.iter(f"{NS}text")]
    assert any("3/6 right against the ground truth" in t for t in texts)
    assert any("ground-truth label" in t for t in texts)
    # the nodes may carry their truth themselves
    for n in m["nodes"]:
        n["truth"] = "living_room"
    assert len([p for p in _root(render(m)).iter(f"{NS}path") if p.get("class") == "wrong"]) == 3
    assert "truth" not in render(_map())  # no truth given: no layer


def test_without_poses_rows_and_a_note():
    root = _root(render(_map(poses=False, n=30)))
    texts = ["".join(t.itertext()) for t in root.iter(f"{NS}text")]
    assert any("no poses sent" in t for t in texts)
    assert not any(re.fullmatch(r"[\d.]+ m", t) for t in texts)
    assert float(root.get("width")) < 1200


def test_labels_stay_inside_and_escape():
    m = _map()
    m["robot_id"] = "<r&1>"
    m["nodes"][0]["label"] = "kitchen"
    svg = render(m)
    root = _root(svg)  # parses: text is escaped
    w = float(root.get("width"))
    for t in root.iter(f"{NS}text"):
        if t.get("class") == "label":
            x = float(t.get("x"))
            assert 0 <= x <= w


def _walk_map(n: int) -> dict:
    """A robot's walk through a building: rows 0.7 m apart, nodes 0.7 m apart along them, labels in runs."""
    m = _map(n=0)
    per_row = 60
    for i in range(n):
        r, c = divmod(i, per_row)
        c = c if r % 2 == 0 else per_row - 1 - c
        lab = LABELS[(i // 7) % len(LABELS)]
        m["nodes"].append({"node_id": f"n{i}", "index": i, "path": 0, "label": lab, "score": 0.8, "probs": {},
                           "decision": "recognize", "angle_deg": 0, "inherited": False, "recognized": True,
                           "view": "initial", "pose": {"x": 0.7 * c, "y": 0.7 * r, "yaw": 0.0}, "seen_at": 0.0,
                           "labelled_at": 0.0})
        if i:
            m["edges"].append({"source": f"n{i - 1}", "target": f"n{i}", "path": 0})
    return m


def test_label_placement_work_grows_linearly_with_the_map():
    """Each label's placement looks at the boxes near it, not at every node: four times the nodes,
    about four times the boxes looked at (all of them each time would be sixteen)."""
    from scenepolicy.service import mapsvg

    def examined(n: int) -> int:
        before = mapsvg.WORK["examined"]
        svg = render(_walk_map(n))
        assert svg.count('class="recognized"') == n
        return mapsvg.WORK["examined"] - before

    small, large = examined(500), examined(2000)
    assert large < 5 * small, (small, large)


def test_map_svg_is_rendered_once_per_map_version(shared_bundle):
    from fastapi.testclient import TestClient

    from scenepolicy.clients.sample_images import candidates
    from scenepolicy.service.app import create_app
    from scenepolicy.service.settings import Settings

    image = candidates()[7]
    with TestClient(create_app(Settings(bundle=shared_bundle))) as c:
        def node(i):
            r = c.post("/v1/robots/svg-robot/nodes", params={"node_id": f"s{i}", "abandon_pending": "true"},
                       content=image, headers={"content-type": "image/png"})
            assert r.status_code == 200, r.text

        node(0)
        first = c.get("/v1/robots/svg-robot/map.svg")
        again = c.get("/v1/robots/svg-robot/map.svg")
        assert first.status_code == again.status_code == 200 and first.content == again.content
        renders = c.app.state.svg_renders
        assert renders.renders == 1
        node(1)
        after = c.get("/v1/robots/svg-robot/map.svg")
        assert renders.renders == 2 and after.content != first.content
        assert c.get("/v1/robots/nobody/map.svg").status_code == 404
