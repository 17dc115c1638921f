"""Reliability: bounded work per request whatever the image, a generated bad-input corpus (each
input its documented status, the session unchanged, time and peak memory bounded, measured in
this process), ids that HTTP clients would rewrite refused, lost sessions reported (never a
silent restart), per-key session caps, short renewed Redis lock leases, a map stored incrementally
(bytes written per node constant as the map grows), no stack traces or paths in error bodies."""

from __future__ import annotations

import json
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import redis as redis_lib
from fastapi.testclient import TestClient
from PIL import Image

from reliability_support import corpus
from scenepolicy.clients.sample_images import candidates, png_bytes
from scenepolicy.preprocess import resize_crop
from scenepolicy.service.app import create_app
from scenepolicy.service.schemas import ERRORS
from scenepolicy.service.settings import Settings

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from peak_memory import measure_serial  # noqa: E402

IMAGES = candidates(n_noise=6)
LEAK_MARKERS = ("Traceback", "File \"", ".py", "/work/", "site-packages", "\\n  ")


def app_client(bundle, **kw) -> TestClient:
    return TestClient(create_app(Settings(bundle=bundle, **kw)))


def post(c, robot, img, ctype="image/png", **params):
    return c.post("/v1/node", params={"robot_id": robot, **params}, content=img, headers={"content-type": ctype})


def form(c, robot, img, **fields):
    data = {"robot_id": robot, **{k: str(v).lower() if isinstance(v, bool) else str(v) for k, v in fields.items()}}
    return c.post("/v1/node", data=data, files={"image": ("i.png", img, "image/png")})


def state_of(c, robot):
    return c.app.state.core.store.peek(robot)


def assert_clean_error(r, status, code):
    assert r.status_code == status, (r.status_code, r.text[:300])
    body = r.json()
    assert body["error"] == code and ERRORS[code][0] == status
    text = json.dumps(body)
    assert not any(m in text for m in LEAK_MARKERS), text


# ---- images: bounded work ------------------------------------------------------------------------
def test_extreme_aspect_ratio_resize_is_bounded_and_normal_images_keep_the_exact_arithmetic():
    wide = Image.new("RGB", (4096, 1), (200, 10, 10))
    out, took, peak = measure_serial(resize_crop, wide, 224, 224)
    assert out.size == (224, 224) and np.asarray(out)[0, 0].tolist() == [200, 10, 10]
    assert took < 0.5 and peak < 64, (took, peak)  # was 3.3 s and 1.25 GB: a 917,504x224 intermediate
    tall = Image.new("RGB", (3, 4096), (1, 2, 3))
    out, took, peak = measure_serial(resize_crop, tall, 224, 224)
    assert out.size == (224, 224) and took < 0.5 and peak < 64, (took, peak)
    rng = np.random.default_rng(1)
    for w, h in ((640, 480), (480, 640), (1280, 720), (100, 300)):  # at most 4x the output: resize then crop, as trained
        img = Image.fromarray((rng.random((h, w, 3)) * 255).astype(np.uint8))
        s = max(224 / w, 224 / h)
        nw, nh = max(224, round(w * s)), max(224, round(h * s))
        ref = img.resize((nw, nh), Image.BILINEAR)
        left, top = (nw - 224) // 2, (nh - 224) // 2
        assert np.array_equal(np.asarray(resize_crop(img, 224, 224)), np.asarray(ref.crop((left, top, left + 224, top + 224))))
    # the box path stays within 1 of the exact arithmetic
    img = Image.fromarray((rng.random((60, 900, 3)) * 255).astype(np.uint8))
    s = 224 / 60
    ref = img.resize((round(900 * s), 224), Image.BILINEAR)
    left = (round(900 * s) - 224) // 2
    diff = np.abs(np.asarray(resize_crop(img, 224, 224), np.int16) - np.asarray(ref.crop((left, 0, left + 224, 224)), np.int16))
    assert diff.max() <= 1


def test_sixteen_bit_decode_memory_is_bounded():
    from scenepolicy.service.images import decode

    data = png_bytes(Image.fromarray(np.full((4096, 4096), 40000, np.uint16)))
    assert len(data) < 200_000
    img, took, peak = measure_serial(decode, data)
    assert img.size == (4096, 4096) and img.getpixel((5, 5)) == (155, 155, 155)
    assert peak < 200, peak  # the decoded image (32 MB), grey (16 MB), RGB (48 MB); was ~310 MB with int64


def test_sixteen_large_sixteen_bit_images_at_once_stay_bounded(shared_bundle):
    data = png_bytes(Image.fromarray(np.full((4096, 4096), 40000, np.uint16)))
    with app_client(shared_bundle) as c:
        def sixteen():
            with ThreadPoolExecutor(16) as ex:
                return list(ex.map(lambda i: post(c, f"deep-{i}", data).status_code, range(16)))
        codes, took, peak = measure_serial(sixteen)
    assert codes == [200] * 16
    assert peak < 700, peak  # was 5.1 GB (int64 conversion, no decode cap); ~1.2 GB with freed blocks kept in arenas


def test_decodes_run_at_most_max_concurrent_decode_at_once(shared_bundle, monkeypatch):
    import scenepolicy.service.frames as frames_mod

    real, lock, now, most = frames_mod.decode, threading.Lock(), [0], [0]

    def counting(*a, **k):
        with lock:
            now[0] += 1
            most[0] = max(most[0], now[0])
        try:
            time.sleep(0.05)
            return real(*a, **k)
        finally:
            with lock:
                now[0] -= 1

    monkeypatch.setattr(frames_mod, "decode", counting)
    with app_client(shared_bundle, max_concurrent_decode=2) as c:
        with ThreadPoolExecutor(8) as ex:
            rs = list(ex.map(lambda i: post(c, f"dec-{i}", IMAGES[i % len(IMAGES)]), range(8)))
    assert all(r.status_code == 200 for r in rs) and most[0] == 2, most


# ---- the bad-input corpus ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def client(shared_bundle):
    with app_client(shared_bundle) as c:
        yield c


def test_bad_input_corpus_documented_status_session_unchanged_bounded(client):
    robot = "victim"
    first = post(client, robot, IMAGES[0], node_id="v1")
    assert first.status_code == 200
    if first.json()["status"] == "awaiting_view":
        assert client.post(f"/v1/node/v1/view", params={"robot_id": robot}, content=IMAGES[1],
                           headers={"content-type": "image/png"}).status_code == 200
    before = state_of(client, robot)
    for case in corpus():
        for form_kind in ("raw", "multipart"):
            if form_kind == "multipart" and case.content_type in ("text/plain", "application/json", ""):
                continue  # the part's own type is not read: these are only bad as a raw body
            target = robot if case.code else f"ok-{case.name}-{form_kind}"
            if form_kind == "raw":
                send = lambda: post(client, target, case.body, case.content_type, node_id="x1")  # noqa: E731
            else:
                send = lambda: form(client, target, case.body, node_id="x1")  # noqa: E731
            r, took, peak = measure_serial(send)
            assert took < 5.0 and peak < 400, (case.name, form_kind, took, peak)
            if case.code:
                assert_clean_error(r, case.status, case.code)
                assert state_of(client, robot) == before, case.name
            else:
                assert r.status_code == 200, (case.name, form_kind, r.text[:300])
                assert r.json()["index"] == 1 and r.json()["new_session"] is True
    assert state_of(client, robot) == before


def test_ids_that_clients_rewrite_are_refused(client):
    for bad in (".", "..", ".hidden", "a/b", "x" * 65, "r1\n"):
        assert_clean_error(form(client, bad, IMAGES[0]), 422, "invalid_robot_id")
        assert_clean_error(form(client, "ids-ok", IMAGES[0], node_id=bad), 422, "invalid_node_id")
    assert client.post("/v1/node/.x/view", params={"robot_id": "ids-ok"}, content=IMAGES[0],
                       headers={"content-type": "image/png"}).json()["error"] == "invalid_node_id"
    assert client.get("/v1/robots/.x/map").json()["error"] == "invalid_robot_id"
    assert state_of(client, "ids-ok") == (None, False)
    assert form(client, "a.b-c_9", IMAGES[0], node_id="n.1").status_code == 200  # dots inside are fine


def test_retries_must_repeat_pose_and_new_path(client):
    r1 = form(client, "rep", IMAGES[2], node_id="p1", pose="1,2,3")
    assert r1.status_code == 200
    again = form(client, "rep", IMAGES[2], node_id="p1", pose="1,2,3")
    assert again.json() == r1.json() and again.headers["Idempotent-Replay"] == "true"
    assert_clean_error(form(client, "rep", IMAGES[2], node_id="p1", pose="1,2,4"), 409, "node_exists")
    assert_clean_error(form(client, "rep", IMAGES[2], node_id="p1", pose="1,2,3", new_path=True), 409, "node_exists")


def test_retry_of_an_initial_image_after_its_view_gives_the_final_answer(client):
    core = client.app.state.core
    for i, img in enumerate(IMAGES):
        robot = f"after-view-{i}"
        r = form(client, robot, img, node_id="a")
        if r.json()["status"] != "awaiting_view":
            continue
        v = client.post("/v1/node/a/view", params={"robot_id": robot}, content=IMAGES[-1], headers={"content-type": "image/png"})
        assert v.status_code == 200 and v.json()["status"] == "done"
        before = core.store.peek(robot)
        again = form(client, robot, img, node_id="a")
        assert again.status_code == 200 and again.headers["Idempotent-Replay"] == "true"
        assert again.json() == v.json() and again.json()["status"] == "done"
        assert core.store.peek(robot) == before
        return
    pytest.fail("no candidate image gets a rotation as a first node")


# ---- lost sessions -------------------------------------------------------------------------------
def test_memory_store_restart_is_reported_as_session_lost(shared_bundle):
    with app_client(shared_bundle) as c:
        a = form(c, "lost-1", IMAGES[0], node_id="n1", abandon_pending=True).json()
        sid = a["session_id"]
        assert a["new_session"] is True and sid
        b = form(c, "lost-1", IMAGES[1], node_id="n2", session_id=sid, abandon_pending=True).json()
        assert b["session_id"] == sid and b["new_session"] is False and b["index"] == 2
    with app_client(shared_bundle) as c:  # a restarted process: its memory store is empty
        assert_clean_error(form(c, "lost-1", IMAGES[2], node_id="n3", session_id=sid), 410, "session_lost")
        assert_clean_error(c.post("/v1/node/n2/view", params={"robot_id": "lost-1", "session_id": sid},
                                  content=IMAGES[2], headers={"content-type": "image/png"}), 410, "session_lost")
        assert state_of(c, "lost-1") == (None, False)
        r = form(c, "lost-1", IMAGES[2], node_id="n3", session_id=sid, new_path=True).json()
        assert r["index"] == 1 and r["first_node"] is True and r["new_session"] is True and r["session_id"] != sid
        plain = form(c, "lost-2", IMAGES[0]).json()  # no session id sent: a new session, and it says so
        assert plain["new_session"] is True


def test_redis_data_loss_is_reported(redis_server, shared_bundle):
    s = dict(store=redis_server.url, store_prefix="lost:")
    with app_client(shared_bundle, **s) as c:
        a = form(c, "rl", IMAGES[0], node_id="n1", abandon_pending=True).json()
        redis_lib.Redis.from_url(redis_server.url).flushall()  # what a restart without persistence leaves
        assert_clean_error(form(c, "rl", IMAGES[1], node_id="n2", session_id=a["session_id"]), 410, "session_lost")
        assert "scenepolicy_store_data_lost_total 1.0" in c.get("/metrics").text
        r = form(c, "rl", IMAGES[1], node_id="n2", session_id=a["session_id"], new_path=True).json()
        assert r["new_session"] is True and r["index"] == 1


def test_sdk_reports_a_lost_session_and_goes_on_with_a_new_path(shared_bundle):
    import scenepolicy_client as sc

    with app_client(shared_bundle) as tc:
        sdk = sc.Client("http://testserver", transport=tc._transport, retry=0)
        sdk.node("sdk-lost", IMAGES[0], node_id="n1", abandon_pending=True)
        sid = sdk._core.sessions["sdk-lost"]
    with app_client(shared_bundle) as tc2:
        sdk2 = sc.Client("http://testserver", transport=tc2._transport, retry=0)
        sdk2._core.sessions.update(sdk._core.sessions)  # the same robot process, the server restarted
        with pytest.raises(sc.SessionLost) as e:
            sdk2.node("sdk-lost", IMAGES[1], node_id="n2")
        assert e.value.status == 410
        fresh = sdk2.node("sdk-lost", IMAGES[1], node_id="n2", new_path=True)
        assert fresh.index == 1 and sdk2._core.sessions["sdk-lost"] != sid
        sdk2.end("sdk-lost")
        assert "sdk-lost" not in sdk2._core.sessions


# ---- per-key session caps ------------------------------------------------------------------------
@pytest.mark.parametrize("store", ["memory", "redis"])
def test_session_cap_is_per_api_key(store, shared_bundle, tmp_path, request):
    keys = tmp_path / "keys.json"
    keys.write_text(json.dumps({"key-aaaa-1111": "*", "key-bbbb-2222": "*"}))
    extra = {}
    if store == "redis":
        rs = request.getfixturevalue("redis_server")
        extra = dict(store=rs.url, store_prefix=f"cap{time.monotonic_ns()}:")
    with app_client(shared_bundle, keys_file=keys, max_sessions=4, retry_after_s=3, **extra) as c:
        a = {"X-API-Key": "key-aaaa-1111"}
        b = {"X-API-Key": "key-bbbb-2222"}

        def send(robot, h):
            return c.post("/v1/node", params={"robot_id": robot, "abandon_pending": "true"}, content=IMAGES[0],
                          headers={"content-type": "image/png", **h})

        assert send("a1", a).status_code == 200 and send("a2", a).status_code == 200
        r = send("a3", a)
        assert_clean_error(r, 503, "session_limit")
        assert r.headers["Retry-After"] == "3" and "API key" in r.json()["detail"]
        assert send("a1", a).status_code == 200  # its own robots go on
        assert send("b1", b).status_code == 200 and send("b2", b).status_code == 200  # the other key is not starved
        assert c.delete("/v1/robots/a1", headers=a).status_code == 200
        assert send("a3", a).status_code == 200


# ---- the map, stored incrementally ---------------------------------------------------------------
def _walk(c, robot, n, start=0):
    for i in range(start, start + n):
        r = post(c, robot, IMAGES[i % len(IMAGES)], node_id=f"m{i}", abandon_pending="true")
        assert r.status_code == 200, r.text


def test_bytes_written_per_node_do_not_grow_with_the_map(redis_server, shared_bundle):
    r = redis_lib.Redis.from_url(redis_server.url)

    def written(c, robot, start, n):
        before = int(r.info("stats")["total_net_input_bytes"])
        _walk(c, robot, n, start)
        return (int(r.info("stats")["total_net_input_bytes"]) - before) / n

    with app_client(shared_bundle, store=redis_server.url, store_prefix="grow:") as c:
        _walk(c, "grow", 80)  # past max_stored_answers (64): the state record is at its full size
        early = written(c, "grow", 80, 20)
        _walk(c, "grow", 300, 100)
        late = written(c, "grow", 400, 20)
        m = c.get("/v1/robots/grow/map").json()
    assert len(m["nodes"]) + (m["pending"] is not None) == 420
    assert late < early * 1.1, (early, late)  # the old layout rewrote the whole map: 4x more at 420 nodes than at 100
    state_bytes = len(r.hget("grow:st:grow", "state"))
    assert state_bytes < 64 * 1024 and r.llen("grow:m:grow") == len(m["nodes"])


def _trimmed(whole: dict, keep: int) -> dict:
    """A whole map cut to its last ``keep`` nodes, with the edges between the nodes kept."""
    nodes = whole["nodes"][-keep:]
    ids = {n["node_id"] for n in nodes}
    return {**whole, "nodes": nodes, "edges": [e for e in whole["edges"] if e["source"] in ids and e["target"] in ids],
            "dropped_nodes": whole["dropped_nodes"] + len(whole["nodes"]) - len(nodes)}


@pytest.mark.parametrize("store", ["memory", "redis"])
def test_trimmed_map_equals_a_whole_map_trimmed(store, shared_bundle, request):
    """The store keeps the last max_map_nodes nodes; the answer equals a session kept whole, trimmed."""
    extra = {}
    if store == "redis":
        extra = dict(store=request.getfixturevalue("redis_server").url, store_prefix=f"trim{time.monotonic_ns()}:")
    with app_client(shared_bundle, max_map_nodes=10, **extra) as c, app_client(shared_bundle) as whole:
        for i in range(25):
            img = IMAGES[i % len(IMAGES)]
            new = str(i % 9 == 0).lower()
            for client in (c, whole):
                r = post(client, "trim", img, node_id=f"t{i}", abandon_pending="true", new_path=new)
                assert r.status_code == 200
        m = c.get("/v1/robots/trim/map").json()
        want = _trimmed(whole.get("/v1/robots/trim/map").json(), 10)
    assert [n["node_id"] for n in m["nodes"]] == [n["node_id"] for n in want["nodes"]]
    assert [n["label"] for n in m["nodes"]] == [n["label"] for n in want["nodes"]]
    assert m["edges"] == want["edges"] and len(m["nodes"]) == 10
    assert m["dropped_nodes"] == want["dropped_nodes"] > 0
    assert (m["pending"] or {}).get("node_id") == (want["pending"] or {}).get("node_id")


# ---- Redis locks ---------------------------------------------------------------------------------
def test_stale_redis_lock_blocks_briefly_and_says_how_long(redis_server, shared_bundle):
    r = redis_lib.Redis.from_url(redis_server.url)
    with app_client(shared_bundle, store=redis_server.url, store_prefix="stale:", lock_lease_s=3.0,
                    lock_timeout_s=1.0) as c:
        assert post(c, "st", IMAGES[0], node_id="s1", abandon_pending="true").status_code == 200
        r.set("stale:lock:st", "a-killed-holder", px=3000)  # what a kill -9 mid-request leaves
        t0 = time.monotonic()
        busy = post(c, "st", IMAGES[1], node_id="s2", abandon_pending="true")
        waited = time.monotonic() - t0
        assert_clean_error(busy, 503, "robot_busy")
        assert 0.9 < waited < 2.0 and 1 <= int(busy.headers["Retry-After"]) <= 3, (waited, busy.headers)
        deadline = time.monotonic() + 5
        while True:
            ok = post(c, "st", IMAGES[1], node_id="s2", abandon_pending="true")
            if ok.status_code == 200 or time.monotonic() > deadline:
                break
            time.sleep(0.2)
        assert ok.status_code == 200 and time.monotonic() - t0 < 4.5  # unblocked once the short lease ran out
        assert ok.json()["index"] == 2


def test_lock_lease_is_renewed_while_the_holder_works(redis_server, shared_bundle):
    from scenepolicy.service.store import RedisStore

    st = RedisStore(redis_server.url, ttl_s=60, max_sessions=10, tombstone_s=60, lock_timeout_s=0.3, retry_after_s=1,
                    prefix="renew:", lock_lease_s=0.6)
    try:
        with st.transaction("w") as txn:
            time.sleep(1.5)  # 2.5 leases
            with pytest.raises(Exception) as e:
                with st.transaction("w"):
                    pass
            assert getattr(e.value, "code", None) == "robot_busy"
            txn.save(b'{"x":1}', session_id="abc")  # still the holder: the save goes through
        with st.transaction("w") as txn:
            assert txn.blob == b'{"x":1}' and txn.session_id == "abc"
    finally:
        st.close()


def test_waiters_for_a_busy_robot_are_capped(shared_bundle):
    with app_client(shared_bundle, lock_timeout_s=1.5, max_lock_waiters_per_robot=2) as c:
        store = c.app.state.core.store
        assert post(c, "cap-w", IMAGES[0], abandon_pending="true").status_code == 200
        hold = threading.Event()
        release = threading.Event()

        def holder():
            with store.transaction("cap-w"):
                hold.set()
                release.wait(5)

        t = threading.Thread(target=holder)
        t.start()
        hold.wait(5)
        try:
            t0 = time.monotonic()
            with ThreadPoolExecutor(6) as ex:
                rs = list(ex.map(lambda i: post(c, "cap-w", IMAGES[i], node_id=f"w{i}", abandon_pending="true"), range(6)))
            codes = sorted(r.json().get("error", "ok") for r in rs)
            assert codes == ["robot_busy"] * 6
            fast = [r for r in rs if "already wait" in r.json()["detail"]]
            assert len(fast) == 4, [r.json() for r in rs]  # 2 waited the lock timeout, 4 were refused at once
            other = post(c, "cap-other", IMAGES[0])
            assert other.status_code == 200 and time.monotonic() - t0 < 3.0
        finally:
            release.set()
            t.join()


def test_sessions_of_the_older_redis_layout_are_read_and_converted(redis_server, shared_bundle):
    """A state written whole (map inside) under s:<robot> by the previous version goes on."""
    from scenepolicy.service import session

    r = redis_lib.Redis.from_url(redis_server.url)
    with app_client(shared_bundle, store=redis_server.url, store_prefix="legacy:") as c, app_client(shared_bundle) as writer:
        for i in range(4):
            assert post(writer, "old", IMAGES[i], node_id=f"o{i}", abandon_pending="true").status_code == 200
        snap = writer.app.state.core.store.snapshot("old")
        old = session.full_state(snap.blob, snap.records)  # the state with its whole map inside: the older layout
        r.set("legacy:s:old", old.to_bytes(), px=60_000)
        m = c.get("/v1/robots/old/map").json()
        want = c.app.state.core.map_of(old)
        assert [n["node_id"] for n in m["nodes"]] == [n["node_id"] for n in want["nodes"]] and m["edges"] == want["edges"]
        nxt = post(c, "old", IMAGES[5], node_id="o4", abandon_pending="true")
        assert nxt.status_code == 200 and nxt.json()["index"] == 5 and nxt.json()["first_node"] is False
        assert_clean_error(post(c, "old", IMAGES[0], node_id="o1"), 409, "node_exists")  # old ids still known
        assert r.exists("legacy:s:old") == 0 and r.llen("legacy:m:old") >= 4
        m2 = c.get("/v1/robots/old/map").json()
        ids = [n["node_id"] for n in m2["nodes"]] + ([m2["pending"]["node_id"]] if m2["pending"] else [])
        assert ids == ["o0", "o1", "o2", "o3", "o4"]


def test_view_refusals_do_not_read_the_whole_map(redis_server, shared_bundle):
    r = redis_lib.Redis.from_url(redis_server.url)

    def lranges():
        return r.info("commandstats").get("cmdstat_lrange", {}).get("calls", 0)

    with app_client(shared_bundle, store=redis_server.url, store_prefix="viewerr:") as c:
        _walk(c, "ve", 30)
        m = c.get("/v1/robots/ve/map").json()
        labelled = m["nodes"][0]["node_id"]
        before = lranges()
        for nid, code in (("nope", "unknown_node"), (labelled, "node_already_labelled")):
            v = c.post(f"/v1/node/{nid}/view", params={"robot_id": "ve"}, content=IMAGES[0], headers={"content-type": "image/png"})
            assert_clean_error(v, 404 if code == "unknown_node" else 409, code)
        assert lranges() == before  # answered from the node-id index, not by reading the map
