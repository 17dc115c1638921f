"""The HTTP service through FastAPI's TestClient (in-memory store): every protocol branch, bad
inputs leave the session unchanged, idempotency, auth, TTL, session cap, images, OpenAPI."""

from __future__ import annotations

import io
import json
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image

from scenepolicy.clients.sample_images import candidates, encode, png_header_claiming
from scenepolicy.labelling import next_belief, uniform
from scenepolicy.service.app import create_app
from scenepolicy.service.schemas import ERRORS
from scenepolicy.service.settings import Settings

IMAGES = candidates()


def find_walk(core, want: str, images: list[bytes], robot: str = "scratch-search"):
    """(first image, its view, second image) whose *second* node gets decision ``want``, found by
    running the real service core on a scratch robot (deleted after each try)."""
    view = images[-1]
    for a in images:
        for b in images:
            try:
                ans, _ = core.node(robot, a, node_id="a")
                if ans["status"] == "awaiting_view":
                    core.view(robot, "a", view)
                ans2, _ = core.node(robot, b, node_id="b")
                if ans2["decision"] == want:
                    return a, view, b
            finally:
                core.delete(robot)
    raise AssertionError(f"no pair of candidate images gives a second-node decision {want!r}")


def make_client(bundle, **kw) -> TestClient:
    return TestClient(create_app(Settings(bundle=bundle, **kw)))


@pytest.fixture(scope="module")
def client(shared_bundle):
    with make_client(shared_bundle, max_body_bytes=256 * 1024) as c:
        yield c


@pytest.fixture(scope="module")
def walks(client):
    core = client.app.state.core
    return {w: find_walk(core, w, IMAGES) for w in ("inherit", "rotate")}


def post(c, robot, img, **fields):
    data = {"robot_id": robot, **{k: str(v).lower() if isinstance(v, bool) else str(v) for k, v in fields.items()}}
    return c.post("/v1/node", files={"image": ("x.bin", img, "application/octet-stream")}, data=data)


def view(c, robot, node_id, img):
    return c.post(f"/v1/node/{node_id}/view", params={"robot_id": robot}, content=img, headers={"content-type": "image/png"})


def blob(c, robot):
    return c.app.state.core.store.peek(robot)


def start_walk(c, robot, walk):
    a, v, b = walk
    r = post(c, robot, a, node_id="a")
    assert r.status_code == 200, r.json()
    first = r.json()
    if first["status"] == "awaiting_view":
        assert view(c, robot, "a", v).status_code == 200
    return first, b


def test_first_node_never_inherits(two_input_bundle):
    """A two-input bundle whose unmasked argmax is inherit for some first node: the service masks it."""
    with make_client(two_input_bundle) as c:
        rt = c.app.state.core.runtime
        from scenepolicy.service.images import decode
        hits = 0
        for i, img in enumerate(IMAGES):
            x = rt.normalise(rt.crop(decode(img)))
            q = rt.q_values(x, x, uniform(len(rt.labels)))
            r = post(c, f"first-{i}", img)
            assert r.status_code == 200
            j = r.json()
            assert j["first_node"] is True and j["decision"] != "inherit"
            if int(np.argmax(q)) == 5:
                hits += 1
                expected = int(np.argmax(np.where(np.arange(6) == 5, -np.inf, q)))
                assert j["action"] == ("rotate_-60", "rotate_-30", "rotate_0", "rotate_+30", "rotate_+60")[expected]
        assert hits > 0, "no candidate where the mask matters"


def test_inherit_branch(client, walks):
    first, b = start_walk(client, "inh", walks["inherit"])
    r = post(client, "inh", b, node_id="b", pose="1,2,90")
    j = r.json()
    assert r.status_code == 200 and j["decision"] == "inherit" and j["status"] == "done"
    assert j["recognized"] is False and j["classifier_runs"] == 0 and j["angle_deg"] is None
    m = client.get("/v1/robots/inh/map").json()
    prev = m["nodes"][0]
    rule = client.app.state.core.runtime.rule
    belief = next_belief(rule, np.array(list(prev["probs"].values())), None)
    assert j["probs"] == pytest.approx(dict(zip(prev["probs"], belief)))
    assert j["label"] == max(j["probs"], key=j["probs"].get) and j["score"] == pytest.approx(belief.max())
    node = m["nodes"][1]
    assert node["inherited"] and node["view"] == "none" and node["pose"] == {"x": 1.0, "y": 2.0, "yaw": 90.0}
    assert m["edges"] == [{"source": "a", "target": "b", "path": 0}]
    for k in ("robot_id", "node_id", "timings_ms", "bundle"):
        assert k in j
    assert set(j["timings_ms"]) == {"queued", "decode", "gate", "classifier", "policy", "store", "total"}
    t = j["timings_ms"]
    assert t["store"] > 0 and t["gate"] == 0.0 and t["total"] >= sum(v for k, v in t.items() if k != "total")


def test_rotate_view_pending_abandon_and_idempotency(client, walks):
    robot = "rot"
    first, b = start_walk(client, robot, walks["rotate"])
    r = post(client, robot, b, node_id="b")
    j = r.json()
    assert j["decision"] == "rotate" and j["status"] == "awaiting_view" and j["angle_deg"] in (-60, -30, 30, 60)
    assert j["label"] is None
    before = blob(client, robot)
    # idempotent retry of the rotate answer
    r2 = post(client, robot, b, node_id="b")
    assert r2.json() == j and r2.headers["Idempotent-Replay"] == "true" and blob(client, robot) == before
    # same node id, other bytes
    assert post(client, robot, IMAGES[3], node_id="b").json()["error"] == "node_exists"
    # a new node while a view is pending
    r3 = post(client, robot, IMAGES[5], node_id="c")
    assert r3.status_code == 409 and r3.json()["error"] == "view_pending"
    assert r3.json()["detail"]["pending"]["node_id"] == "b" and blob(client, robot) == before
    # the map shows the pending node
    assert client.get(f"/v1/robots/{robot}/map").json()["pending"]["node_id"] == "b"
    # the view labels it
    v = view(client, robot, "b", IMAGES[7])
    vj = v.json()
    assert v.status_code == 200 and vj["status"] == "done" and vj["recognized"] and vj["classifier_runs"] == 1
    assert vj["angle_deg"] == j["angle_deg"] and vj["label"] in client.get("/v1/labels").json()["labels"]
    after_view = blob(client, robot)
    v2 = view(client, robot, "b", IMAGES[7])
    assert v2.json() == vj and v2.headers["Idempotent-Replay"] == "true" and blob(client, robot) == after_view
    assert view(client, robot, "b", IMAGES[8]).json()["error"] == "node_already_labelled"
    m = client.get(f"/v1/robots/{robot}/map").json()
    assert [n["node_id"] for n in m["nodes"]] == ["a", "b"] and m["nodes"][1]["view"] == "rotated"
    assert m["pending"] is None
    # abandon_pending: a second robot walks the same way, then abandons its pending node
    start_walk(client, "rot2", walks["rotate"])
    assert post(client, "rot2", b, node_id="b").json()["status"] == "awaiting_view"
    r4 = post(client, "rot2", IMAGES[9], node_id="d", abandon_pending=True)
    assert r4.status_code == 200 and r4.json()["abandoned"]["node_id"] == "b"
    m2 = client.get("/v1/robots/rot2/map").json()
    nodes = {n["node_id"]: n for n in m2["nodes"]}
    assert nodes["b"]["view"] == "initial_abandoned" and nodes["b"]["recognized"]
    assert {"source": "a", "target": "b", "path": 0} in m2["edges"]
    if m2["pending"] is None:
        assert {"source": "b", "target": "d", "path": 0} in m2["edges"]


def test_new_path_never_inherits_and_has_no_edge(client, walks):
    first, b = start_walk(client, "np", walks["inherit"])
    r = post(client, "np", b, node_id="b", new_path=True)
    j = r.json()
    assert j["first_node"] and j["decision"] != "inherit" and j["path"] == 1
    if j["status"] == "awaiting_view":
        view(client, "np", "b", IMAGES[1])
    m = client.get("/v1/robots/np/map").json()
    assert m["edges"] == [] and [n["path"] for n in m["nodes"]] == [0, 1]


def test_raw_body_with_query_params(client):
    r = client.post("/v1/node", params={"robot_id": "raw", "node_id": "n1"}, content=IMAGES[2], headers={"content-type": "image/png"})
    assert r.status_code == 200 and r.json()["node_id"] == "n1"
    jpeg = encode(np.full((30, 50, 3), 90, np.uint8), "JPEG")
    r = client.post("/v1/node", params={"robot_id": "raw2"}, content=jpeg, headers={"content-type": "image/jpeg"})
    assert r.status_code == 200 and r.json()["node_id"] == "n1"


BAD = [
    ("robot id pattern", dict(robot="bad id!"), 422, "invalid_robot_id"),
    ("robot id too long", dict(robot="r" * 65), 422, "invalid_robot_id"),
    ("node id pattern", dict(fields={"node_id": "a/b"}), 422, "invalid_node_id"),
    ("pose", dict(fields={"pose": "1,2"}), 422, "invalid_pose"),
    ("pose nan", dict(fields={"pose": "1,nan,3"}), 422, "invalid_pose"),
    ("flag", dict(fields={"new_path": "maybe"}), 422, "invalid_parameter"),
    ("not an image", dict(img=b"hello world, not a picture"), 415, "unsupported_image_type"),
    ("empty", dict(img=b""), 422, "missing_image"),
    ("truncated", dict(img="truncated"), 422, "image_corrupt"),
    ("too many pixels", dict(img="wide"), 413, "image_too_large"),
    ("bomb", dict(img=png_header_claiming(30000, 30000)), 413, "image_too_large"),
    ("body too large", dict(img="big"), 413, "body_too_large"),
    ("wrong content type", dict(raw="text/plain"), 415, "unsupported_media_type"),
    ("no image field", dict(no_image=True), 422, "missing_image"),
    ("unknown field", dict(fields={"colour": "red"}), 422, "invalid_parameter"),
]


def _bad_image(kind):
    if kind == "truncated":
        return encode((np.random.default_rng(1).random((64, 64, 3)) * 255).astype(np.uint8), "JPEG")[:600]
    if kind == "wide":
        return encode(np.zeros((2, 4097, 3), np.uint8))
    if kind == "big":
        return b"\xff\xd8\xff" + bytes(300 * 1024)
    return kind


@pytest.mark.parametrize("name,case,status,code", BAD, ids=[b[0] for b in BAD])
def test_bad_inputs_leave_session_unchanged(client, name, case, status, code):
    robot = "badin"
    if blob(client, robot)[0] is None:
        assert post(client, robot, IMAGES[0], node_id="a").status_code == 200
    before = blob(client, robot)
    img = _bad_image(case.get("img", IMAGES[4]))
    if "raw" in case:
        r = client.post("/v1/node", params={"robot_id": robot}, content=img, headers={"content-type": case["raw"]})
    elif case.get("no_image"):
        r = client.post("/v1/node", files={"robot_id": (None, robot), "node_id": (None, "zz")})  # multipart, no file
    else:
        r = post(client, case.get("robot", robot), img, **case.get("fields", {}))
    assert r.status_code == status, r.text
    body = r.json()
    assert body["error"] == code and "detail" in body
    assert blob(client, robot) == before


def test_view_errors(client):
    assert view(client, "nobody", "x", IMAGES[0]).json()["error"] == "unknown_robot"
    post(client, "verr", IMAGES[0], node_id="a")
    before = blob(client, "verr")
    r = view(client, "verr", "zzz", IMAGES[1])
    assert r.status_code == 404 and r.json()["error"] == "unknown_node"
    assert view(client, "verr", "bad/id", IMAGES[1]).status_code == 404  # not routed
    assert view(client, "verr", "a", b"junk").json()["error"] == "unsupported_image_type"
    assert blob(client, "verr") == before
    assert client.get("/v1/robots/nobody/map").json()["error"] == "unknown_robot"
    assert client.get("/v1/robots/bad!id/map").json()["error"] == "invalid_robot_id"
    assert client.delete("/v1/robots/nobody").status_code == 404


def test_delete_and_svg(client, walks):
    start_walk(client, "svg", walks["inherit"])
    post(client, "svg", walks["inherit"][2], node_id="b", pose="0,1,0")
    r = client.get("/v1/robots/svg/map.svg")
    assert r.status_code == 200 and r.headers["content-type"].startswith("image/svg+xml")
    assert r.text.startswith("<svg") and 'class="inherited"' in r.text and "<line" in r.text
    d = client.delete("/v1/robots/svg")
    assert d.json() == {"robot_id": "svg", "deleted": True, "nodes": 2}
    assert client.get("/v1/robots/svg/map").json()["error"] == "unknown_robot"


def test_auth(shared_bundle, tmp_path):
    keys = tmp_path / "keys.json"
    keys.write_text(json.dumps({"robot-one-key": ["r1", "lab-*"]}))
    with make_client(shared_bundle, api_keys=["admin-key-123"], keys_file=keys) as c:
        assert c.get("/healthz").status_code == 200
        r = post(c, "r1", IMAGES[0])
        assert r.status_code == 401 and r.json()["error"] == "unauthorized"
        r = c.post("/v1/node", data={"robot_id": "r1"}, files={"image": ("i", IMAGES[0])}, headers={"X-API-Key": "wrong"})
        assert r.status_code == 401
        h = {"Authorization": "Bearer robot-one-key"}
        assert c.post("/v1/node", data={"robot_id": "r1"}, files={"image": ("i", IMAGES[0])}, headers=h).status_code == 200
        assert c.post("/v1/node", data={"robot_id": "lab-7"}, files={"image": ("i", IMAGES[0])}, headers=h).status_code == 200
        r = c.post("/v1/node", data={"robot_id": "r2"}, files={"image": ("i", IMAGES[0])}, headers=h)
        assert r.status_code == 403 and r.json()["error"] == "forbidden"
        assert c.get("/v1/robots/r2/map", headers=h).status_code == 403
        assert c.get("/v1/robots/r1/map", headers=h).status_code == 200
        assert c.get("/v1/robots/r1/map").status_code == 401
        assert c.get("/v1/robots/r2/map", headers={"X-API-Key": "admin-key-123"}).json()["error"] == "unknown_robot"


def test_ttl_expiry_is_session_expired(shared_bundle):
    with make_client(shared_bundle, ttl_s=0.3) as c:
        assert post(c, "ttl", IMAGES[0], node_id="a").status_code == 200
        time.sleep(0.5)
        r = post(c, "ttl", IMAGES[1], node_id="b")
        assert r.status_code == 410 and r.json()["error"] == "session_expired"
        assert c.get("/v1/robots/ttl/map").json()["error"] == "session_expired"
        r = post(c, "ttl", IMAGES[1], node_id="b", new_path=True)
        assert r.status_code == 200 and r.json()["index"] == 1 and r.json()["first_node"]
        assert "scenepolicy_session_evictions_total 1.0" in c.get("/metrics").text


def test_max_sessions_503_retry_after(shared_bundle):
    with make_client(shared_bundle, max_sessions=2, retry_after_s=7) as c:
        assert post(c, "m1", IMAGES[0]).status_code == 200
        assert post(c, "m2", IMAGES[0]).status_code == 200
        r = post(c, "m3", IMAGES[0])
        assert r.status_code == 503 and r.json()["error"] == "session_limit" and r.headers["Retry-After"] == "7"
        assert c.get("/v1/robots/m3/map").json()["error"] == "unknown_robot"
        assert post(c, "m1", IMAGES[1], abandon_pending=True).status_code == 200
        c.delete("/v1/robots/m2")
        assert post(c, "m3", IMAGES[0]).status_code == 200


def test_metrics_and_readyz(client):
    post(client, "met", IMAGES[0])
    text = client.get("/metrics").text
    assert 'scenepolicy_requests_total{method="POST",route="/v1/node",status="200"}' in text
    assert "scenepolicy_decisions_total" in text and "scenepolicy_active_sessions" in text
    assert 'scenepolicy_stage_seconds_bucket{le="0.001",stage="policy"}' in text
    r = client.get("/readyz").json()
    assert r["ready"] and r["provider"] == "CPUExecutionProvider" and r["store_ok"]


def test_openapi_documents_every_error(client):
    spec = client.get("/openapi.json").json()
    text = json.dumps(spec)
    for code in ERRORS:
        if code in ("not_found", "method_not_allowed"):
            continue
        assert f'"{code}"' in text, code
    body = spec["paths"]["/v1/node"]["post"]["requestBody"]["content"]
    assert {"multipart/form-data"} == set(body)  # raw bodies: documented on /v1/robots/{robot_id}/nodes
    raw = spec["paths"]["/v1/robots/{robot_id}/nodes"]["post"]["requestBody"]["content"]
    assert {"image/jpeg", "image/png"} <= set(raw)
    assert "examples" in spec["components"]["schemas"]["NodeResponse"]


def test_image_modes_and_exif():
    from scenepolicy.service.images import decode
    grey = decode(encode(np.full((10, 20), 100, np.uint8)))
    assert grey.mode == "RGB" and grey.getpixel((0, 0)) == (100, 100, 100)
    rgba = np.zeros((10, 20, 4), np.uint8)
    rgba[..., 0] = 255
    assert decode(encode(rgba)).getpixel((0, 0)) == (255, 255, 255)  # transparent -> white
    buf = io.BytesIO()
    Image.new("CMYK", (20, 10), (0, 0, 0, 0)).save(buf, "JPEG")
    cm = decode(buf.getvalue())
    assert cm.mode == "RGB" and min(cm.getpixel((0, 0))) > 240
    img = Image.fromarray(np.zeros((10, 20, 3), np.uint8))
    exif = Image.Exif()
    exif[0x0112] = 6  # rotate 90 on display
    buf = io.BytesIO()
    img.save(buf, "JPEG", exif=exif.tobytes())
    assert decode(buf.getvalue()).size == (10, 20)
    i16 = Image.fromarray(np.full((4, 4), 65535, np.uint16))
    b16 = io.BytesIO()
    i16.save(b16, "PNG")
    assert decode(b16.getvalue()).getpixel((0, 0)) == (255, 255, 255)


def test_concurrent_requests_of_one_robot_are_serialised(client):
    from concurrent.futures import ThreadPoolExecutor

    def send(i):
        return post(client, "conc", IMAGES[i], node_id=f"c{i}", abandon_pending=True)

    with ThreadPoolExecutor(8) as ex:
        rs = list(ex.map(send, range(8)))
    assert all(r.status_code == 200 for r in rs), [r.json() for r in rs]
    assert sorted(r.json()["index"] for r in rs) == list(range(1, 9))
    m = client.get("/v1/robots/conc/map").json()
    ids = [n["node_id"] for n in m["nodes"]] + ([m["pending"]["node_id"]] if m["pending"] else [])
    assert sorted(ids) == sorted(f"c{i}" for i in range(8))


@pytest.fixture(scope="module")
def two_client(two_input_bundle):
    with make_client(two_input_bundle) as c:
        yield c


@pytest.mark.parametrize("want", ["inherit", "recognize", "rotate"])
def test_two_input_bundle_branches(two_client, want):
    """The paper's two-input policy (session caches the previous crop): every branch."""
    c = two_client
    walk = find_walk(c.app.state.core, want, IMAGES)
    robot = f"two-{want}"
    first, b = start_walk(c, robot, walk)
    r = post(c, robot, b, node_id="b")
    j = r.json()
    assert r.status_code == 200 and j["decision"] == want and j["first_node"] is False
    if want == "recognize":
        assert j["angle_deg"] == 0 and j["recognized"] and j["classifier_runs"] == 1 and j["status"] == "done"
    elif want == "inherit":
        assert not j["recognized"] and j["classifier_runs"] == 0 and j["angle_deg"] is None and j["status"] == "done"
    else:
        assert j["status"] == "awaiting_view"
        j = view(c, robot, "b", IMAGES[0]).json()
        assert j["status"] == "done" and j["recognized"]
    node = c.get(f"/v1/robots/{robot}/map").json()["nodes"][-1]
    assert node["view"] == {"inherit": "none", "recognize": "initial", "rotate": "rotated"}[want]
    assert node["label"] == j["label"] and node["probs"] == j["probs"]
