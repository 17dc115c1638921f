"""The no-model bench routes (service/routes/bench_echo.py) on a real server: absent unless
``--bench-endpoints`` is given; with it, each parses its request as its frame route does (the same
refusals, code for code) and answers the fixed body without touching a session."""

from __future__ import annotations

import httpx
import pytest

from sample_images import candidates
from scenepolicy.service.routes.bench_echo import FIXED_BODY

IMAGE = candidates(n_noise=1)[0]


def post(server, route: str, fields: dict | None = None, image: bytes | None = IMAGE, **kw) -> httpx.Response:
    files = {"image": ("i.jpg", image, "image/jpeg")} if image is not None else None
    return httpx.post(server.url + route, data=fields, files=files, timeout=10, **kw)


@pytest.fixture(scope="module")
def bench_server(shared_bundle, tmp_path_factory):
    from scenepolicy.clients.local_server import ServerProcess

    with ServerProcess(shared_bundle, tmp_path_factory.mktemp("logs"), args=("--bench-endpoints",)) as s:
        yield s


def test_the_bench_routes_are_off_by_default(server):
    assert post(server, "/v1/bench/node", {"robot_id": "r1"}).status_code == 404
    assert post(server, "/v1/bench/node/n1/view", {"robot_id": "r1"}).status_code == 404


def test_a_good_request_gets_the_fixed_body_and_no_session(bench_server):
    r = post(bench_server, "/v1/bench/node", {"robot_id": "echo-1", "node_id": "n0", "pose": "1.0,2.0,30", "new_path": "true"})
    assert r.status_code == 200 and r.content == FIXED_BODY
    assert post(bench_server, "/v1/bench/node/n0/view", {"robot_id": "echo-1"}).content == FIXED_BODY
    raw = httpx.post(bench_server.url + "/v1/bench/robots/echo-1/nodes", params={"node_id": "n1"}, content=IMAGE,
                     headers={"content-type": "image/jpeg"}, timeout=10)
    assert raw.status_code == 200 and raw.content == FIXED_BODY
    assert httpx.get(bench_server.url + "/v1/robots/echo-1/map", timeout=10).status_code == 404  # no session was made


BAD_NODES = [
    ({"robot_id": "bad id!"}, IMAGE),
    ({}, IMAGE),
    ({"robot_id": "r1", "pose": "1,2"}, IMAGE),
    ({"robot_id": "r1", "new_path": "maybe"}, IMAGE),
    ({"robot_id": "r1", "price": "11"}, IMAGE),
    ({"robot_id": "r1", "colour": "red"}, IMAGE),
    ({"robot_id": "r1"}, None),
]


@pytest.mark.parametrize("fields, image", BAD_NODES)
def test_a_bad_node_is_refused_as_the_node_route_refuses_it(bench_server, fields, image):
    real, echo = post(bench_server, "/v1/node", fields, image), post(bench_server, "/v1/bench/node", fields, image)
    assert real.status_code == echo.status_code >= 400 and echo.json()["error"] == real.json()["error"], (real.text, echo.text)


@pytest.mark.parametrize("fields", [{"robot_id": "r1", "pose": "1,2,3"}, {"robot_id": "bad id!"}, {}])
def test_a_bad_view_is_refused_as_the_view_route_refuses_it(bench_server, fields):
    real, echo = post(bench_server, "/v1/node/n1/view", fields), post(bench_server, "/v1/bench/node/n1/view", fields)
    assert real.status_code == echo.status_code >= 400 and echo.json()["error"] == real.json()["error"], (real.text, echo.text)
