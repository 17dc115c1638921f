"""The service over real HTTP (uvicorn on free ports, started through `scenepolicy serve`),
Redis-backed sessions shared by two server processes, Redis outages, the evaluation harness's
walk reproduced node by node, a corrupt bundle refused at start, and no torch in the server."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from scenepolicy.clients.sample_images import candidates
from scenepolicy.actions import ACTIONS
from scenepolicy.bundle import BundleError, load_bundle, write_manifest
from scenepolicy.clients.local_server import RedisServer, ServerProcess, free_port
from scenepolicy.service.app import create_app
from scenepolicy.service.settings import Settings

ROOT = Path(__file__).resolve().parent.parent
IMAGES = candidates(n_noise=8)


def node(server: ServerProcess, robot, img, **fields) -> httpx.Response:
    data = {"robot_id": robot, **{k: str(v).lower() if isinstance(v, bool) else str(v) for k, v in fields.items()}}
    return httpx.post(server.url + "/v1/node", data=data, files={"image": ("i.jpg", img, "image/jpeg")}, timeout=10)


def view(server: ServerProcess, robot, node_id, img) -> httpx.Response:
    return httpx.post(f"{server.url}/v1/node/{node_id}/view", params={"robot_id": robot}, content=img,
                      headers={"content-type": "image/jpeg"}, timeout=10)


def get(server: ServerProcess, path: str) -> httpx.Response:
    return httpx.get(server.url + path, timeout=10)


@pytest.fixture(scope="module")
def redis_pair(redis_server, shared_bundle, tmp_path_factory):
    redis_server.flush()
    with ServerProcess(shared_bundle, tmp_path_factory.mktemp("logs"), store=redis_server.url) as a, \
            ServerProcess(shared_bundle, tmp_path_factory.mktemp("logs"), store=redis_server.url) as b:
        yield a, b


def test_redis_sessions_shared_by_two_processes(redis_pair):
    a, b = redis_pair
    robot = "shared-1"
    first = node(a, robot, IMAGES[0], node_id="n1").json()
    if first["status"] == "awaiting_view":
        assert view(b, robot, "n1", IMAGES[1]).status_code == 200  # the other process knows the pending node
    r = node(b, robot, IMAGES[2], node_id="n2")
    assert r.status_code == 200 and r.json()["first_node"] is False and r.json()["index"] == 2
    replay = node(a, robot, IMAGES[2], node_id="n2")  # idempotent across processes
    assert replay.json() == r.json() and replay.headers["Idempotent-Replay"] == "true"
    if r.json()["status"] == "awaiting_view":
        assert node(a, robot, IMAGES[3], node_id="n3").json()["error"] == "view_pending"
        assert view(a, robot, "n2", IMAGES[3]).status_code == 200
    ma, mb = get(a, f"/v1/robots/{robot}/map").json(), get(b, f"/v1/robots/{robot}/map").json()
    assert ma == mb and [n["node_id"] for n in ma["nodes"]] == ["n1", "n2"]
    assert ma["edges"] == [{"source": "n1", "target": "n2", "path": 0}]
    assert "scenepolicy_active_sessions" in get(a, "/metrics").text


def test_redis_concurrent_requests_across_processes_are_serialised(redis_pair):
    servers = redis_pair
    robot = "shared-conc"

    def send(i):
        return node(servers[i % 2], robot, IMAGES[i], node_id=f"c{i}", abandon_pending=True)

    with ThreadPoolExecutor(8) as ex:
        rs = list(ex.map(send, range(8)))
    assert all(r.status_code == 200 for r in rs), [r.text for r in rs]
    assert sorted(r.json()["index"] for r in rs) == list(range(1, 9))
    m = get(servers[0], f"/v1/robots/{robot}/map").json()
    ids = [n["node_id"] for n in m["nodes"]] + ([m["pending"]["node_id"]] if m["pending"] else [])
    assert sorted(ids) == sorted(f"c{i}" for i in range(8))
    assert len(m["edges"]) == len(m["nodes"]) - 1


def test_redis_ttl_cap_and_delete(redis_server, shared_bundle):
    s = Settings(bundle=shared_bundle, store=redis_server.url, store_prefix="ttltest:", ttl_s=0.4, max_sessions=2,
                 retry_after_s=5)
    with TestClient(create_app(s)) as c:
        def post(robot, img, **f):
            return c.post("/v1/node", data={"robot_id": robot, **f}, files={"image": ("i", img)})
        assert post("t1", IMAGES[0]).status_code == 200
        assert post("t2", IMAGES[0]).status_code == 200
        r = post("t3", IMAGES[0])
        assert r.status_code == 503 and r.json()["error"] == "session_limit" and r.headers["Retry-After"] == "5"
        time.sleep(0.6)
        r = post("t1", IMAGES[1])
        assert r.status_code == 410 and r.json()["error"] == "session_expired"
        assert post("t3", IMAGES[0]).status_code == 200  # expired sessions free their slots
        assert post("t1", IMAGES[1], new_path="true").json()["index"] == 1
        assert c.delete("/v1/robots/t1").json()["deleted"] is True
        assert c.get("/v1/robots/t1/map").json()["error"] == "unknown_robot"
        assert "scenepolicy_session_evictions_total 2.0" in c.get("/metrics").text


def test_redis_down_answers_503_quickly(tmp_path, shared_bundle, redis_server):
    own = RedisServer(tmp_path).start()
    try:
        with TestClient(create_app(Settings(bundle=shared_bundle, store=own.url))) as c:
            def post():
                return c.post("/v1/node", data={"robot_id": "down"}, files={"image": ("i", IMAGES[0])})
            assert post().status_code == 200
            own.stop()
            t0 = time.monotonic()
            r = post()
            took = time.monotonic() - t0
            assert r.status_code == 503 and r.json()["error"] == "store_unavailable" and took < 2.0, took
            t0 = time.monotonic()
            rz = c.get("/readyz")
            assert rz.status_code == 503 and rz.json()["store_ok"] is False and time.monotonic() - t0 < 2.0
            assert c.get("/v1/robots/down/map").status_code == 503
            assert c.get("/healthz").status_code == 200
    finally:
        own.stop()


# ---- the evaluation harness's walk, node by node, through real HTTP -----------------------------

@pytest.fixture(scope="module")
def home(tmp_path_factory):
    from avd_fixture import write_avd_folder
    from scenepolicy.data.avd import load_home

    root = write_avd_folder(tmp_path_factory.mktemp("home"), n_points=9, rooms=("kitchen", "living_room", "bedroom"),
                            image_size=24, seed=3)
    return load_home(root)


@pytest.mark.parametrize("kind", ["shared_backbone", "two_input"])
def test_whole_paths_equal_the_evaluation_harness(kind, home, shared_bundle, two_input_bundle, serve):
    from scenepolicy.training.onnx_models import OrtClassifier, OrtPolicy, home_arrays_for
    from scenepolicy.data.paths import generate_paths
    from scenepolicy.training.paper.walk import rotated_ref, walk_path

    bundle_dir = shared_bundle if kind == "shared_backbone" else two_input_bundle
    bundle = load_bundle(bundle_dir)
    clf, pol = OrtClassifier(bundle), OrtPolicy(bundle)
    arrays = home_arrays_for(home, clf, pol, None)
    fn = pol.policy_fn(home, bundle.input_spec)
    paths = generate_paths(home, 3, seed=1, min_nodes=5, max_nodes=8)
    server = serve(bundle_dir)
    seen = set()
    for p_i, path in enumerate(paths):
        records = walk_path(home, path, arrays, fn, bundle.labelling, keep_q=True)
        for t, (ref, rec) in enumerate(zip(path, records)):
            img = home.image_path(tuple(ref)).read_bytes()
            r = node(server, "walker", img, node_id=f"p{p_i}-{t}", new_path=t == 0)
            assert r.status_code == 200, r.text
            j = r.json()
            assert j["action"] == ACTIONS[rec.action], (p_i, t)
            assert j["q"] == pytest.approx(list(rec.q), rel=1e-4, abs=1e-5), (p_i, t)
            seen.add(j["decision"])
            if j["status"] == "awaiting_view":
                v = rotated_ref(tuple(ref), rec.action)
                j = view(server, "walker", j["node_id"], home.image_path(v).read_bytes()).json()
            assert j["label"] == bundle.labels[rec.label], (p_i, t)
            assert j["q"] == pytest.approx(list(rec.q), rel=1e-4, abs=1e-5)
            assert j["score"] == pytest.approx(rec.score, rel=1e-4, abs=1e-5)
            assert list(j["probs"].values()) == pytest.approx(list(rec.belief), rel=1e-4, abs=1e-5)
            assert j["recognized"] == (not rec.inherited) and j["classifier_runs"] == rec.n_classifier_runs
    m = get(server, "/v1/robots/walker/map").json()
    assert len(m["nodes"]) == sum(len(p) for p in paths)
    assert len(m["edges"]) == sum(len(p) - 1 for p in paths)
    assert len(seen) >= 2, seen


# ---- start-up failures and the torch-free server ----------------------------------------------

def test_corrupt_bundle_refused_at_start(shared_bundle, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(shared_bundle, bad)
    m = json.loads((bad / "manifest.json").read_text())
    graph = bad / m["graphs"]["policy_head"]["file"]
    graph.write_bytes(graph.read_bytes()[:-10] + b"0123456789")
    with pytest.raises(BundleError, match="sha256 mismatch"):
        create_app(Settings(bundle=bad))
    r = subprocess.run([sys.executable, "-m", "scenepolicy.cli", "serve", "--bundle", str(bad), "--port", str(free_port())],
                       cwd=ROOT, capture_output=True, text=True, timeout=60, env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert r.returncode == 2 and "sha256 mismatch" in r.stderr and "Traceback" not in r.stderr
    graph.write_bytes(b"not an onnx graph at all")
    write_manifest(bad, {k: v for k, v in m.items() if k not in ("format_version", "actions")})
    with pytest.raises(BundleError, match="ONNX Runtime cannot load graph 'policy_head'"):
        create_app(Settings(bundle=bad))
    r = subprocess.run([sys.executable, "-m", "scenepolicy.cli", "serve", "--bundle", str(tmp_path / "missing")],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "bundle folder not found" in r.stderr


def test_workers_need_redis(shared_bundle):
    r = subprocess.run([sys.executable, "-m", "scenepolicy.cli", "serve", "--bundle", str(shared_bundle), "--workers", "2"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "needs --store redis://" in r.stderr


def test_server_never_imports_torch(shared_bundle):
    code = f"""
import sys
sys.modules['torch'] = None  # any `import torch` now raises ImportError
from fastapi.testclient import TestClient
from scenepolicy.service.app import create_app
from scenepolicy.service.settings import Settings
import io, numpy as np
from PIL import Image
buf = io.BytesIO(); Image.fromarray(np.full((20, 20, 3), 50, np.uint8)).save(buf, 'PNG')
with TestClient(create_app(Settings(bundle={str(shared_bundle)!r}))) as c:
    r = c.post('/v1/node', data={{'robot_id': 'nt'}}, files={{'image': ('i', buf.getvalue())}})
    assert r.status_code == 200, r.text
    assert c.get('/v1/robots/nt/map').status_code == 200
assert sys.modules['torch'] is None
print('ok')
"""
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60,
                       env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert r.returncode == 0 and r.stdout.strip().endswith("ok"), r.stderr[-2000:]


def test_body_limit_before_reading(shared_bundle, serve):
    """Over real HTTP: a huge Content-Length is refused with 413 without sending the body."""
    server = serve(shared_bundle, env={"SCENEPOLICY_MAX_BODY_BYTES": "100000"})
    try:
        import socket
        with socket.create_connection(("127.0.0.1", server.port), timeout=5) as s:
            s.sendall(b"POST /v1/node?robot_id=big HTTP/1.1\r\nHost: x\r\nContent-Type: image/jpeg\r\n"
                      b"Content-Length: 900000000\r\n\r\n\xff\xd8\xff")
            head = b""
            while b"body_too_large" not in head:  # headers and body may arrive in separate packets
                chunk = s.recv(4096)
                if not chunk:
                    break
                head += chunk
            head = head.decode()
        assert head.startswith("HTTP/1.1 413") and "body_too_large" in head
        r = httpx.post(server.url + "/v1/node", params={"robot_id": "big"}, content=b"\xff\xd8\xff" + bytes(200_000),
                       headers={"content-type": "image/jpeg"}, timeout=10)
        assert r.status_code == 413 and r.json()["error"] == "body_too_large"
        assert get(server, "/v1/robots/big/map").json()["error"] == "unknown_robot"
    finally:
        server.stop()
    # SIGTERM -> uvicorn drains and the process exits 0 within the wait, not killed (-9)
    assert server.proc.returncode == 0


def test_sigterm_ends_serve_with_exit_0(shared_bundle, serve):
    """A stop is a clean exit, 0, whether the process is a container's PID 1 or not. Uvicorn restores the
    handler it found and raises SIGTERM again after draining: with the default action a process that is not
    PID 1 died of the signal (-15), and PID 1 under qemu-user emulation hung at that point."""
    server = serve(shared_bundle)
    assert httpx.get(server.url + "/healthz", timeout=10).status_code == 200
    server.stop()
    assert server.proc.returncode == 0, server.log_tail()
