"""The starter every test, the demo, the soak and the benchmark use (scenepolicy.clients.local_server):
ready means /readyz says ready, a server that dies at start is reported with its log, a restart
keeps the port, and the redis-server beside it answers, flushes and restarts with its data."""

from __future__ import annotations

import httpx
import pytest

from scenepolicy.clients.local_server import RedisServer, ServerProcess, free_port


def test_a_server_that_exits_at_start_is_reported_with_its_log(tmp_path):
    server = ServerProcess(tmp_path / "no-bundle", tmp_path / "logs")
    with pytest.raises(RuntimeError, match=r"exited with status 2 before it was ready") as e:
        server.start()
    assert "bundle folder not found" in str(e.value)  # the tail of the server's own log


def test_ready_restarts_on_the_same_port(shared_bundle, serve):
    server = serve(shared_bundle)
    url = server.url
    assert server.ready() and httpx.get(url + "/readyz").json()["ready"] is True
    server.stop(kill=True)
    assert not server.ready()
    server.start()
    assert server.url == url and server.ready() and server.starts == 2
    assert server.log_path.name == f"server-{server.port}-2.log" and server.log_path.is_file()


def test_nothing_listens_on_a_free_port():
    with pytest.raises(httpx.ConnectError):
        httpx.get(f"http://127.0.0.1:{free_port()}/readyz", timeout=2)


def test_redis_flushes_and_keeps_its_data_over_a_restart_with_aof(need_redis, tmp_path):
    import redis as redis_lib

    with RedisServer(tmp_path, aof=True) as rs:
        r = redis_lib.Redis.from_url(rs.url)
        r.set("a", "1")
        rs.kill()
        rs.start()  # same port, data from the append-only file
        r = redis_lib.Redis.from_url(rs.url)
        assert r.get("a") == b"1"
        rs.flush()
        assert r.get("a") is None
