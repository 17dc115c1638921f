"""Faults with a real redis-server and real servers (``scenepolicy serve`` on loopback): a server
killed (SIGKILL) in the middle of requests, Redis stopped, hung (SIGSTOP) and restarted with and
without persistence. Expected: 503 with a clear code while Redis is gone, recovery without
restarting the server, lost state reported (session_lost, never a silent restart), no node lost
or duplicated, a robot unblocked within a few seconds."""

from __future__ import annotations

import os
import random
import signal
import threading
import time

import httpx
import pytest

from scenepolicy.clients.sample_images import candidates
from scenepolicy.clients.local_server import RedisServer

IMAGES = candidates(n_noise=6)


def node(url, robot, img, node_id, timeout=10.0, **fields):
    data = {"robot_id": robot, "node_id": node_id, "abandon_pending": "true",
            **{k: str(v).lower() if isinstance(v, bool) else str(v) for k, v in fields.items()}}
    return httpx.post(url + "/v1/node", data=data, files={"image": ("i.png", img, "image/png")}, timeout=timeout)


def map_ids(url, robot):
    m = httpx.get(f"{url}/v1/robots/{robot}/map", timeout=10).json()
    return [n["node_id"] for n in m["nodes"]] + ([m["pending"]["node_id"]] if m["pending"] else [])


def test_server_killed_mid_request_loses_and_duplicates_nothing(need_redis, shared_bundle, tmp_path, serve):
    rs = RedisServer(tmp_path, aof=False).start()
    a = serve(shared_bundle, store=rs.url)
    b = serve(shared_bundle, store=rs.url)
    robot, sent, rng = "victim", [], random.Random(4)
    try:
        for t in range(2):
            assert node(b.url, robot, IMAGES[t], f"n{t}").status_code == 200
            sent.append(f"n{t}")
        worst = 0.0
        for rnd in range(4):
            nid, img = f"k{rnd}", IMAGES[(rnd + 2) % len(IMAGES)]
            th = threading.Thread(target=lambda: _quiet(node, a.url, robot, img, nid))
            th.start()
            time.sleep(rng.uniform(0.0, 0.03))
            a.stop(kill=True)  # SIGKILL: before, while or after holding the robot's lock
            th.join()
            t0 = time.monotonic()
            while True:  # the client retries the same request on the other server
                r = node(b.url, robot, img, nid)
                if r.status_code == 200:
                    break
                assert r.status_code == 503 and r.json()["error"] == "robot_busy", r.text
                assert time.monotonic() - t0 < 8, r.text
                time.sleep(float(r.headers.get("Retry-After", "1")) / 4)
            worst = max(worst, time.monotonic() - t0)
            sent.append(nid)
            a.start()
        ids = map_ids(b.url, robot)
        assert ids == sent, (ids, sent)  # every node once, in order
        assert worst < 6.0, worst  # a lock left by a killed holder frees within its 3 s lease (+ a 2 s lock wait)
    finally:
        a.stop()  # the servers before their store
        b.stop()
        rs.stop()


def until_ok(send, limit: float = 6.0) -> float:
    """Seconds until ``send()`` answers 200, retrying 503s (with their clear codes) meanwhile."""
    t0 = time.monotonic()
    while True:
        r = send()
        if r.status_code == 200:
            return time.monotonic() - t0
        assert r.status_code == 503 and r.json()["error"] in ("robot_busy", "store_unavailable"), r.text
        assert "Retry-After" in r.headers
        assert time.monotonic() - t0 < limit, r.text
        time.sleep(0.1)


def _quiet(fn, *args):
    try:
        fn(*args, timeout=5)
    except httpx.HTTPError:
        pass


@pytest.mark.parametrize("aof", [True, False], ids=["persistent", "no-persistence"])
def test_redis_stopped_and_restarted(need_redis, shared_bundle, tmp_path, serve, aof):
    import scenepolicy_client as sc

    rs = RedisServer(tmp_path, aof=aof).start()
    server = serve(shared_bundle, store=rs.url)
    try:
        with sc.Client(server.url, retry=0) as c:
            first = c.node("rr", IMAGES[0], node_id="n1", abandon_pending=True)
            c.node("rr", IMAGES[1], node_id="n2", abandon_pending=True)
            rs.kill()
            t0 = time.monotonic()
            with pytest.raises(sc.StoreUnavailable):
                c.node("rr", IMAGES[2], node_id="n3", abandon_pending=True)
            assert time.monotonic() - t0 < 2.5
            rz = httpx.get(server.url + "/readyz", timeout=5)
            assert rz.status_code == 503 and rz.json()["store_ok"] is False
            rs.start()  # same port; the server is not restarted
            deadline = time.monotonic() + 10
            while httpx.get(server.url + "/readyz", timeout=5).status_code != 200:
                assert time.monotonic() < deadline
                time.sleep(0.1)
            if aof:
                again = c.node("rr", IMAGES[2], node_id="n3", abandon_pending=True)
                assert again.index == 3 and c.map("rr").nodes[-1].node_id in ("n2", "n3")
            else:
                with pytest.raises(sc.SessionLost):  # never a silent restart
                    c.node("rr", IMAGES[2], node_id="n3", abandon_pending=True)
                fresh = c.node("rr", IMAGES[2], node_id="n3", new_path=True)
                assert fresh.index == 1 and fresh.model_extra.get("new_session") is True
                assert "scenepolicy_store_data_lost_total 1.0" in httpx.get(server.url + "/metrics").text
            assert first.index == 1
    finally:
        server.stop()
        rs.stop()


def test_redis_hung_then_resumed(need_redis, shared_bundle, tmp_path, serve):
    rs = RedisServer(tmp_path, aof=False).start()
    server = serve(shared_bundle, store=rs.url)
    try:
        assert node(server.url, "hung", IMAGES[0], "n1").status_code == 200
        th = threading.Thread(target=lambda: _quiet(node, server.url, "hung", IMAGES[1], "n2"))
        os.kill(rs.proc.pid, signal.SIGSTOP)
        try:
            th.start()
            t0 = time.monotonic()
            r = node(server.url, "other", IMAGES[2], "o1")
            assert r.status_code == 503 and r.json()["error"] == "store_unavailable" and time.monotonic() - t0 < 3.5
            t0 = time.monotonic()
            assert httpx.get(server.url + "/readyz", timeout=5).status_code == 503
            assert time.monotonic() - t0 < 3.5
            time.sleep(3.5)  # longer than the lock lease
        finally:
            os.kill(rs.proc.pid, signal.SIGCONT)
        th.join()
        # a lock taken by a command Redis ran only after it resumed (its client had timed out) is
        # nobody's: its short lease frees it; every robot goes on within a few seconds
        assert until_ok(lambda: node(server.url, "hung", IMAGES[1], "n2")) < 4
        assert until_ok(lambda: node(server.url, "other", IMAGES[2], "o1")) < 4
        assert map_ids(server.url, "hung") == ["n1", "n2"]
    finally:
        server.stop()
        os.kill(rs.proc.pid, signal.SIGCONT) if rs.proc and rs.proc.poll() is None else None
        rs.stop()


def test_clients_hammering_a_stale_locked_robot_do_not_stall_the_others(need_redis, shared_bundle, tmp_path, serve):
    import statistics

    import redis as redis_lib

    rs = RedisServer(tmp_path, aof=False).start()
    server = serve(shared_bundle, store=rs.url)
    stop = threading.Event()
    try:
        assert node(server.url, "stuck", IMAGES[0], "s1").status_code == 200
        assert node(server.url, "fine", IMAGES[0], "f0").status_code == 200
        redis_lib.Redis.from_url(rs.url).set("scenepolicy:lock:stuck", "someone-gone", px=60_000)
        codes: list[int] = []

        def hammer(i):
            with httpx.Client(timeout=15) as h:
                while not stop.is_set():
                    r = h.post(server.url + "/v1/node", data={"robot_id": "stuck", "node_id": f"h{i}"},
                               files={"image": ("i.png", IMAGES[1], "image/png")})
                    codes.append(r.status_code)

        threads = [threading.Thread(target=hammer, args=(i,)) for i in range(45)]
        for t in threads:
            t.start()
        time.sleep(1.0)
        ready, other = [], []
        for k in range(8):
            t0 = time.monotonic()
            assert httpx.get(server.url + "/readyz", timeout=15).status_code == 200
            ready.append(time.monotonic() - t0)
            t0 = time.monotonic()
            assert node(server.url, "fine", IMAGES[k % 3], f"f{k + 1}", timeout=15).status_code == 200
            other.append(time.monotonic() - t0)
        stop.set()
        for t in threads:
            t.join()
        assert set(codes) <= {503}, set(codes)  # robot_busy, with Retry-After
        # was 5.2 s p50 for /readyz and 980 ms for another robot with 45 clients on a stale lock
        assert statistics.median(ready) < 0.5 and statistics.median(other) < 0.6, (ready, other)
    finally:
        stop.set()
        server.stop()
        rs.stop()
