"""The session store on a real local Redis Cluster: 3 primaries and 3 replicas on loopback
(``redis-server --cluster-enabled yes``, ``appendfsync everysec``, ``cluster-node-timeout`` 1.5 s,
joined by ``redis-cli --cluster create --cluster-replicas 1``), behind a real ``scenepolicy serve
--store rediscluster://...``. Robots spread over every shard, their maps complete and in order,
no CROSSSLOT error, the caps enforced, a shard that lost its data detected for its robots alone,
and a primary killed (SIGKILL) mid-load: its replica takes over, requests in flight answer 503
``store_unavailable``, then the robots are served again, with 0 acknowledged nodes lost (a save
waits for the replica's copy before the node is answered). Also: cluster store URLs parsed, a wrong
one or an unreachable cluster at start refused in one line.

``make cluster-test`` runs this file alone."""

from __future__ import annotations

import shutil
import subprocess
import sys
import threading
import time

import httpx
import pytest
import redis as redis_lib

import requires
from conftest import REDIS_HOW, need_redis_binary
from scenepolicy.clients.sample_images import candidates
from scenepolicy.clients.local_cluster import LocalCluster
from scenepolicy.service.settings import Settings
from scenepolicy.service.store import make_store
from scenepolicy.service.store.cluster_store import cluster_nodes, key_slot

IMAGES = candidates(n_noise=6)
PNG = {"Content-Type": "image/png"}


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    need_redis_binary()
    requires.tool(shutil.which("redis-cli"), "redis-cli", REDIS_HOW)
    with LocalCluster(tmp_path_factory.mktemp("cluster")) as c:
        yield c


def shard_clients(cluster) -> dict[int, redis_lib.Redis]:
    return {p: redis_lib.Redis(host="127.0.0.1", port=p) for p in cluster.primary_ports()}


def send_node(c: httpx.Client, robot: str, n: int, session_id: str | None = None) -> httpx.Response:
    params = {"node_id": f"n{n}", "abandon_pending": "true"}
    if session_id:
        params["session_id"] = session_id
    return c.post(f"/v1/robots/{robot}/nodes", params=params, content=IMAGES[n % len(IMAGES)], headers=PNG)


def test_store_urls_name_the_cluster_nodes_or_the_part_that_is_wrong(tmp_path):
    url = "redisclusters://user:p%40ss@10.0.0.1:7000,[::1]:7001"
    assert cluster_nodes(url) == ([("10.0.0.1", 7000), ("::1", 7001)], {"ssl": True, "username": "user", "password": "p@ss"})
    assert Settings(store="rediscluster://a:1,b:2").store == "rediscluster://a:1,b:2"
    with pytest.raises(ValueError, match="'b' is not HOST:PORT"):
        Settings(store="rediscluster://a:1,b")
    with pytest.raises(ValueError, match="rediscluster://HOST:PORT"):
        Settings(store="cluster://a:1")
    # the command line: one line naming the flag, exit 2, no traceback
    r = subprocess.run([sys.executable, "-m", "scenepolicy.cli", "serve", "--bundle", str(tmp_path), "--store",
                        "rediscluster://a:1,b"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "not HOST:PORT" in r.stderr, r.stderr


def test_a_cluster_unreachable_at_start_is_one_line_and_exit_2(shared_bundle):
    r = subprocess.run([sys.executable, "-m", "scenepolicy.cli", "serve", "--bundle", str(shared_bundle), "--port", "0",
                        "--store", "rediscluster://127.0.0.1:1"], capture_output=True, text=True, timeout=120)
    last = r.stderr.strip().splitlines()[-1]
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert last.startswith("scenepolicy serve: cannot reach the Redis Cluster at rediscluster://127.0.0.1:1"), last


def test_robots_spread_over_every_shard_with_maps_complete_and_in_order(cluster, serve, shared_bundle):
    server = serve(shared_bundle, store=cluster.url, args=("--store-prefix", "spread:"))
    robots = [f"spread-{i}" for i in range(12)]
    with httpx.Client(base_url=server.url, timeout=30) as c:
        for n in range(4):
            for rid in robots:
                r = send_node(c, rid, n)
                assert r.status_code == 200, r.text
        for rid in robots:
            m = c.get(f"/v1/robots/{rid}/map")
            assert m.status_code == 200, m.text
            assert [node["node_id"] for node in m.json()["nodes"]] == ["n0", "n1", "n2", "n3"]
    holders = {port: sum(1 for _ in r.scan_iter(match="spread:st:*")) for port, r in shard_clients(cluster).items()}
    assert len(holders) == 3 and all(n > 0 for n in holders.values()), holders
    assert sum(holders.values()) == len(robots)
    assert "CROSSSLOT" not in server.log_tail(100_000) and "Traceback" not in server.log_tail(100_000)


def test_caps_are_enforced(cluster, serve, shared_bundle):
    server = serve(shared_bundle, store=cluster.url, args=("--store-prefix", "caps:", "--max-sessions", "3"))
    with httpx.Client(base_url=server.url, timeout=30) as c:
        for i in range(3):
            assert send_node(c, f"cap-{i}", 0).status_code == 200
        full = send_node(c, "cap-3", 0)
        assert full.status_code == 503 and full.json()["error"] == "session_limit" and full.headers["Retry-After"]
        assert send_node(c, "cap-0", 1).status_code == 200  # a live session goes on
        assert c.delete("/v1/robots/cap-1").status_code == 200
        time.sleep(2.1)  # the next periodic count sees the deleted session gone
        assert send_node(c, "cap-3", 0).status_code == 200
    store = make_store(Settings(bundle=shared_bundle, store=cluster.url, store_prefix="perkey:", max_sessions=100,
                                max_sessions_per_key=2))
    try:
        for rid in ("k-0", "k-1"):
            with store.transaction(rid) as txn:
                store.check_capacity(rid, "owner-a")
                txn.save(b"state", session_id="s", owner="owner-a")
        with pytest.raises(Exception) as e:
            store.check_capacity("k-2", "owner-a")
        assert getattr(e.value, "code", None) == "session_limit" and "API key" in str(e.value)
        store.check_capacity("k-2", "owner-b")  # another key has room
    finally:
        store.close()


def test_a_shard_that_lost_its_data_is_detected_for_its_robots_alone(cluster, serve, shared_bundle):
    server = serve(shared_bundle, store=cluster.url, args=("--store-prefix", "lost:"))
    robots = [f"lost-{i}" for i in range(9)]
    with httpx.Client(base_url=server.url, timeout=30) as c:
        sessions = {rid: send_node(c, rid, 0).json()["session_id"] for rid in robots}
        victim = cluster.primary_of_slot(key_slot(robots[0]))
        redis_lib.Redis(host="127.0.0.1", port=victim).flushall()  # what a restart without persistence leaves
        on_victim = {rid for rid in robots if cluster.primary_of_slot(key_slot(rid)) == victim}
        for rid in robots:
            r = send_node(c, rid, 1, session_id=sessions[rid])
            if rid in on_victim:
                assert r.status_code == 410 and r.json()["error"] == "session_lost", r.text
            else:
                assert r.status_code == 200, r.text
        assert len(on_victim) < len(robots)
        lost = [line for line in c.get("/metrics").text.splitlines() if line.startswith("scenepolicy_store_data_lost_total")]
        assert lost and float(lost[0].split()[-1]) >= 1, lost


def test_a_primary_killed_mid_load_loses_no_acknowledged_node(cluster, serve, shared_bundle):
    server = serve(shared_bundle, store=cluster.url, args=("--store-prefix", "fail:", "--redis-retries", "1"))
    robots = [f"fail-{i}" for i in range(6)]
    acknowledged: dict[str, list[str]] = {rid: [] for rid in robots}
    last_status: dict[str, str] = {}
    errors: list[tuple[int, str]] = []
    served_after: dict[str, int] = {rid: 0 for rid in robots}
    promoted = threading.Event()
    stop = threading.Event()

    def robot(rid: str) -> None:
        with httpx.Client(base_url=server.url, timeout=30) as c:
            n = 0
            while not stop.is_set():
                r = send_node(c, rid, n)
                if r.status_code == 200:
                    acknowledged[rid].append(f"n{n}")
                    last_status[rid] = r.json()["status"]
                    n += 1
                    if promoted.is_set():
                        served_after[rid] += 1
                else:
                    errors.append((r.status_code, r.json().get("error")))
                    time.sleep(0.1)  # then the same node again, as a client retries

    threads = [threading.Thread(target=robot, args=(rid,)) for rid in robots]
    for t in threads:
        t.start()
    try:
        time.sleep(2.0)
        slot = key_slot(robots[0])
        victim = cluster.primary_of_slot(slot)
        acked_before_kill = len(acknowledged[robots[0]])  # robots[0] is on the shard killed
        cluster.kill(victim)
        new_primary = cluster.wait_promoted(slot, victim, timeout=30)
        promoted.set()
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and min(served_after.values()) < 3:
            time.sleep(0.2)
    finally:
        stop.set()
        for t in threads:
            t.join(30)
    assert new_primary != victim and acked_before_kill > 0
    assert min(served_after.values()) >= 3, served_after  # every robot served again after the failover
    kinds = {code for _, code in errors}
    # store_outcome_unknown: Redis did not say whether a save ran; the same request again is answered
    assert ("store_unavailable" in kinds) and kinds <= {"store_unavailable", "robot_busy", "store_outcome_unknown"}, errors
    assert all(status == 503 for status, _ in errors), errors
    with httpx.Client(base_url=server.url, timeout=30) as c:
        for rid in robots:
            m = c.get(f"/v1/robots/{rid}/map")
            assert m.status_code == 200, m.text
            # a node that awaits its view is in the session, not yet in the map: the next node labels it
            want = acknowledged[rid][:-1] if last_status[rid] == "awaiting_view" else acknowledged[rid]
            assert [node["node_id"] for node in m.json()["nodes"]] == want, rid
    assert "CROSSSLOT" not in server.log_tail(200_000) and "Traceback" not in server.log_tail(200_000)
