"""Frames whose decode would cost far more than their bytes, against a real ``scenepolicy serve``:
refused from their structure before any pixel is decoded (422 ``image_too_complex``, 413
``image_too_large``), a view the robot's session would refuse refused before its decode, and a
request whose client hung up leaving the decode queue without taking a slot. The slot counters
come from the server's /metrics (``scenepolicy_slots_granted`` / ``_abandoned``)."""

from __future__ import annotations

import re
import socket
import threading
import time

import httpx
import pytest

from scenepolicy.clients.attack_frames import com_flood, many_scan_jpeg, oversized_jpeg_header, oversized_png_header
from scenepolicy.clients.sample_images import candidates

IMAGE = candidates()[7]
ANSWERED_S = 2.0  # a refusal from the structure, far below the decode these frames would cost (minutes)


def _slots(server, kind: str = "decode") -> tuple[float, float]:
    text = httpx.get(server.url + "/metrics", timeout=10).text
    def value(name):
        m = re.search(rf'^{name}{{slots="{kind}"}} ([0-9.e+]+)$', text, re.M)
        assert m is not None, f"{name} missing from /metrics"
        return float(m.group(1))
    return value("scenepolicy_slots_granted"), value("scenepolicy_slots_abandoned")


def _post(server, robot: str, data: bytes, path: str = "nodes", **params) -> tuple[httpx.Response, float]:
    t0 = time.perf_counter()
    r = httpx.post(f"{server.url}/v1/robots/{robot}/{path}", params=params, content=data,
                   headers={"content-type": "image/jpeg"}, timeout=30)
    return r, time.perf_counter() - t0


@pytest.fixture(scope="module")
def server(shared_bundle, tmp_path_factory):
    from scenepolicy.clients.local_server import ServerProcess

    with ServerProcess(shared_bundle, tmp_path_factory.mktemp("bomb-logs")) as s:
        yield s


@pytest.mark.parametrize("name", ["8000 scans", "COM flood", "JPEG header 5000x5000", "PNG header 5000x10",
                                  "COM flood then 5000x5000"])
def test_abusive_structure_is_refused_before_decoding(server, name):
    frame, status, code = {
        "8000 scans": (lambda: many_scan_jpeg(8000), 422, "image_too_complex"),
        "COM flood": (lambda: com_flood(7 << 20), 422, "image_too_complex"),
        "JPEG header 5000x5000": (lambda: oversized_jpeg_header(5000, 5000), 413, "image_too_large"),
        "PNG header 5000x10": (lambda: oversized_png_header(5000, 10), 413, "image_too_large"),
        "COM flood then 5000x5000": (lambda: com_flood(4 << 20)[:-2] + oversized_jpeg_header(5000, 5000)[2:], 422,
                                     "image_too_complex"),
    }[name]
    r, took = _post(server, f"bomb-{name.split()[0]}", frame())
    assert r.status_code == status and r.json()["error"] == code, r.text
    assert took < ANSWERED_S, took
    assert "Traceback" not in server.log_tail(200_000)


def test_a_camera_progressive_jpeg_is_still_taken(server):
    import io

    import numpy as np
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.random.RandomState(1).randint(0, 255, (480, 640, 3), np.uint8)).save(
        buf, "JPEG", progressive=True, optimize=True)
    r, _ = _post(server, "camera-progressive", buf.getvalue())
    assert r.status_code == 200, r.text


def test_two_bombs_sent_and_hung_up_leave_another_robot_served(server):
    bomb = many_scan_jpeg(8000)
    socks = []
    for i in range(2):
        s = socket.create_connection(("127.0.0.1", server.port), timeout=10)
        s.sendall(f"POST /v1/robots/hangup-{i}/nodes HTTP/1.1\r\nHost: x\r\nContent-Type: image/jpeg\r\n"
                  f"Content-Length: {len(bomb)}\r\n\r\n".encode() + bomb)
        socks.append(s)
    for s in socks:
        s.close()
    worst = max(_post(server, "bystander", IMAGE, abandon_pending="true")[1] for _ in range(10))
    assert worst < 1.0, worst


def test_a_view_its_session_would_refuse_is_refused_before_its_decode(server):
    heavy = many_scan_jpeg(30)  # within the scan cap: a real decode of about half a second
    granted0, _ = _slots(server)
    r, _ = _post(server, "no-session-robot", heavy, path="nodes/n1/view")
    assert r.status_code == 404 and r.json()["error"] == "unknown_robot", r.text
    ok, _ = _post(server, "viewer", IMAGE, node_id="v1")
    assert ok.status_code == 200, ok.text
    granted1, _ = _slots(server)
    assert granted1 == granted0 + 1  # the node's decode only
    r, _ = _post(server, "viewer", heavy, path="nodes/nope/view")
    assert r.status_code in (404, 409) and r.json()["error"] in ("unknown_node", "node_already_labelled"), r.text
    if ok.json()["status"] == "done":
        r, _ = _post(server, "viewer", heavy, path="nodes/v1/view")
        assert r.status_code == 409 and r.json()["error"] == "node_already_labelled", r.text
    assert _slots(server)[0] == granted1  # no decode for the refused views


def test_a_request_whose_client_hung_up_leaves_the_decode_queue(shared_bundle, serve):
    server = serve(shared_bundle, env={"SCENEPOLICY_MAX_CONCURRENT_DECODE": "1", "SCENEPOLICY_MAX_JPEG_SCANS": "1000"})
    holder_frame = many_scan_jpeg(400)  # seconds of decode within this server's scan cap: holds the one slot
    granted0, abandoned0 = _slots(server)
    holder = threading.Thread(target=lambda: _post(server, "holder", holder_frame), daemon=True)
    holder.start()
    deadline = time.monotonic() + 10
    while _slots(server)[0] < granted0 + 1 and time.monotonic() < deadline:
        time.sleep(0.02)
    socks = []
    for i in range(3):  # queued behind the holder, then gone
        s = socket.create_connection(("127.0.0.1", server.port), timeout=10)
        s.sendall(f"POST /v1/robots/gone-{i}/nodes HTTP/1.1\r\nHost: x\r\nContent-Type: image/jpeg\r\n"
                  f"Content-Length: {len(holder_frame)}\r\n\r\n".encode() + holder_frame)
        socks.append(s)
    time.sleep(0.5)
    for s in socks:
        s.close()
    holder.join(120)
    r, _ = _post(server, "after", IMAGE)
    assert r.status_code == 200, r.text
    granted, abandoned = _slots(server)
    assert abandoned - abandoned0 == 3 and granted - granted0 == 2, (granted - granted0, abandoned - abandoned0)
    assert "Traceback" not in server.log_tail(200_000)
