"""The SDK's deadlines and visible retries, against real servers: a ``scenepolicy serve`` with room
for one session (a second robot gets 503 session_limit with Retry-After 1), the shared tiny-bundle
server, a loopback socket that accepts and never answers, and a port nobody listens on.

Each call has a ``deadline`` (seconds, overall) on Client and AsyncClient alike; when it runs out
the call raises DeadlineExceeded saying how long it waited and on what. Every retry is logged on
the ``scenepolicy_client`` logger and passed to ``on_retry`` as a RetryEvent."""

from __future__ import annotations

import asyncio
import inspect
import logging
import math
import pickle
import re
import socket
import threading
import time
from typing import Any, Callable

import pytest

import scenepolicy_client as sc
from scenepolicy_client import AsyncClient, Client, DeadlineExceeded, RetryEvent, RetryPolicy, RotateRequest
from scenepolicy.clients.local_server import ServerProcess, free_port

LOGGER = "scenepolicy_client"


# --------------------------------------------------------------------------- servers


class SilentServer:
    """A TCP server on loopback that accepts every connection, reads what comes and never answers
    (a hung service)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(64)
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.conns: list[socket.socket] = []
        self.stopped = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def _serve(self) -> None:
        while not self.stopped.is_set():
            try:
                conn, _ = self.sock.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            self.conns.append(conn)

    def close(self) -> None:
        self.stopped.set()
        self.thread.join(5)
        for c in self.conns:
            c.close()
        self.sock.close()


@pytest.fixture(scope="module")
def silent():
    s = SilentServer()
    yield s
    s.close()


@pytest.fixture(scope="module")
def image(home) -> bytes:
    return home.image_path((0, 0)).read_bytes()


@pytest.fixture(scope="module")
def full_server(shared_bundle, tmp_path_factory, image):
    """A server with room for one live session, taken by robot "holder": any other robot's node
    gets 503 session_limit with Retry-After 1."""
    env = {"SCENEPOLICY_MAX_SESSIONS": "1", "SCENEPOLICY_RETRY_AFTER_S": "1"}
    s = ServerProcess(shared_bundle, tmp_path_factory.mktemp("logs"), env=env).start()
    with Client(s.url) as c:
        c.node("holder", image, new_path=True)
    yield s
    s.stop()


def call(kind: str, url: str, method: str, *args: Any, **kw: Any) -> Any:
    """Make one call on a Client (kind "sync") or an AsyncClient ("async") built with ``kw``'s
    client settings (keys of the constructor) and the rest as the method's keywords."""
    ctor = {k: kw.pop(k) for k in list(kw) if k in ("retry", "deadline", "timeout", "on_retry", "sleep")}
    if kind == "sync":
        with Client(url, **ctor) as c:
            return getattr(c, method)(*args, **kw)

    async def go() -> Any:
        async with AsyncClient(url, **ctor) as c:
            return await getattr(c, method)(*args, **kw)

    return asyncio.run(go())


def timed(fn: Callable[[], Any]) -> tuple[BaseException, float]:
    t0 = time.monotonic()
    with pytest.raises(BaseException) as e:
        fn()
    return e.value, time.monotonic() - t0


KINDS = ["sync", "async"]


# --------------------------------------------------------------------------- session_limit + Retry-After


@pytest.mark.parametrize("kind", KINDS)
def test_session_limit_retries_are_logged_and_hooked_until_the_deadline(kind, full_server, image, caplog):
    """Retry-After 1 s (under retry_after_max 3 s) is waited for, twice; the third wait would end
    past the 2.5 s deadline, so DeadlineExceeded comes at once, after about 2 s, naming the call,
    the wait and the last answer."""
    caplog.set_level(logging.WARNING, logger=LOGGER)
    events: list[RetryEvent] = []
    err, took = timed(lambda: call(kind, full_server.url, "node", f"second-{kind}", image, new_path=True,
                                   deadline=2.5, on_retry=events.append))
    assert isinstance(err, DeadlineExceeded) and isinstance(err, TimeoutError), err
    assert err.deadline == 2.5 and 2.0 <= err.elapsed < 2.5 and err.attempts == 3 and took < 3.5, took
    assert isinstance(err.last_error, sc.SessionLimit) and err.last_error.retry_after == 1.0
    assert err.retry_after == 1.0 and err.status is None and err.code == "deadline_exceeded"
    msg = str(err)
    assert msg.startswith("deadline_exceeded: POST /v1/node: deadline of 2.5 s exceeded after 2.")
    assert "503 session_limit, which would wait 1.00 s" in msg and "3 attempts" in msg

    assert [(e.attempt, e.wait_s, e.reason, e.status, e.retry_after, e.method, e.path, e.deadline_s)
            for e in events] == [(n, 1.0, "session_limit", 503, 1.0, "POST", "/v1/node", 2.5) for n in (1, 2)]
    assert all(isinstance(e.error, sc.SessionLimit) for e in events)
    assert events[0].elapsed_s < events[1].elapsed_s < 2.5
    records = [r for r in caplog.records if r.name == LOGGER]
    assert [r.levelno for r in records] == [logging.WARNING] * 2
    assert [r.retry_event for r in records] == events  # type: ignore[attr-defined]
    assert records[0].getMessage() == events[0].message()
    assert "POST /v1/node: 503 session_limit (Retry-After 1 s); retry 1 of 3 in 1.00 s" in records[0].getMessage()


@pytest.mark.parametrize("kind", KINDS)
def test_session_limit_deadline_shorter_than_retry_after_fails_at_once(kind, full_server, image):
    err, took = timed(lambda: call(kind, full_server.url, "node", f"third-{kind}", image, deadline=0.5))
    assert isinstance(err, DeadlineExceeded) and err.elapsed < 0.5 and took < 1.5 and err.attempts == 1
    assert isinstance(err.last_error, sc.SessionLimit)
    assert re.search(r"which would wait 1\.00 s with 0\.\d\d s left", str(err)), str(err)


def test_session_limit_retries_spent_raise_the_service_error(full_server, image):
    events: list[RetryEvent] = []
    err, took = timed(lambda: call("sync", full_server.url, "node", "fourth", image, deadline=None,
                                   retry=RetryPolicy(retries=1), on_retry=events.append))
    assert type(err) is sc.SessionLimit and err.retry_after == 1.0 and 1.0 <= took < 3.0
    assert [e.attempt for e in events] == [1]


def test_retry_after_over_retry_after_max_is_raised_at_once(full_server, image):
    events: list[RetryEvent] = []
    err, took = timed(lambda: call("sync", full_server.url, "node", "fifth", image,
                                   retry=RetryPolicy(retry_after_max=0.5), on_retry=events.append))
    assert type(err) is sc.SessionLimit and err.retry_after == 1.0 and took < 1.0 and events == []


@pytest.mark.parametrize("kind", KINDS)
def test_an_exception_in_the_hook_ends_the_call(kind, full_server, image):
    class Stop(Exception):
        pass

    seen: list[RetryEvent] = []

    def hook(event: RetryEvent) -> None:
        seen.append(event)
        raise Stop(event.reason)

    err, took = timed(lambda: call(kind, full_server.url, "node", f"sixth-{kind}", image, on_retry=hook))
    assert isinstance(err, Stop) and str(err) == "session_limit" and took < 1.0 and len(seen) == 1


def test_async_client_awaits_an_async_hook(full_server, image):
    seen: list[RetryEvent] = []

    async def hook(event: RetryEvent) -> None:
        await asyncio.sleep(0)
        seen.append(event)

    err, _ = timed(lambda: call("async", full_server.url, "node", "seventh", image, deadline=1.5, on_retry=hook))
    assert isinstance(err, DeadlineExceeded) and [e.attempt for e in seen] == [1]


@pytest.mark.parametrize("kind", KINDS)
def test_label_node_deadline_on_a_full_server(kind, full_server, image):
    turns: list[float] = []
    err, took = timed(lambda: call(kind, full_server.url, "label_node", f"eighth-{kind}", lambda: image,
                                   turns.append, node_id="n0", new_path=True, deadline=1.5))
    assert isinstance(err, DeadlineExceeded) and 1.0 <= err.elapsed < 1.5 and took < 2.5 and turns == []
    assert err.node_id == "n0" and not err.pending
    assert str(err).startswith(f"deadline_exceeded: label_node('eighth-{kind}', node 'n0'): deadline of 1.5 s")


# --------------------------------------------------------------------------- a hung server


@pytest.mark.parametrize("kind", KINDS)
def test_hung_server_deadline_cuts_the_attempt(kind, silent):
    """The attempt's read timeout (5 s by default) is cut to what is left of the deadline."""
    events: list[RetryEvent] = []
    err, took = timed(lambda: call(kind, silent.url, "labels", deadline=0.6, on_retry=events.append))
    assert isinstance(err, DeadlineExceeded) and 0.58 <= err.elapsed < 0.8 and took < 1.6, (err, took)
    assert err.attempts == 1 and events == [] and isinstance(err.last_error, sc.TransportError)
    assert "waiting on the answer to GET /v1/labels (read_timeout)" in str(err)


@pytest.mark.parametrize("kind", KINDS)
def test_hung_server_timeouts_are_retried_visibly(kind, silent, caplog):
    caplog.set_level(logging.WARNING, logger=LOGGER)
    events: list[RetryEvent] = []
    err, took = timed(lambda: call(kind, silent.url, "map", "r1", timeout=0.3, deadline=2.0,
                                   retry=RetryPolicy(retries=5, backoff=0.1, jitter=0.0), on_retry=events.append))
    assert isinstance(err, DeadlineExceeded) and err.elapsed < 2.2 and took < 3.0, (err, took)
    assert len(events) >= 2 and all(e.reason == "read_timeout" and e.status is None for e in events)
    assert [e.wait_s for e in events[:2]] == [0.1, 0.2] and [e.attempt for e in events] == list(range(1, len(events) + 1))
    assert all(e.method == "GET" and e.path == "/v1/robots/r1/map" for e in events)
    assert len([r for r in caplog.records if r.name == LOGGER]) == len(events)
    first = next(r for r in caplog.records if r.name == LOGGER)
    assert "GET /v1/robots/r1/map: read_timeout; retry 1 of 5 in 0.10 s" in first.getMessage()


@pytest.mark.slow
def test_defaults_tell_the_caller_within_a_few_seconds(silent, caplog):
    """With every setting at its default, a hung server is reported by a retry event after one
    attempt's timeout (5 s) and the call ends at the 10 s deadline."""
    caplog.set_level(logging.WARNING, logger=LOGGER)
    t0 = time.monotonic()
    at: list[float] = []
    with Client(silent.url, on_retry=lambda e: at.append(time.monotonic() - t0)) as c:
        assert (c.deadline, c.retry.retries, c.retry.retry_after_max) == (sc.DEFAULT_DEADLINE, 3, 3.0) == (10.0, 3, 3.0)
        err, took = timed(c.labels)
    assert isinstance(err, DeadlineExceeded) and 9.98 <= err.elapsed < 10.5 and took < 11.5, took
    assert at and 4.95 <= at[0] < 6.0 and len([r for r in caplog.records if r.name == LOGGER]) == len(at)


@pytest.mark.parametrize("kind", KINDS)
def test_label_node_deadline_on_a_hung_server(kind, silent, image):
    err, took = timed(lambda: call(kind, silent.url, "label_node", "r1", lambda: image, lambda d: None,
                                   node_id="n5", deadline=0.5))
    assert isinstance(err, DeadlineExceeded) and 0.48 <= err.elapsed < 0.7 and took < 2.0
    assert err.node_id == "n5" and not err.pending
    assert "label_node('r1', node 'n5')" in str(err) and "the answer to POST /v1/node (read_timeout)" in str(err)


# --------------------------------------------------------------------------- label_node's own deadline


@pytest.mark.parametrize("kind", KINDS)
def test_label_node_deadline_counts_the_turn(kind, server, home):
    """The first node of a path rotates (tiny bundle, seed 8): a turn slower than the deadline ends
    label_node with the node pending; the robot's next node goes on with abandon_pending=True."""
    robot = f"slow-turner-{kind}"
    ref = (0, 0)

    def capture() -> bytes:
        return home.image_path(ref).read_bytes()

    def slow_rotate(deg: float) -> None:
        time.sleep(0.4)

    err, took = timed(lambda: call(kind, server.url, "label_node", robot, capture, slow_rotate, node_id="a",
                                   new_path=True, deadline=0.3))
    assert isinstance(err, DeadlineExceeded) and 0.4 <= err.elapsed < 1.0 and took < 2.0
    assert err.node_id == "a" and err.pending and err.attempts == 0
    assert "waiting on rotate(" in str(err) and "awaits its view" in str(err)
    with Client(server.url) as c:
        m = c.map(robot)
        assert m.pending is not None and m.pending.node_id == "a"
        done = c.label_node(robot, capture, lambda d: None, node_id="b", abandon_pending=True, deadline=5.0)
        assert done.abandoned is not None and done.abandoned.node_id == "a"
        assert c.map(robot, deadline=2.0).pending is None
        c.end(robot)


def test_label_node_within_its_deadline(server, home):
    ref = (2, 0)
    with Client(server.url, deadline=None) as c:
        got = c.label_node("in-time", lambda: home.image_path(ref).read_bytes(), lambda d: None, new_path=True,
                           deadline=5.0)
        assert got.done and got.label in c.labels()
        c.end("in-time")


# --------------------------------------------------------------------------- connection errors, settings


@pytest.mark.parametrize("kind", KINDS)
def test_connection_errors_are_retried_visibly(kind, caplog):
    caplog.set_level(logging.WARNING, logger=LOGGER)
    url = f"http://127.0.0.1:{free_port()}"  # nothing listens
    events: list[RetryEvent] = []
    slept: list[float] = []

    async def asleep(d: float) -> None:
        slept.append(d)

    err, _ = timed(lambda: call(kind, url, "health", on_retry=events.append,
                                retry=RetryPolicy(retries=2, backoff=0.1, jitter=0.0),
                                sleep=slept.append if kind == "sync" else asleep))
    assert type(err) is sc.TransportError and "3 attempt" in str(err)
    assert [(e.attempt, e.reason, e.wait_s, e.status) for e in events] == [(1, "connect_error", 0.1, None),
                                                                             (2, "connect_error", 0.2, None)]
    assert slept == [0.1, 0.2] and len([r for r in caplog.records if r.name == LOGGER]) == 2


def test_deadline_settings():
    for bad in (0, -1.0, math.nan):
        with pytest.raises(ValueError, match="deadline"):
            Client("http://127.0.0.1:1", deadline=bad)
    with Client("http://127.0.0.1:1", deadline=math.inf) as c:
        assert c.deadline is None
    with Client("http://127.0.0.1:1") as c:
        assert c.deadline == 10.0
        with pytest.raises(ValueError, match="deadline"):
            c.labels(deadline=0)


def test_sync_and_async_clients_have_the_same_signatures():
    """Every public method of Client exists on AsyncClient with the same parameters and defaults
    (the constructor differs only in what httpx needs: transport, limits, sleep)."""
    def params(fn: Any, drop: tuple[str, ...] = ()) -> list[tuple[str, Any, Any, Any]]:
        return [(p.name, p.kind, p.default, p.annotation) for p in inspect.signature(fn).parameters.values()
                if p.name not in drop]

    names = [n for n in vars(Client) if not n.startswith("_") and callable(getattr(Client, n))]
    assert {"node", "view", "map", "map_svg", "end", "labels", "health", "ready", "label_node"} <= set(names)
    for n in names:
        if n == "close":
            assert inspect.iscoroutinefunction(AsyncClient.aclose)
            continue
        assert inspect.iscoroutinefunction(getattr(AsyncClient, n)), n
        sync_p, async_p = params(getattr(Client, n)), params(getattr(AsyncClient, n))
        if n == "label_node":  # AsyncClient also takes coroutine functions
            sync_p, async_p = [p for p in sync_p if p[0] != "capture"], [p for p in async_p if p[0] != "capture"]
        assert sync_p == async_p, n
        if n not in ("wait_ready",):
            assert "deadline" in [p[0] for p in sync_p], n
    drop = ("transport", "limits", "sleep")
    assert params(Client.__init__, drop) == params(AsyncClient.__init__, drop)


def test_retry_event_and_deadline_exceeded_are_exported():
    assert {"DeadlineExceeded", "RetryEvent", "RetryPolicy", "SessionLimit"} <= set(sc.__all__)
    assert issubclass(DeadlineExceeded, sc.ScenePolicyError) and issubclass(DeadlineExceeded, TimeoutError)
    assert RotateRequest.model_fields["probs"].default is None


def test_errors_pickle_as_they_were_built():
    """Errors cross process boundaries (multiprocessing, executors) with message and fields."""
    last = sc.SessionLimit("full", code="session_limit", status=503, retry_after=1.0)
    for err in (DeadlineExceeded("GET /v1/labels", deadline=2.0, elapsed=2.01, waiting_on="x", attempts=2,
                                 last_error=last), last, sc.ViewPending({"pending": {"node_id": "a", "angle_deg": 30}})):
        back = pickle.loads(pickle.dumps(err))
        assert type(back) is type(err) and str(back) == str(err) and vars(back).keys() == vars(err).keys()
    assert back.pending is not None and back.pending.node_id == "a"
