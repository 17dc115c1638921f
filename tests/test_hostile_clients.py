"""Hostile clients against a real ``scenepolicy serve`` on loopback, each bounded in time and count:
idle connections up to and past the cap, slowloris heads, stalled and unterminated bodies, and
method-name floods. Each asserts that another robot's request still succeeds within a stated bound
and that the server's RSS stays within a stated bound. The server runs with small caps and short
timeouts so that the whole file takes well under a minute; ``scripts/hostile_probe.py`` runs the
same attacks at the default caps (20,000 idle connections)."""

from __future__ import annotations

import socket
import threading
import time

import sys
from pathlib import Path

import httpx
import pytest

from http_wire import read_response
from scenepolicy.clients.sample_images import candidates

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from hostile_load import Slowloris, answers, close_all, closed_by_server, open_sockets, rss_mb, stalled_uploads  # noqa: E402

IMAGE = candidates()[7]
CAP = 60
LIMITS = {"SCENEPOLICY_MAX_CONNECTIONS": str(CAP), "SCENEPOLICY_IDLE_TIMEOUT_S": "2",
          "SCENEPOLICY_HEADER_TIMEOUT_S": "2", "SCENEPOLICY_BODY_TIMEOUT_S": "2"}
VICTIM_BOUND_S = 1.0  # another robot's node, answered while the attack holds its connections
RSS_BOUND_MB = 120  # growth of the server's RSS over the attack


@pytest.fixture(scope="module")
def guarded(shared_bundle, tmp_path_factory):
    from scenepolicy.clients.local_server import ServerProcess

    with ServerProcess(shared_bundle, tmp_path_factory.mktemp("hostile-logs"), env=LIMITS) as server:
        yield server


def victim_node_s(server, robot: str = "victim") -> float:
    """Seconds for a well-behaved robot's node (a fresh connection), asserted 200."""
    t0 = time.perf_counter()
    r = httpx.post(f"{server.url}/v1/robots/{robot}/nodes", params={"abandon_pending": "true"}, content=IMAGE,
                   headers={"content-type": "image/png"}, timeout=10)
    assert r.status_code == 200, r.text
    return time.perf_counter() - t0


def _healthz_on(sock: socket.socket) -> int:
    """The status of one whole answer to GET /healthz on a kept-alive connection (head and body read, so
    nothing of it is left to be taken for the next answer)."""
    sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
    sock.settimeout(5)
    return read_response(sock)[0]


def test_idle_connections_past_the_cap_leave_other_robots_served(guarded):
    rss0 = rss_mb(guarded.proc.pid)
    robot = socket.create_connection(("127.0.0.1", guarded.port), timeout=5)  # a robot's kept-alive connection
    assert _healthz_on(robot) == 200
    socks = open_sockets(guarded.port, 3 * CAP)  # three times the cap, never a byte sent
    try:
        # connections that never sent a request make room first: the robot's stays open
        assert _healthz_on(robot) == 200
        assert victim_node_s(guarded) < VICTIM_BOUND_S
        t0 = time.perf_counter()
        assert httpx.get(guarded.url + "/healthz", timeout=5).status_code == 200
        assert time.perf_counter() - t0 < VICTIM_BOUND_S
        # the oldest idle ones made room: at least all but the cap are closed at once, the rest after the idle timeout
        assert closed_by_server(socks[: 2 * CAP], 1.0) >= 2 * CAP - 2
        assert closed_by_server(socks, 4.0) == len(socks)
        assert rss_mb(guarded.proc.pid) - rss0 < RSS_BOUND_MB
    finally:
        close_all(socks)
        robot.close()


def test_slowloris_heads_are_closed_at_the_header_timeout(guarded):
    loris = Slowloris(guarded.port, 40, every_s=0.5)  # one header byte per socket every 0.5 s: never a whole head
    loris.start()
    try:
        time.sleep(0.6)
        assert victim_node_s(guarded) < VICTIM_BOUND_S
        assert closed_by_server(loris.socks, 4.0) == len(loris.socks)  # header timeout 2 s
        assert httpx.get(guarded.url + "/healthz", timeout=5).status_code == 200
    finally:
        loris.end()


def _stalled(server, n: int, *, form: str) -> list[socket.socket]:
    """``n`` uploads that send their headers and part of their body, then nothing."""
    declared = 4 << 20
    if form == "raw":
        return stalled_uploads(server.port, n, declared)
    socks = open_sockets(server.port, n)
    for i, s in enumerate(socks):
        if form == "multipart":
            part = (f"--b\r\nContent-Disposition: form-data; name=\"robot_id\"\r\n\r\nstall-{i}\r\n--b\r\n"
                    "Content-Disposition: form-data; name=\"image\"; filename=\"i.png\"\r\nContent-Type: image/png\r\n\r\n").encode()
            s.sendall(f"POST /v1/node HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; boundary=b\r\n"
                      f"Content-Length: {declared}\r\n\r\n".encode() + part + b"\0" * (declared - len(part) - 1))
        else:  # chunked, never its last chunk
            s.sendall(f"POST /v1/robots/stall-{i}/nodes HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\n"
                      "Transfer-Encoding: chunked\r\n\r\n".encode() + b"100000\r\n" + b"\0" * (1 << 20))
    return socks


@pytest.mark.parametrize("form", ["raw", "multipart", "chunked"])
def test_stalled_bodies_are_answered_408_and_their_memory_freed(guarded, form):
    rss0 = rss_mb(guarded.proc.pid)
    socks = _stalled(guarded, 16, form=form)
    try:
        assert victim_node_s(guarded) < VICTIM_BOUND_S
        got = answers(socks, 5.0)
        # 408 at the body timeout, or 503 bodies_over_budget for those closed first to make room for others
        assert all(((a.startswith(b"HTTP/1.1 408") and b"request_timeout" in a)
                    or (a.startswith(b"HTTP/1.1 503") and b"bodies_over_budget" in a)) and b"connection: close" in a.lower()
                   for a in got), got[:2]
        assert sum(a.startswith(b"HTTP/1.1 408") for a in got) >= 8  # 16 x 4 MB: a 48 MB budget holds about 11
        time.sleep(0.5)
        assert rss_mb(guarded.proc.pid) - rss0 < RSS_BOUND_MB
    finally:
        close_all(socks)
    assert "Traceback" not in guarded.log_tail(200_000)


def test_a_flood_of_method_names_leaves_the_metrics_small(guarded):
    for i in range(300):
        with socket.create_connection(("127.0.0.1", guarded.port), timeout=5) as s:
            s.sendall(f"{'X' * 2000}{i} / HTTP/1.1\r\nHost: x\r\n\r\n".encode())
            s.recv(4096)
    t0 = time.perf_counter()
    metrics = httpx.get(guarded.url + "/metrics", timeout=5)
    assert time.perf_counter() - t0 < VICTIM_BOUND_S
    assert b"XXXX" not in metrics.content and len(metrics.content) < 200_000
    assert 'method="other"' in metrics.text
    assert victim_node_s(guarded) < VICTIM_BOUND_S


def _large_png() -> bytes:
    """A 4096x4096 PNG of about 50 KB: small to send, about half a second to decode here."""
    from scenepolicy.clients.attack_frames import large_png

    return large_png()


def test_a_small_frame_is_not_queued_behind_another_clients_large_ones(shared_bundle, serve):
    """One decode slot; 6 robots of one client keep sending 4096x4096 PNGs. The victim's 40x40
    frame waits at most for the decode in progress, not for the client's whole queue."""
    server = serve(shared_bundle, env={"SCENEPOLICY_MAX_CONCURRENT_DECODE": "1", "SCENEPOLICY_MAX_CONCURRENT_INFERENCE": "1"})
    big = _large_png()

    def send(robot: str, data: bytes) -> float:
        t0 = time.perf_counter()
        r = httpx.post(f"{server.url}/v1/robots/{robot}/nodes", params={"abandon_pending": "true"}, content=data,
                       headers={"content-type": "image/png"}, timeout=60)
        assert r.status_code == 200, r.text
        return time.perf_counter() - t0

    alone = min(send("big-alone", big) for _ in range(2))
    stop = threading.Event()

    def flood(i: int) -> None:
        while not stop.is_set():
            send(f"big-{i}", big)

    threads = [threading.Thread(target=flood, args=(i,), daemon=True) for i in range(6)]
    for t in threads:
        t.start()
    try:
        time.sleep(3 * alone)  # the flood's robots have used the slot; six requests queue at every moment
        waits = []
        for k in range(4):
            waits.append(send("small-victim", IMAGE))
            time.sleep(0.2)
    finally:
        stop.set()
        for t in threads:
            t.join(60)
    # first come, first served would make it wait for the queue: about 6 decodes of `alone` each
    assert sorted(waits)[len(waits) // 2] < 2.0 * alone + 0.3, (waits, alone)
