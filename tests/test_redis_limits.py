"""Redis at its limits, against a real redis-server and a real ``scenepolicy serve``: at
``maxmemory`` with ``noeviction`` (503 store_unavailable with Retry-After, /readyz says so, no
node lost), an evicting policy refused at start-up, and a session whose keys fell out of step
(as an evicting Redis leaves them) answered 410 with the cause, never served as complete."""

from __future__ import annotations

import subprocess
import sys

import httpx
import pytest

from scenepolicy.clients.sample_images import candidates
from scenepolicy.clients.local_server import RedisServer

pytestmark = pytest.mark.usefixtures("need_redis")

IMAGES = candidates()


def _node(c: httpx.Client, robot: str, i: int, **params) -> httpx.Response:
    return c.post(f"/v1/robots/{robot}/nodes", params={"node_id": f"n{i}", "abandon_pending": "true", **params},
                  content=IMAGES[i % len(IMAGES)], headers={"content-type": "image/png"})


def _map_ids(c: httpx.Client, robot: str) -> list[str]:
    """The node ids of the robot's map, its pending node included (200 asserted)."""
    m = c.get(f"/v1/robots/{robot}/map")
    assert m.status_code == 200, m.text
    body = m.json()
    return [n["node_id"] for n in body["nodes"]] + ([body["pending"]["node_id"]] if body["pending"] else [])


def _squeeze(client) -> None:
    """Redis at its memory limit: maxmemory set below the memory it uses now (noeviction: writes refused)."""
    used = int(client.info("memory")["used_memory"])
    client.config_set("maxmemory", str(used // 2))


def test_redis_at_maxmemory_answers_503_with_retry_after_and_readyz_says_so(tmp_path, serve, shared_bundle):
    import redis

    with RedisServer(tmp_path / "redis", args=("--maxmemory-policy", "noeviction")) as rs:
        server = serve(shared_bundle, store=rs.url)
        raw = redis.Redis.from_url(rs.url)
        acknowledged = []
        with httpx.Client(base_url=server.url, timeout=10) as c:
            for i in range(6):
                r = _node(c, "oom-1", i)
                assert r.status_code == 200, r.text
                acknowledged.append(f"n{i}")
            _squeeze(raw)
            for i in range(6, 10):
                r = _node(c, "oom-1", i)
                assert r.status_code == 503, r.text
                assert r.json()["error"] == "store_unavailable" and int(r.headers["retry-after"]) >= 1
                assert "memory" in r.json()["detail"]
                r = _node(c, f"oom-new-{i}", 0)
                assert (r.status_code, r.json()["error"]) == (503, "store_unavailable")
            ready = c.get("/readyz")
            assert ready.status_code == 503 and ready.json()["store_ok"] is False
            assert "memory" in ready.json()["detail"]
            nodes = _map_ids(c, "oom-1")
            # room again: the robot goes on, and no acknowledged node was lost
            raw.config_set("maxmemory", "0")
            assert c.get("/readyz").status_code == 200
            for i in range(6, 9):
                r = _node(c, "oom-1", i)
                assert r.status_code == 200, r.text
                acknowledged.append(f"n{i}")
            final = _map_ids(c, "oom-1")
        raw.close()
    assert set(acknowledged[:6]) <= set(nodes)
    assert set(acknowledged) <= set(final) and len(final) == len(set(final))
    log = server.log_tail(200_000)
    assert "Traceback" not in log and " 500" not in log


def _serve_command(bundle, store: str, *args: str) -> list[str]:
    from scenepolicy.clients.local_server import free_port

    return [sys.executable, "-m", "scenepolicy.cli", "serve", "--bundle", str(bundle), "--host", "127.0.0.1",
            "--port", str(free_port()), "--store", store, *args]


@pytest.mark.parametrize("policy", ["allkeys-lru", "volatile-ttl"])
def test_an_evicting_redis_is_refused_at_start_up_in_one_line(tmp_path, shared_bundle, serve, policy):
    with RedisServer(tmp_path / "redis", args=("--maxmemory", "64mb", "--maxmemory-policy", policy)) as rs:
        done = subprocess.run(_serve_command(shared_bundle, rs.url), capture_output=True, text=True, timeout=60)
        assert done.returncode == 2, done.stderr[-2000:]
        lines = [ln for ln in done.stderr.splitlines() if "maxmemory-policy" in ln]
        assert len(lines) == 1 and policy in lines[0] and "noeviction" in lines[0] and "--allow-evicting-redis" in lines[0]
        assert "Traceback" not in done.stderr
        # the explicit flag starts it anyway, and says what it risks
        server = serve(shared_bundle, store=rs.url, args=("--allow-evicting-redis",))
        assert httpx.get(server.url + "/readyz").status_code == 200
        assert f"maxmemory-policy {policy}" in server.log_tail()


def test_a_session_whose_keys_fell_out_of_step_is_refused_with_the_cause_never_served_partial(
        redis_server, serve, shared_bundle):
    import redis

    redis_server.flush()
    server = serve(shared_bundle, store=redis_server.url)
    raw = redis.Redis.from_url(redis_server.url)
    with httpx.Client(base_url=server.url, timeout=10) as c:
        sids = {}
        for robot in ("cut-map", "cut-index"):
            for i in range(6):
                r = _node(c, robot, i)
                assert r.status_code == 200, r.text
                sids[robot] = r.json()["session_id"]
        labelled = len(c.get("/v1/robots/cut-map/map").json()["nodes"])
        assert labelled >= 3
        # what an evicting Redis leaves: part of a map list gone, an id index gone
        raw.ltrim("scenepolicy:m:cut-map", -2, -1)
        raw.delete("scenepolicy:ids:cut-index")
        m = c.get("/v1/robots/cut-map/map")
        assert (m.status_code, m.json()["error"]) == (410, "session_lost")
        assert f"its map has 2 of its {labelled} nodes" in m.json()["detail"]
        r = _node(c, "cut-map", 6, session_id=sids["cut-map"])
        assert (r.status_code, r.json()["error"]) == (410, "session_lost")
        # a node id sent again with another image is never taken as new (it would be in the map twice)
        r = c.post("/v1/robots/cut-index/nodes", params={"node_id": "n2", "abandon_pending": "true"},
                   content=IMAGES[30], headers={"content-type": "image/png"})
        assert (r.status_code, r.json()["error"]) == (410, "session_lost")
        assert "node-id index" in r.json()["detail"]
        # new_path drops what is left and starts a new session
        r = _node(c, "cut-map", 7, new_path="true")
        assert r.status_code == 200 and r.json()["new_session"] is True
        assert _map_ids(c, "cut-map") == ["n7"]
        assert "scenepolicy_store_data_lost_total 0.0" not in c.get("/metrics").text
    raw.close()


@pytest.mark.parametrize("store", ["memory", "redis"])
def test_the_session_id_of_a_deleted_session_is_told_it_was_deleted(redis_server, serve, shared_bundle, store):
    redis_server.flush()
    server = serve(shared_bundle, store=redis_server.url if store == "redis" else "memory")
    with httpx.Client(base_url=server.url, timeout=10) as c:
        sid = _node(c, "gone-1", 0).json()["session_id"]
        assert c.delete("/v1/robots/gone-1").status_code == 200
        r = _node(c, "gone-1", 1, session_id=sid)
        assert (r.status_code, r.json()["error"]) == (410, "session_lost")
        assert "ended by a DELETE" in r.json()["detail"] and "lost its data" not in r.json()["detail"]
        r = _node(c, "gone-1", 2)  # without the old session id: a new session
        assert r.status_code == 200 and r.json()["new_session"] is True
