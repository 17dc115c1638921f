"""The Redis store's error paths against a real redis-server and a real ``scenepolicy serve``: a
script error leaves no lock behind, and a save whose reply was lost is never answered 503
``store_unavailable`` when it ran: it is answered 200 when Redis says it ran, 503
``store_outcome_unknown`` when Redis cannot say, and the same request again (same node id) is then
answered from the stored answer, the node in the map once. Replies are lost by a proxy between the
service and Redis (tests/reply_proxy.py): the commands still reach Redis."""

from __future__ import annotations

import hashlib
import time

import httpx
import pytest
import redis

from reply_proxy import ReplyProxy
from scenepolicy.clients.sample_images import candidates
from scenepolicy.service.store import redis_scripts

pytestmark = pytest.mark.usefixtures("need_redis")

IMAGES = candidates()
SAVE_SHA = hashlib.sha1(redis_scripts.SAVE.encode()).hexdigest().encode()


def _node(url: str, robot: str, i: int, timeout: float = 15) -> httpx.Response:
    return httpx.post(f"{url}/v1/robots/{robot}/nodes", params={"node_id": f"n{i}", "abandon_pending": "true"},
                      content=IMAGES[i % len(IMAGES)], headers={"content-type": "image/png"}, timeout=timeout)


def _map_ids(url: str, robot: str) -> list[str]:
    m = httpx.get(f"{url}/v1/robots/{robot}/map", timeout=10)
    assert m.status_code == 200, m.text
    body = m.json()
    return [n["node_id"] for n in body["nodes"]] + ([body["pending"]["node_id"]] if body["pending"] else [])


@pytest.fixture
def proxied(redis_server, shared_bundle, serve):
    redis_server.flush()
    proxy = ReplyProxy(redis_server.port)
    server = serve(shared_bundle, store=proxy.url)
    yield server, proxy, redis.Redis(port=redis_server.port)
    proxy.close()


def test_a_script_error_after_the_lock_was_taken_releases_it(proxied):
    server, _, r = proxied
    r.set("scenepolicy:st:wrong-type", b"a string where a hash belongs")  # READ's HGETALL fails after its SET NX
    got = _node(server.url, "wrong-type", 0)
    assert got.status_code == 500 and got.json()["error"] == "internal_error", got.text
    assert r.exists("scenepolicy:lock:wrong-type") == 0  # released at once, not after its 3 s lease
    r.delete("scenepolicy:st:wrong-type")
    assert _node(server.url, "wrong-type", 1).status_code == 200


def test_a_save_whose_reply_was_lost_but_ran_is_answered_200(proxied):
    server, proxy, _ = proxied
    assert _node(server.url, "lost-reply", 0).status_code == 200
    proxy.lose_replies_to(SAVE_SHA)  # every save's reply lost (the client library's retry too); they still run
    got = _node(server.url, "lost-reply", 1)
    proxy.lose_replies_to(None)
    assert proxy.seen >= 1
    assert got.status_code == 200, got.text  # Redis said it ran: never 503 for a saved node
    assert _map_ids(server.url, "lost-reply") == ["n0", "n1"]
    assert "Traceback" not in server.log_tail(100_000)


def test_a_save_whose_outcome_redis_cannot_tell_says_so_and_its_retry_is_a_replay(proxied):
    server, proxy, _ = proxied
    assert _node(server.url, "dark", 0).status_code == 200
    proxy.lose_replies_to(SAVE_SHA, blackout_s=4.0)  # then no reply at all for 4 s
    got = _node(server.url, "dark", 1)
    assert got.status_code == 503 and got.json()["error"] == "store_outcome_unknown", got.text
    assert got.headers.get("retry-after")
    proxy.lose_replies_to(None)
    time.sleep(max(0.0, 4.5 - 0.0))
    again = _node(server.url, "dark", 1)  # the same request, same node id, as the SDK retries it
    assert again.status_code == 200, again.text
    assert again.headers.get("idempotent-replay") == "true"  # it had been saved: answered from its stored answer
    assert _map_ids(server.url, "dark") == ["n0", "n1"]
