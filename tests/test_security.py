"""Security over real HTTP (``scenepolicy serve`` on loopback): 401 without a key and 403 for
another key's robot on every route of the schema, malformed HTTP answered as JSON, short keys
refused at start, keys from a file, logs with robot and node ids but never image bytes."""

from __future__ import annotations

import base64
import json
import socket
import subprocess
import sys

import httpx
import pytest

from scenepolicy.clients.sample_images import candidates
from scenepolicy.clients.local_server import ServerProcess

IMAGES = candidates(n_noise=2)
KEY, NARROW = "wide-key-0123456789", "narrow-key-9876543210"


@pytest.fixture(scope="module")
def server(shared_bundle, tmp_path_factory):
    d = tmp_path_factory.mktemp("sec")
    keys = d / "keys.json"
    keys.write_text(json.dumps({KEY: "*", NARROW: ["mine-*"]}))
    with ServerProcess(shared_bundle, d / "logs", env={"SCENEPOLICY_KEYS_FILE": str(keys)},
                       args=("--log-level", "info")) as s:
        yield s


def _routes(url):
    spec = httpx.get(url + "/openapi.json", headers={"X-API-Key": KEY}).json()
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            yield method.upper(), path, bool(op.get("security"))


def _fill(path, robot="someone-else"):
    return path.replace("{robot_id}", robot).replace("{node_id}", "n1")


def test_every_route_needs_a_key_and_the_right_robot(server):
    routes = list(_routes(server.url))
    assert len(routes) >= 11
    for method, path, secured in routes:
        if path in ("/healthz", "/readyz"):
            assert not secured
            continue
        assert secured, path
        for headers in ({}, {"X-API-Key": "wrong-key-000000"}, {"Authorization": "Bearer nope-nope-nope"}):
            r = httpx.request(method, server.url + _fill(path), headers=headers, params={"robot_id": "someone-else"})
            assert r.status_code == 401 and r.json()["error"] == "unauthorized", (method, path, r.text)
            assert r.headers.get("WWW-Authenticate") == "Bearer"
        if "{robot_id}" in path or path.startswith("/v1/node"):
            kw = {"content": IMAGES[0], "headers": {"X-API-Key": NARROW, "content-type": "image/png"}}
            if method != "POST":
                kw = {"headers": {"X-API-Key": NARROW}}
            r = httpx.request(method, server.url + _fill(path), params={"robot_id": "someone-else"}, **kw)
            assert r.status_code == 403 and r.json()["error"] == "forbidden", (method, path, r.text)
    ok = httpx.post(server.url + "/v1/robots/mine-1/nodes", params={"node_id": "n1"}, content=IMAGES[0],
                    headers={"X-API-Key": NARROW, "content-type": "image/png"})
    assert ok.status_code == 200, ok.text


def test_malformed_http_is_answered_as_json(server):
    for cl in (b"abc", b"-1", b"5\r\nContent-Length: 6"):
        with socket.create_connection(("127.0.0.1", server.port), timeout=5) as s:
            s.sendall(b"POST /v1/node?robot_id=r HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\nContent-Length: "
                      + cl + b"\r\n\r\nabcde")
            data = b""
            while b"}" not in data:
                chunk = s.recv(4096)
                if not chunk:
                    break
                data += chunk
        head, _, body = data.partition(b"\r\n\r\n")
        assert head.startswith(b"HTTP/1.1 400") and b"application/json" in head, data
        assert json.loads(body)["error"] == "invalid_request"


def test_logs_carry_ids_never_image_bytes(server):
    img = IMAGES[1]
    r = httpx.post(server.url + "/v1/node", data={"robot_id": "log-robot-7", "node_id": "log-node-3"},
                   files={"image": ("i.png", img, "image/png")}, headers={"X-API-Key": KEY})
    assert r.status_code == 200
    bad = httpx.post(server.url + "/v1/node", data={"robot_id": "log-robot-7", "node_id": "log-node-4"},
                     files={"image": ("i.png", img[:40], "image/png")}, headers={"X-API-Key": KEY})
    assert bad.status_code == 422
    log = server.log_tail(200_000)
    assert "log-robot-7" in log and "log-node-3" in log
    assert "PNG" not in log.replace("image/png", "") and base64.b64encode(img[8:40]).decode()[:16] not in log
    assert repr(img[16:32])[2:-1] not in log


def _serve(bundle, *args, timeout=60):
    return subprocess.run([sys.executable, "-m", "scenepolicy.cli", "serve", "--bundle", str(bundle), "--port", "1",
                           *args], capture_output=True, text=True, timeout=timeout)


def test_short_api_keys_are_refused_at_start(shared_bundle, tmp_path):
    r = _serve(shared_bundle, "--api-key", "abcde")
    assert r.returncode == 2 and "at least 8 characters" in r.stderr, r.stderr[-500:]
    f = tmp_path / "keys.txt"
    f.write_text("# one key per line\nshort\n")
    r = _serve(shared_bundle, "--api-key-file", str(f))
    assert r.returncode == 2 and "at least 8 characters" in r.stderr, r.stderr[-500:]


def test_api_key_file(shared_bundle, tmp_path, serve):
    f = tmp_path / "keys.txt"
    f.write_text("# one key per line\nfile-key-abcdefgh\n")
    s = serve(shared_bundle, args=("--api-key-file", str(f)))
    assert httpx.get(s.url + "/v1/labels").status_code == 401
    assert httpx.get(s.url + "/v1/labels", headers={"X-API-Key": "file-key-abcdefgh"}).status_code == 200
    import os
    cmdline = open(f"/proc/{s.proc.pid}/cmdline", "rb").read() if os.path.exists(f"/proc/{s.proc.pid}/cmdline") else b""
    assert b"file-key-abcdefgh" not in cmdline


SIDE_ROUTES = ("/docs", "/redoc", "/openapi.json", "/docs/assets/swagger-ui-bundle.js", "/metrics")


def test_with_keys_the_documentation_and_the_metrics_need_a_key(server):
    for path in SIDE_ROUTES:
        r = httpx.get(server.url + path)
        assert r.status_code == 401 and r.json()["error"] == "unauthorized", (path, r.status_code)
        assert httpx.get(server.url + path, headers={"X-API-Key": "wrong-key-000000"}).status_code == 401
        assert httpx.get(server.url + path, headers={"X-API-Key": KEY}).status_code == 200, path
    for path in ("/healthz", "/readyz"):
        assert httpx.get(server.url + path).status_code == 200


def test_public_docs_and_a_metrics_key(shared_bundle, serve, tmp_path):
    keys = tmp_path / "keys.json"
    keys.write_text(json.dumps({KEY: "*"}))
    s = serve(shared_bundle, env={"SCENEPOLICY_KEYS_FILE": str(keys)},
              args=("--public-docs", "--metrics-key", "scraper-key-24680"))
    for path in SIDE_ROUTES[:-1]:
        assert httpx.get(s.url + path).status_code == 200, path
    assert httpx.get(s.url + "/metrics").status_code == 401
    assert httpx.get(s.url + "/metrics", headers={"Authorization": "Bearer scraper-key-24680"}).status_code == 200
    assert httpx.get(s.url + "/metrics", headers={"X-API-Key": KEY}).status_code == 200
    r = httpx.get(s.url + "/v1/labels", headers={"X-API-Key": "scraper-key-24680"})
    assert r.status_code == 401  # the scraper's key opens /metrics alone
