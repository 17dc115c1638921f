"""One robot labelling its nodes through the service, on the SDK: the node's first frame, then
each view the service asks for, until the node is labelled. The replay (``scenepolicy replay``),
the load benchmark (bench/service_load.py), the fleet load (scripts/fleet_load.py) and the soak
(scripts/soak.py) all walk with it, under one retry policy (:data:`WALK_RETRY`). The node's
protocol is written once (``_node_steps``) and driven by ``walk_node`` on an ``AsyncClient``
(:func:`walker_client`) or ``walk_node_sync`` on a ``Client`` (:func:`walker_sync_client`, for
robots that are threads).

The robot "turns" by asking its ``look(hops)`` for the frame ``hops`` 30-degree steps clockwise
of the node's first frame (``look(0)`` is the first frame): a replay reads the rotated view of
the same scan point from the home's files. A lost session is handled as the SDK says: the node is
sent again with ``new_path=True``; a node whose pending view the service no longer knows is given
up (``NodeWalk.answer`` None) and said so (``NodeWalk.lost``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable, Generator

import httpx

from scenepolicy.actions import VIEW_STEP_DEG
from scenepolicy_client import (AsyncClient, Client, NotFound, RetryHook, RetryPolicy, RotateRequest,
                                ScenePolicyError, SessionExpired, SessionLost)

# The one retry policy of the walkers. Retried: connection errors, timeouts and 502/503/504 answers,
# each retry the same request (same node id, same image bytes: the service answers a repeat from
# what it stored). Waits: 0.1 s doubling up to 2 s (less up to 20% at random, so robots spread
# out); a Retry-After is waited for in full when it is at most 10 s, and a longer one (a full
# store's session_limit) is raised at once.
WALK_RETRY = RetryPolicy(retries=30, backoff=0.1, backoff_max=2.0, jitter=0.2, retry_after_max=10.0)
# patience without a count: retried until the call's deadline
UNTIL_DEADLINE = 1_000_000
# a node never asks for more views than this (the gated policy's limit is 3); a guard against a loop
MAX_VIEWS_PER_NODE = 8
# errors that say the robot's session is gone; the robot starts a new path
SESSION_GONE = (SessionLost, SessionExpired)

Look = Callable[[int], bytes]


def _settings(retries: int, patience: float | None, timeout: float, api_key: str | None,
              on_retry: RetryHook | None) -> dict:
    """What both walker clients are built with."""
    return {"api_key": api_key, "timeout": timeout, "deadline": patience, "retry": replace(WALK_RETRY, retries=retries),
            "on_retry": on_retry}


def walker_client(server: str, *, retries: int = WALK_RETRY.retries, patience: float | None = None,
                  timeout: float = 30.0, api_key: str | None = None,
                  transport: httpx.AsyncBaseTransport | None = None, limits: httpx.Limits | None = None,
                  on_retry: RetryHook | None = None) -> AsyncClient:
    """The SDK client every walker uses: :data:`WALK_RETRY` with ``retries`` retries, ``timeout``
    seconds per attempt, ``patience`` seconds per call with its retries (None: no deadline)."""
    return AsyncClient(server, transport=transport, limits=limits,
                       **_settings(retries, patience, timeout, api_key, on_retry))


def walker_sync_client(server: str, *, retries: int = WALK_RETRY.retries, patience: float | None = None,
                       timeout: float = 30.0, api_key: str | None = None,
                       on_retry: RetryHook | None = None) -> Client:
    """:func:`walker_client` for a robot that is a thread (synchronous HTTP costs the load
    generator less CPU than asyncio's, which matters beside a server on the same cores)."""
    return Client(server, **_settings(retries, patience, timeout, api_key, on_retry))


@dataclass
class Exchange:
    """One request of a node as the robot saw it: ``kind`` "node" or "view", the answer, and the
    client-side milliseconds it took (its retries included)."""

    kind: str
    ms: float
    answer: object


@dataclass
class NodeWalk:
    """One node walked: its last answer (``Inherit`` / ``Recognized``; None when the node was
    given up), every request, and the views sent (in hops clockwise of the first frame)."""

    node_id: str
    answer: object | None
    exchanges: list[Exchange] = field(default_factory=list)
    view_hops: list[int] = field(default_factory=list)
    lost: str | None = None  # the error code that said the session (or the pending node) was gone

    @property
    def session_gone(self) -> bool:
        """The service said the robot's session is gone: its next node starts a new path."""
        return self.lost in (SessionLost.code, SessionExpired.code)


@dataclass(frozen=True)
class _Ask:
    """One SDK call the walk needs next: ``kind`` is the method ("node" or "view")."""

    kind: str
    args: tuple
    kwargs: dict


def _node_steps(walk: NodeWalk, robot_id: str, look: Look, new_path: bool, pose: tuple[float, float, float] | None,
                abandon_pending: bool) -> Generator[_Ask, object, NodeWalk]:
    """The walk of one node, for either client: yields each call, is sent its answer (or thrown
    its error), returns the walk."""
    first = look(0)

    def node(as_new_path: bool) -> _Ask:
        return _Ask("node", (robot_id, first), {"node_id": walk.node_id, "new_path": as_new_path, "pose": pose,
                                                "abandon_pending": abandon_pending})

    try:
        answer = yield node(new_path)
    except SESSION_GONE as e:
        walk.lost = e.code
        answer = yield node(True)
    hops = 0
    for _ in range(MAX_VIEWS_PER_NODE):
        if not isinstance(answer, RotateRequest):
            walk.answer = answer
            return walk
        hops += answer.angle_deg // VIEW_STEP_DEG
        try:
            answer = yield _Ask("view", (robot_id, answer.node_id, look(hops)), {})
        except (*SESSION_GONE, NotFound) as e:  # the pending node went with the session
            walk.lost = e.code
            return walk
        walk.view_hops.append(hops)
    raise ScenePolicyError(f"node {walk.node_id} of robot {robot_id}: the service still asks for a view after "
                           f"{MAX_VIEWS_PER_NODE} views, expected a label", code="unexpected_answer")


class _Driver:
    """Feeds one node's steps with the answers (timed) or errors of the calls it asks for."""

    def __init__(self, robot_id: str, node_id: str, look: Look, new_path: bool,
                 pose: tuple[float, float, float] | None, abandon_pending: bool) -> None:
        self.walk = NodeWalk(node_id, None)
        self.steps = _node_steps(self.walk, robot_id, look, new_path, pose, abandon_pending)
        self.ask: _Ask | None = next(self.steps)
        self.t0 = 0.0

    def start(self) -> _Ask:
        assert self.ask is not None
        self.t0 = time.perf_counter()
        return self.ask

    def answered(self, answer: object) -> None:
        assert self.ask is not None
        self.walk.exchanges.append(Exchange(self.ask.kind, (time.perf_counter() - self.t0) * 1e3, answer))
        self._next(lambda: self.steps.send(answer))

    def failed(self, error: ScenePolicyError) -> None:
        self._next(lambda: self.steps.throw(error))

    def _next(self, step: Callable[[], _Ask]) -> None:
        try:
            self.ask = step()
        except StopIteration:
            self.ask = None


async def walk_node(client: AsyncClient, robot_id: str, node_id: str, look: Look, *, new_path: bool = False,
                    pose: tuple[float, float, float] | None = None, abandon_pending: bool = False) -> NodeWalk:
    """Label one node: send ``look(0)``, then ``look(hops)`` for each turn the service asks for.
    Errors other than a lost session or node are the SDK's typed errors, raised."""
    d = _Driver(robot_id, node_id, look, new_path, pose, abandon_pending)
    while d.ask is not None:
        ask = d.start()
        try:
            answer = await getattr(client, ask.kind)(*ask.args, **ask.kwargs)
        except ScenePolicyError as e:
            d.failed(e)
        else:
            d.answered(answer)
    return d.walk


def walk_node_sync(client: Client, robot_id: str, node_id: str, look: Look, *, new_path: bool = False,
                   pose: tuple[float, float, float] | None = None, abandon_pending: bool = False) -> NodeWalk:
    """:func:`walk_node` with the SDK's synchronous ``Client`` (a robot that is a thread)."""
    d = _Driver(robot_id, node_id, look, new_path, pose, abandon_pending)
    while d.ask is not None:
        ask = d.start()
        try:
            answer = getattr(client, ask.kind)(*ask.args, **ask.kwargs)
        except ScenePolicyError as e:
            d.failed(e)
        else:
            d.answered(answer)
    return d.walk


class WatchedTransport(httpx.AsyncHTTPTransport):
    """An HTTP transport that shows every answer (``on_answer(response, seconds)``, the body read)
    and every transport error (``on_error(exc)``) to the load tools that count them."""

    def __init__(self, on_answer: Callable[[httpx.Response, float], None],
                 on_error: Callable[[httpx.TransportError], None] = lambda exc: None, **kw) -> None:
        super().__init__(**kw)
        self.on_answer, self.on_error = on_answer, on_error

    async def handle_async_request(self, request: httpx.Request) -> httpx.Response:
        t0 = time.perf_counter()
        try:
            resp = await super().handle_async_request(request)
            await resp.aread()
        except httpx.TransportError as e:
            self.on_error(e)
            raise
        self.on_answer(resp, time.perf_counter() - t0)
        return resp


def error_code(resp: httpx.Response) -> str:
    """The service's error code of an answer ("non-json" when its body is not JSON)."""
    try:
        body = resp.json()
    except ValueError:
        return "non-json"
    return str(body.get("error", "?")) if isinstance(body, dict) else "?"
