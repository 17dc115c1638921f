"""The HTTP edge against hostile clients, a real ``scenepolicy serve`` on loopback and raw sockets:
the byte budget of bodies in flight, bodies kept out of the temp folder, Content-Length together
with Transfer-Encoding refused and closed. Each asserts a well-behaved robot is still served."""

from __future__ import annotations

import os
import re
import socket
import time
from pathlib import Path

import httpx
import pytest

from http_wire import read_response
from scenepolicy.clients.sample_images import candidates

IMAGE = candidates()[7]
MB = 1 << 20


def node(server, robot: str = "victim", timeout: float = 10) -> httpx.Response:
    return httpx.post(f"{server.url}/v1/robots/{robot}/nodes", params={"abandon_pending": "true"}, content=IMAGE,
                      headers={"content-type": "image/png"}, timeout=timeout)


def _stall(port: int, robot: str, declared: int, sent: int) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=10)
    s.sendall(f"POST /v1/robots/{robot}/nodes HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\n"
              f"Content-Length: {declared}\r\n\r\n".encode() + b"\0" * sent)
    return s


def test_bodies_in_flight_are_bounded_in_bytes_all_together(shared_bundle, serve):
    """Budget 12 MB. Stalled uploads holding 11.7 MB: a new 4 MB upload makes room by closing the
    slowest of them (503 bodies_over_budget), and is served. Bodies that have arrived and wait for
    the one decode slot holding 10 MB: a new 4 MB upload is refused at once with Retry-After."""
    from scenepolicy.clients.attack_frames import many_scan_jpeg

    server = serve(shared_bundle, env={"SCENEPOLICY_MAX_BODY_BYTES_IN_FLIGHT": str(12 * MB), "SCENEPOLICY_BODY_TIMEOUT_S": "5",
                                       "SCENEPOLICY_MAX_CONCURRENT_DECODE": "1", "SCENEPOLICY_MAX_JPEG_SCANS": "1000"})
    stalled = [_stall(server.port, f"stall-{i}", 4 * MB, 4 * MB - 100_000) for i in range(3)]  # ~11.7 MB held
    try:
        time.sleep(0.5)
        padded = IMAGE + b"\0" * (4 * MB)  # a PNG with 4 MB after its end: decoded like IMAGE
        r = httpx.post(f"{server.url}/v1/robots/big/nodes", content=padded, headers={"content-type": "image/png"}, timeout=10)
        assert r.status_code == 200, r.text
        first = stalled[0]
        first.settimeout(5)
        status, headers, body = read_response(first)
        assert status == 503 and b"bodies_over_budget" in body and headers.get("connection") == "close", body
        assert node(server).status_code == 200
    finally:
        for s in stalled:
            s.close()

    import threading

    holder = threading.Thread(target=lambda: httpx.post(f"{server.url}/v1/robots/holder/nodes", content=many_scan_jpeg(600),
                                                        headers={"content-type": "image/jpeg"}, timeout=60), daemon=True)
    holder.start()
    time.sleep(0.5)
    queued = []
    for i in range(2):  # 5 MB bodies that arrive whole, then wait for the decode slot
        s = socket.create_connection(("127.0.0.1", server.port), timeout=30)
        data = IMAGE + b"\0" * (5 * MB - len(IMAGE))
        s.sendall(f"POST /v1/robots/queued-{i}/nodes HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\n"
                  f"Content-Length: {len(data)}\r\n\r\n".encode() + data)
        queued.append(s)
    time.sleep(0.5)
    s = _stall(server.port, "one-more", 4 * MB, 0)
    s.settimeout(5)
    status, headers, body = read_response(s)  # answered before its body is sent
    s.close()
    assert status == 503 and b"bodies_over_budget" in body, body
    assert headers.get("retry-after") == "1" and headers.get("connection") == "close"
    for q in queued:
        q.settimeout(60)
        assert read_response(q)[0] == 200
        q.close()
    holder.join(60)
    assert "Traceback" not in server.log_tail(200_000)


def test_multipart_bodies_are_never_spooled_to_the_temp_folder(shared_bundle, serve, tmp_path):
    tmp = tmp_path / "server-tmp"
    tmp.mkdir()
    server = serve(shared_bundle, env={"TMPDIR": str(tmp), "SCENEPOLICY_BODY_TIMEOUT_S": "3"})
    socks = []
    for i in range(4):
        s = socket.create_connection(("127.0.0.1", server.port), timeout=10)
        part = (f"--b\r\nContent-Disposition: form-data; name=\"robot_id\"\r\n\r\nspool-{i}\r\n--b\r\n"
                "Content-Disposition: form-data; name=\"image\"; filename=\"i.png\"\r\nContent-Type: image/png\r\n\r\n").encode()
        declared = 4 * MB
        s.sendall(f"POST /v1/node HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; boundary=b\r\n"
                  f"Content-Length: {declared}\r\n\r\n".encode() + part + IMAGE + b"\0" * (3 * MB))
        socks.append(s)
    try:
        time.sleep(1.0)
        fds = os.listdir(f"/proc/{server.proc.pid}/fd")
        in_tmp = [os.readlink(f"/proc/{server.proc.pid}/fd/{fd}") for fd in fds
                  if str(tmp) in os.readlink(f"/proc/{server.proc.pid}/fd/{fd}")]
        assert in_tmp == [], in_tmp  # 3 MB parts held in memory (counted in the budget), no file
        assert node(server).status_code == 200
    finally:
        for s in socks:
            s.close()


def test_content_length_with_chunked_is_refused_and_closed(shared_bundle, serve):
    server = serve(shared_bundle)
    with socket.create_connection(("127.0.0.1", server.port), timeout=5) as s:
        s.sendall(b"POST /v1/robots/smuggler/nodes HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\n"
                  b"Content-Length: 5\r\nTransfer-Encoding: chunked\r\n\r\n0\r\n\r\n"
                  b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        status, headers, body = read_response(s)
        assert status == 400 and b"invalid_request" in body and headers.get("connection") == "close", (status, body)
        rest = b""
        try:
            while chunk := s.recv(4096):
                rest += chunk
        except OSError:
            pass
        assert rest == b"", rest  # the smuggled request is never answered
    assert node(server).status_code == 200


def _unread(port: int, n: int, path: str = "/docs/assets/swagger-ui-bundle.js", headers: str = "") -> list[socket.socket]:
    """``n`` connections, each pipelining four GETs of a large answer with a 4 KB receive window, never reading."""
    out = []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        s.settimeout(5)
        try:
            s.connect(("127.0.0.1", port))
            s.sendall(f"GET {path} HTTP/1.1\r\nHost: x\r\n{headers}\r\n".encode() * 4)
        except OSError:
            s.close()
            continue
        out.append(s)
    return out


def _open_files(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


CAP_LIMITS = {"SCENEPOLICY_MAX_CONNECTIONS": "60", "SCENEPOLICY_SEND_TIMEOUT_S": "5", "SCENEPOLICY_IDLE_TIMEOUT_S": "2",
              "SCENEPOLICY_HEADER_TIMEOUT_S": "2", "SCENEPOLICY_BODY_TIMEOUT_S": "10"}


def test_answers_left_unread_are_dropped_at_the_send_timeout_and_never_fill_the_cap(shared_bundle, serve):
    server = serve(shared_bundle, env=CAP_LIMITS)
    base = _open_files(server.proc.pid)
    t0 = time.monotonic()
    socks = _unread(server.port, 70)  # more than the cap, every one with a request the app answered
    try:
        time.sleep(2.0)  # their answers are written until the buffers are full
        for _ in range(10):  # new connections while they hold theirs: the unread ones make room
            r = httpx.get(server.url + "/healthz", timeout=5)
            assert r.status_code == 200, r.text
        assert node(server).status_code == 200
        time.sleep(max(0.0, t0 + 5 + 2.5 - time.monotonic()))  # past the send timeout: unread answers dropped
        assert _open_files(server.proc.pid) <= base + 5, (_open_files(server.proc.pid), base)
    finally:
        for s in socks:
            s.close()
    assert "Traceback" not in server.log_tail(200_000)


def test_trickling_uploads_never_lock_robots_out_at_the_cap(shared_bundle, serve):
    """70 uploads (past the cap of 60) that send a byte now and then, keys off: new connections close
    the slowest of them to make room, and a robot's node and /healthz are answered."""
    server = serve(shared_bundle, env=CAP_LIMITS)
    socks = []
    for i in range(70):
        try:
            socks.append(_stall(server.port, f"trickle-{i}", 1 << 20, 1))
        except OSError:
            pass
    try:
        time.sleep(0.5)
        codes = []
        for _ in range(10):
            codes.append(httpx.get(server.url + "/healthz", timeout=5).status_code)
            codes.append(node(server).status_code)
        assert codes == [200] * 20, codes
    finally:
        for s in socks:
            s.close()


def test_the_cap_fits_the_open_files_limit_and_accepts_never_log_tracebacks(shared_bundle, serve):
    """``ulimit -n 1024`` (soft and hard) with the default cap of 1000: the server sizes its cap and
    backlog to fit, and 3,000 idle connections at once leave no traceback; /healthz is answered."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from hostile_load import IdleFlood

    program = ("prlimit", "--nofile=1024:1024", sys.executable, "-m", "scenepolicy.cli")
    server = serve(shared_bundle, program=program)
    limits = Path(f"/proc/{server.proc.pid}/limits").read_text()
    assert re.search(r"Max open files\s+1024\s+1024", limits), limits
    log = server.log_tail(200_000)
    m = re.search(r"max_connections 1000 lowered to (\d+)", log)
    assert m and 500 <= int(m.group(1)) < 1000, log[-2000:]
    flood = IdleFlood(server.port, 3000, 6.0).start()
    time.sleep(3.0)
    codes = [httpx.get(server.url + "/healthz", timeout=5).status_code for _ in range(5)]
    flood.join(30)
    assert codes == [200] * 5
    assert _open_files(server.proc.pid) < 1024
    log = server.log_tail(2_000_000)
    assert "Traceback" not in log and "Too many open files" not in log, log[-3000:]
