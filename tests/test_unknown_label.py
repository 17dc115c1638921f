"""An explicit `unknown`: below a robot's (or the server's) threshold a node is labelled `unknown`,
its probabilities still in the answer, the map JSON and map.svg; off by default; the SDK sends the
threshold and reads the flag, through real HTTP."""

from __future__ import annotations

import io

import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image

from scenepolicy.service.app import create_app
from scenepolicy.service.settings import Settings


def jpeg(seed: int, size: int = 40) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(np.random.default_rng(seed).integers(0, 255, (size, size, 3), dtype=np.uint8)).save(buf, "JPEG")
    return buf.getvalue()


def label(c, robot: str, node: str, seed: int, **fields) -> dict:
    """The node's final answer (its views sent when the policy turns)."""
    a = c.post("/v1/node", data={"robot_id": robot, "node_id": node, **fields}, files={"image": ("v.jpg", jpeg(seed), "image/jpeg")})
    assert a.status_code == 200, a.text
    a = a.json()
    k = 0
    while a["status"] == "awaiting_view":
        k += 1
        a = c.post(f"/v1/node/{node}/view", data={"robot_id": robot},
                   files={"image": ("v.jpg", jpeg(seed * 100 + k), "image/jpeg")}).json()
    return a


@pytest.fixture(scope="module")
def client(gated_bundle):
    with TestClient(create_app(Settings(bundle=gated_bundle))) as c:
        yield c


def test_off_by_default_then_a_robot_sets_and_clears_its_threshold(client):
    plain = label(client, "u1", "n1", 1)
    assert plain["label"] in plain["probs"] and not plain.get("unknown")
    strict = label(client, "u1", "n2", 2, unknown_below="0.999")
    assert strict["label"] == "unknown" and strict["unknown"] is True
    assert strict["score"] < 0.999 and abs(sum(strict["probs"].values()) - 1) < 1e-4
    sticky = label(client, "u1", "n3", 3)  # no field: the robot's setting holds
    assert sticky["label"] == "unknown"
    off = label(client, "u1", "n4", 4, unknown_below="0")
    assert off["label"] in off["probs"] and not off.get("unknown")
    m = client.get("/v1/robots/u1/map").json()
    by_id = {n["node_id"]: n for n in m["nodes"]}
    assert [by_id[f"n{i}"]["label"] == "unknown" for i in (1, 2, 3, 4)] == [False, True, True, False]
    assert by_id["n2"]["unknown"] is True and set(by_id["n2"]["probs"]) == set(m["labels"])
    assert "unknown" not in m["labels"]
    svg = client.get("/v1/robots/u1/map.svg").text
    assert ">unknown</text>" in svg and "#9e9e9e" in svg and "top: " in svg
    assert client.get("/v1/labels").json()["unknown_label"] == "unknown"


@pytest.mark.parametrize("bad", ["1.5", "-0.1", "nan", "high", "1e400"])
def test_a_bad_threshold_is_a_422_and_changes_nothing(client, bad):
    r = client.post("/v1/node", data={"robot_id": "u2", "node_id": "x", "unknown_below": bad},
                    files={"image": ("v.jpg", jpeg(5), "image/jpeg")})
    assert r.status_code == 422 and r.json()["error"] == "invalid_parameter" and "unknown_below" in r.json()["detail"]
    assert client.get("/v1/robots/u2/map").status_code == 404


def test_the_raw_body_route_takes_the_threshold_too(client):
    r = client.post("/v1/robots/u3/nodes", params={"node_id": "a", "unknown_below": "1"}, content=jpeg(6),
                    headers={"Content-Type": "image/jpeg"})
    assert r.status_code == 200
    a = r.json()
    while a["status"] == "awaiting_view":
        a = client.post(f"/v1/robots/u3/nodes/{a['node_id']}/view", content=jpeg(7), headers={"Content-Type": "image/jpeg"}).json()
    assert a["label"] == "unknown"


def test_server_default_and_the_sdk_over_real_http(serve, gated_bundle):
    from scenepolicy_client import Client

    s = serve(gated_bundle, args=("--unknown-below", "0.999"))
    with Client(s.url) as c:
        seeds = iter(range(10, 100))
        done = c.label_node("sdk-1", lambda: jpeg(next(seeds)), lambda angle: None)
        assert done.label == "unknown" and done.unknown and done.probs
        done = c.label_node("sdk-1", lambda: jpeg(next(seeds)), lambda angle: None, unknown_below=0.0)
        assert done.label != "unknown" and not done.unknown
        node_map = c.map("sdk-1")
        assert [n.unknown for n in node_map.nodes] == [True, False]
        with pytest.raises(ValueError, match="unknown_below must be from 0 to 1"):
            c.node("sdk-1", jpeg(1), unknown_below=2.0)
