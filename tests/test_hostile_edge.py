"""The HTTP edge against hostile clients, a real ``scenepolicy serve`` on loopback and raw sockets:
the byte budget of bodies in flight, bodies kept out of the temp folder, Content-Length together
with Transfer-Encoding refused and closed. Each asserts a well-behaved robot is still served."""

from __future__ import annotations

import os
import socket
import time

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
    server = serve(shared_bundle, env={"SCENEPOLICY_MAX_BODY_BYTES_IN_FLIGHT": str(12 * MB),
                                       "SCENEPOLICY_BODY_TIMEOUT_S": "3"})
    stalled = [_stall(server.port, f"stall-{i}", 4 * MB, 4 * MB - 100_000) for i in range(3)]  # ~11.7 MB held
    try:
        time.sleep(0.5)
        s = _stall(server.port, "one-more", 4 * MB, 0)
        s.settimeout(5)
        status, headers, body = read_response(s)  # answered before its body is sent
        s.close()
        assert status == 503 and b"bodies_over_budget" in body, body
        assert headers.get("retry-after") == "1" and headers.get("connection") == "close"
        r = node(server)  # a camera frame still fits beside them
        assert r.status_code == 200, r.text
    finally:
        for s in stalled:
            s.close()
    time.sleep(0.5)
    big = httpx.post(f"{server.url}/v1/robots/big/nodes", content=IMAGE + b"\0" * (4 * MB), timeout=10,
                     headers={"content-type": "image/png"})
    assert big.status_code == 200, big.text  # the budget came back when they were gone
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
