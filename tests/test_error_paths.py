"""Error paths over real HTTP/1.1 (a real ``scenepolicy serve``, raw sockets on loopback): an answer
after which the server closes the connection says ``Connection: close``, so a keep-alive client
never sends its next request into a closed socket; every route parses numbers with one parser."""

from __future__ import annotations

import socket

import httpx
import pytest

from http_wire import read_response
from scenepolicy.clients.sample_images import candidates

IMAGE = candidates()[3]


def _request(sock: socket.socket, method: str, path: str, body: bytes = b"", headers: dict | None = None) -> None:
    lines = [f"{method} {path} HTTP/1.1", "Host: 127.0.0.1", f"Content-Length: {len(body)}"]
    lines += [f"{k}: {v}" for k, v in (headers or {}).items()]
    sock.sendall(("\r\n".join(lines) + "\r\n\r\n").encode() + body)


def _closed_by_server(sock: socket.socket, within_s: float = 2.0) -> bool:
    sock.settimeout(within_s)
    try:
        return sock.recv(1) == b""
    except ConnectionResetError:
        return True
    except socket.timeout:
        return False


def test_an_internal_error_says_connection_close_before_closing(redis_server, serve, shared_bundle):
    import redis

    redis_server.flush()
    server = serve(shared_bundle, store=redis_server.url)
    raw = redis.Redis.from_url(redis_server.url)
    raw.set("scenepolicy:st:broken", b"not a hash")  # the store's read fails with an error it has no answer for
    raw.close()
    with socket.create_connection(("127.0.0.1", server.port), timeout=10) as s:
        _request(s, "GET", "/healthz")
        assert read_response(s)[0] == 200  # a keep-alive connection
        _request(s, "GET", "/v1/robots/broken/map")
        status, headers, body = read_response(s)
        assert status == 500 and b"internal_error" in body
        assert headers.get("connection") == "close"
        assert _closed_by_server(s)
    assert "Exception in ASGI application" not in server.log_tail(100_000)


def test_an_answer_before_the_body_is_read_says_connection_close(tmp_path, serve, shared_bundle):
    keys = tmp_path / "keys.json"
    keys.write_text('{"key-of-robot-a": ["robot-a"]}')
    server = serve(shared_bundle, env={"SCENEPOLICY_KEYS_FILE": str(keys)})
    with socket.create_connection(("127.0.0.1", server.port), timeout=10) as s:
        # another robot's id in the path: 403 before the 1 MB body is read, and the connection closes
        head = (f"POST /v1/robots/robot-b/nodes HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\n"
                f"X-API-Key: key-of-robot-a\r\nContent-Length: {1 << 20}\r\n\r\n").encode()
        s.sendall(head + IMAGE)
        status, headers, body = read_response(s)
        assert (status, headers.get("connection")) == (403, "close") and b"forbidden" in body
        assert _closed_by_server(s)


@pytest.mark.parametrize("price", ["\u0663", "1_0", " 0x1", "\u00bd", "1e400"])
def test_every_route_refuses_the_same_numbers(server, price):
    with httpx.Client(base_url=server.url, timeout=10) as c:
        robot = f"num-{sum(map(ord, price))}"
        form = c.post("/v1/node", data={"robot_id": robot + "-form", "price": price},
                      files={"image": ("i.png", IMAGE, "image/png")})
        raw = c.post(f"/v1/robots/{robot}-raw/nodes", params={"price": price}, content=IMAGE,
                     headers={"content-type": "image/png"})
    assert (form.status_code, form.json()["error"]) == (422, "invalid_parameter"), form.text
    assert (raw.status_code, raw.json()["error"]) == (422, "invalid_parameter"), raw.text


@pytest.mark.parametrize("price", ["0.5", "1", "2e-1", ".25", "10"])
def test_every_route_takes_the_same_numbers(server, price):
    with httpx.Client(base_url=server.url, timeout=10) as c:
        form = c.post("/v1/node", data={"robot_id": f"ok-form-{price}", "price": price},
                      files={"image": ("i.png", IMAGE, "image/png")})
        raw = c.post(f"/v1/robots/ok-raw-{price}/nodes", params={"price": price}, content=IMAGE,
                     headers={"content-type": "image/png"})
    assert form.status_code == 200 and raw.status_code == 200, (form.text, raw.text)
