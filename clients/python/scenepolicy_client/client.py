"""The synchronous client (``Client``) and the asynchronous one (``AsyncClient``): same
constructor, same methods (the async ones are coroutines). What they share is ``BaseClient``
(settings, properties, each method's request and how its answer is read, and the protocol of
``label_node`` and ``wait_ready``); only sending, sleeping and calling back differ."""

from __future__ import annotations

import asyncio
import inspect
import time
from dataclasses import dataclass
from typing import Any, Awaitable, Callable, Generator, Generic, Mapping, TypeVar, Union, cast

import httpx

from scenepolicy_client._core import (DEFAULT_CONNECT_TIMEOUT, DEFAULT_DEADLINE, DEFAULT_MAX_IMAGE_BYTES, DEFAULT_TIMEOUT,
                                      DEFAULT_URL, Attempts, Core, Deadline, Request, RetryHook, RetryPolicy,
                                      cap_timeout, labels_of, new_node_id)
from scenepolicy_client.conventions import ConventionLike, get_convention
from scenepolicy_client.errors import ScenePolicyError
from scenepolicy_client.images import ImageLike
from scenepolicy_client.models import (Ended, Labelled, NodeMap, NodeResult, PoseLike, Ready, Recognized, RotateRequest,
                                      parse_answer)

__all__ = ["Client", "AsyncClient", "Capture", "Rotate", "AsyncCapture"]

# label_node's callbacks: capture() gives an image; rotate(angle) turns the robot in place (degrees,
# clockwise positive, an int, in the service convention; radians, counter-clockwise positive, with
# "rep103") and returns when done. AsyncClient also takes coroutine functions.
Capture = Callable[[], ImageLike]
Rotate = Callable[[float], object]
AsyncCapture = Callable[[], Union[ImageLike, Awaitable[ImageLike]]]

_DOC_ARGS = """
    Args:
        base_url: the service, e.g. ``http://edge-box:8000``.
        api_key: sent as the ``X-API-Key`` header (``api_key_header`` to change it).
        timeout: seconds per attempt (or an ``httpx.Timeout``), default 5; ``connect_timeout``
            for connecting, default 2.
        retry: a :class:`RetryPolicy` or a number of retries (0 = none); default 3 retries of
            connection errors, timeouts and 502/503/504 answers, with exponential backoff from
            0.25 s up to 2 s, and a ``Retry-After`` honoured up to 3 s (a longer one is raised at
            once, with ``.retry_after``).
        deadline: seconds one call may take in all, attempts and waits included (default 10;
            None for none); each method also takes ``deadline=``, and ``label_node``'s covers the
            whole node. Past it the call raises :class:`DeadlineExceeded`.
        on_retry: called with a :class:`RetryEvent` before each retry's wait (each retry is also
            logged on the ``scenepolicy_client`` logger at WARNING); an exception it raises ends
            the call. ``AsyncClient`` awaits it when it returns an awaitable.
        image_format: how PIL images / numpy arrays are encoded: ``"jpeg"`` (``jpeg_quality``) or
            lossless ``"png"``. Bytes and files are sent as they are.
        max_image_bytes: images over this size raise :class:`BodyTooLarge` before sending
            (default 8 MiB, the service's default limit; None to send anything).
        transport: an ``httpx`` transport (tests, proxies, unix sockets).
        sleep: how retries wait (``time.sleep`` / ``asyncio.sleep``).
        convention: how the robot's turns and poses are expressed: ``"service"`` (degrees,
            clockwise positive, as the service speaks) or ``"rep103"`` (ROS: radians,
            counter-clockwise positive), see :mod:`scenepolicy_client.conventions`.
            ``label_node``'s ``rotate`` callback and every ``pose=`` use it.
"""

# a node never asks for more views than this (the gated policy's limit is 3); a guard against a loop
MAX_VIEWS_PER_NODE = 8


T = TypeVar("T")


@dataclass(frozen=True)
class Call(Generic[T]):
    """One method's request and how its answer body becomes the method's result."""

    request: Request
    parse: Callable[[Any], T]


# label_node's protocol (``BaseClient._label_steps``) asks its driver for these, one at a time
@dataclass(frozen=True)
class _Capture:
    pass


@dataclass(frozen=True)
class _Rotate:
    angle: float  # in the client's convention


@dataclass(frozen=True)
class _Send:
    call: Call[Any]
    deadline: Deadline


_Step = Union[_Capture, _Rotate, _Send]


class BaseClient:
    """What :class:`Client` and :class:`AsyncClient` share: the settings (``Core``), the
    properties, every method's :class:`Call`, and the protocols of ``label_node`` and
    ``wait_ready``."""

    def __init__(self, base_url: str = DEFAULT_URL, *, api_key: str | None = None, api_key_header: str = "X-API-Key",
                 timeout: float | httpx.Timeout | None = DEFAULT_TIMEOUT,
                 connect_timeout: float | None = DEFAULT_CONNECT_TIMEOUT,
                 retry: RetryPolicy | int | None = None, deadline: float | None = DEFAULT_DEADLINE,
                 on_retry: RetryHook | None = None, image_format: str = "jpeg", jpeg_quality: int = 95,
                 headers: Mapping[str, str] | None = None, max_image_bytes: int | None = DEFAULT_MAX_IMAGE_BYTES,
                 convention: ConventionLike = "service") -> None:
        self._core = Core(base_url, api_key=api_key, api_key_header=api_key_header, timeout=timeout,
                          connect_timeout=connect_timeout, retry=retry, image_format=image_format,
                          jpeg_quality=jpeg_quality, headers=headers, max_image_bytes=max_image_bytes,
                          deadline=deadline, on_retry=on_retry)
        self.convention = get_convention(convention)

    def _http_settings(self) -> dict[str, Any]:
        """The ``httpx`` client's settings (either kind)."""
        return {"base_url": self._core.base_url, "headers": self._core.headers, "timeout": self._core.timeout}

    @property
    def base_url(self) -> str:
        return self._core.base_url

    @property
    def retry(self) -> RetryPolicy:
        return self._core.retry

    @property
    def deadline(self) -> float | None:
        """The default deadline of a call, seconds (None: none)."""
        return self._core.deadline

    # --- each method's request and answer ---

    def _node_call(self, robot_id: str, image: ImageLike, node_id: str | None, pose: PoseLike, new_path: bool,
                   abandon_pending: bool, price: float | None, turn_price: float | None,
                   unknown_below: float | None = None) -> Call[NodeResult]:
        pose = self.convention.pose_to_service(pose)
        req = self._core.node_request(robot_id, image, node_id, pose, new_path, abandon_pending, price, turn_price,
                                      unknown_below)
        return Call(req, parse_answer)

    def _view_call(self, robot_id: str, node_id: str, image: ImageLike) -> Call[Recognized | RotateRequest]:
        return Call(self._core.view_request(robot_id, node_id, image), _view_answer)

    def _map_call(self, robot_id: str) -> Call[NodeMap]:
        return Call(Request("GET", self._core.robot_path(robot_id, "/map")), NodeMap.model_validate)

    def _map_svg_call(self, robot_id: str) -> Call[str]:
        return Call(Request("GET", self._core.robot_path(robot_id, "/map.svg")), _text)

    def _end_call(self, robot_id: str) -> Call[Ended]:
        def ended(body: Any) -> Ended:
            if body is None:  # a retried DELETE whose first attempt went through
                return Ended(robot_id=robot_id, deleted=True, nodes=0)
            return Ended.model_validate(body)

        return Call(Request("DELETE", self._core.robot_path(robot_id), missing_ok_on_retry=True), ended)

    def _labels_call(self) -> Call[list[str]]:
        return Call(Request("GET", "/v1/labels"), labels_of)

    def _health_call(self) -> Call[dict[str, Any]]:
        return Call(Request("GET", "/healthz"), _json_object)

    def _ready_call(self) -> Call[Ready]:
        return Call(Request("GET", "/readyz", accept_status=(503,)), Ready.model_validate)

    # --- protocols: what to do next, the sending left to the client ---

    def _label_steps(self, robot_id: str, node_id: str | None, pose: PoseLike, new_path: bool, turn_back: bool,
                     abandon_pending: bool, price: float | None, turn_price: float | None,
                     deadline: float | None, unknown_below: float | None = None) -> Generator[_Step, Any, Labelled]:
        """``label_node``: yields what to do (capture, rotate, send a call) and is sent its result."""
        node_id = node_id or new_node_id()
        dl = _node_deadline(self._core, robot_id, node_id, deadline)
        image = yield _Capture()
        _check(dl, "capture()")
        answer = yield _Send(self._node_call(robot_id, image, node_id, pose, new_path, abandon_pending, price,
                                             turn_price, unknown_below), dl)
        turned = 0
        for _ in range(MAX_VIEWS_PER_NODE):
            if not isinstance(answer, RotateRequest):
                break
            dl.pending = True
            turn = self.convention.turn(answer.angle_deg)
            yield _Rotate(turn)
            turned += answer.angle_deg
            _check(dl, f"rotate({turn:g})")
            image = yield _Capture()
            _check(dl, "capture() after the turn")
            answer = yield _Send(self._view_call(robot_id, answer.node_id, image), dl)
            dl.pending = False
        if turn_back and turned:
            yield _Rotate(self.convention.turn(-turned))
        return _labelled(cast(NodeResult, answer))


class _ReadyPoll:
    """``wait_ready``'s polling, the same for both clients: each attempt's timeout (cut to the time
    left), what an answer or a transport error means, and when to give up."""

    def __init__(self, client: BaseClient, timeout: float) -> None:
        self.client, self.timeout = client, timeout
        self.call = client._ready_call()
        self.deadline = time.monotonic() + timeout
        self.last: object = None

    def attempt_timeout(self) -> httpx.Timeout:
        return cap_timeout(self.client._core.timeout, max(0.05, self.deadline - time.monotonic()))

    def answered(self, resp: httpx.Response) -> Ready | None:
        """The service's readiness when it is ready, else None (a 503 "not ready")."""
        self.last = self.client._core.finish(self.call.request, resp, 0)
        return self.call.parse(self.last) if _is_ready(self.last) else None

    def failed(self, exc: httpx.TransportError) -> None:
        self.last = exc

    def check(self) -> None:
        """Raise TimeoutError when the time is up."""
        if time.monotonic() >= self.deadline:
            raise TimeoutError(f"{self.client.base_url} not ready after {self.timeout:g} s (last: {self.last!r})")


class Client(BaseClient):
    __doc__ = "Synchronous client of the scenepolicy service.\n" + _DOC_ARGS

    def __init__(self, base_url: str = DEFAULT_URL, *, api_key: str | None = None, api_key_header: str = "X-API-Key",
                 timeout: float | httpx.Timeout | None = DEFAULT_TIMEOUT,
                 connect_timeout: float | None = DEFAULT_CONNECT_TIMEOUT,
                 retry: RetryPolicy | int | None = None, deadline: float | None = DEFAULT_DEADLINE,
                 on_retry: RetryHook | None = None, image_format: str = "jpeg", jpeg_quality: int = 95,
                 headers: Mapping[str, str] | None = None, transport: httpx.BaseTransport | None = None,
                 max_image_bytes: int | None = DEFAULT_MAX_IMAGE_BYTES,
                 sleep: Callable[[float], None] = time.sleep, convention: ConventionLike = "service") -> None:
        super().__init__(base_url, api_key=api_key, api_key_header=api_key_header, timeout=timeout,
                         connect_timeout=connect_timeout, retry=retry, deadline=deadline, on_retry=on_retry,
                         image_format=image_format, jpeg_quality=jpeg_quality, headers=headers,
                         max_image_bytes=max_image_bytes, convention=convention)
        self._http = httpx.Client(**self._http_settings(), transport=transport)
        self._sleep = sleep

    # --- sending ---

    def _send(self, req: Request, deadline: float | None | Deadline = None) -> object:
        att = Attempts(self._core, req, self._core.deadline_for(req, deadline))
        while True:
            timeout = att.timeout()
            try:
                resp = self._http.request(req.method, req.path, timeout=timeout, **req.kwargs())
            except httpx.TransportError as exc:
                event = att.failed(exc)
            else:
                retry = att.answered(resp)
                if retry is None:
                    return self._core.finish(req, resp, att.sent - 1)
                event = retry
            self._core.announce(event)
            self._sleep(event.wait_s)

    def _call(self, call: Call[T], deadline: float | None | Deadline) -> T:
        return call.parse(self._send(call.request, deadline))

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- the protocol ---

    def node(self, robot_id: str, image: ImageLike, node_id: str | None = None, pose: PoseLike = None,
             new_path: bool = False, *, abandon_pending: bool = False, price: float | None = None,
             turn_price: float | None = None, unknown_below: float | None = None,
             deadline: float | None = None) -> NodeResult:
        """Send a new node's initial image. Returns :class:`Inherit` or :class:`Recognized` (done),
        or :class:`RotateRequest` (turn by ``.angle_deg`` and send :meth:`view`).

        ``node_id`` makes the request idempotent (a repeat returns the stored answer); one is
        generated when not given (it is on the answer). ``pose`` is ``(x, y[, yaw])`` or a
        :class:`Pose`; ``new_path=True`` starts a new path (the node is classified, never
        inherited). ``abandon_pending=True`` labels a node still awaiting its view from its
        initial image instead of answering 409 :class:`ViewPending`.

        ``price`` / ``turn_price`` (gated bundles): what a classifier run and a 30-degree turn cost
        this robot, in the policy's reward units (a correct label is worth 1). Higher prices mean
        fewer runs and turns; the service keeps them as the robot's setting for its next nodes.

        ``unknown_below`` (0 to 1): the confidence under which the service labels the node
        ``"unknown"`` (the answer's ``unknown`` is true; ``probs`` still holds every label).

        ``deadline``: seconds this call may take in all (default: the client's); past it
        :class:`DeadlineExceeded`. Every method takes it.
        """
        return self._call(self._node_call(robot_id, image, node_id, pose, new_path, abandon_pending, price,
                                          turn_price, unknown_below), deadline)

    def view(self, robot_id: str, node_id: str, image: ImageLike, *,
             deadline: float | None = None) -> Recognized | RotateRequest:
        """Send the post-rotation image of a node the service asked to rotate. A gated bundle may
        answer with another :class:`RotateRequest` (look further around; ``angle_deg`` is relative
        to the heading the robot has now)."""
        return self._call(self._view_call(robot_id, node_id, image), deadline)

    def map(self, robot_id: str, *, deadline: float | None = None) -> NodeMap:
        """The robot's topological semantic map so far."""
        return self._call(self._map_call(robot_id), deadline)

    def map_svg(self, robot_id: str, *, deadline: float | None = None) -> str:
        """The map as an SVG picture."""
        return self._call(self._map_svg_call(robot_id), deadline)

    def end(self, robot_id: str, *, deadline: float | None = None) -> Ended:
        """End the robot's session and forget its map (``DELETE /v1/robots/{robot_id}``).
        Raises :class:`UnknownRobot` when there is no such session."""
        return self._call(self._end_call(robot_id), deadline)

    def labels(self, *, deadline: float | None = None) -> list[str]:
        """The label set of the served bundle, in the classifier's order."""
        return self._call(self._labels_call(), deadline)

    def health(self, *, deadline: float | None = None) -> dict[str, Any]:
        """``GET /healthz``: the process is alive."""
        return self._call(self._health_call(), deadline)

    def ready(self, *, deadline: float | None = None) -> Ready:
        """``GET /readyz`` (a 503 "not ready" is answered, not raised): whether the bundle is
        loaded and warmed up (``.ready``) and which execution provider runs it."""
        return self._call(self._ready_call(), deadline)

    def wait_ready(self, timeout: float = 30.0, interval: float = 0.2) -> Ready:
        """Poll :meth:`ready` until the service is ready; raise TimeoutError after ``timeout`` s."""
        poll = _ReadyPoll(self, timeout)
        while True:
            req = poll.call.request
            try:
                ready = poll.answered(self._http.request(req.method, req.path, timeout=poll.attempt_timeout()))
                if ready is not None:
                    return ready
            except httpx.TransportError as exc:
                poll.failed(exc)
            poll.check()
            self._sleep(interval)

    def label_node(self, robot_id: str, capture: Capture, rotate: Rotate, *,
                   node_id: str | None = None, pose: PoseLike = None, new_path: bool = False,
                   turn_back: bool = False, abandon_pending: bool = False, price: float | None = None,
                   turn_price: float | None = None, unknown_below: float | None = None,
                   deadline: float | None = None) -> Labelled:
        """Label the node the robot stands at: the whole exchange of one node.

        ``capture()`` returns an image (anything :meth:`node` takes); ``rotate(angle)`` turns
        the robot in place (degrees, negative = counter-clockwise, positive = clockwise seen from
        above; with ``convention="rep103"`` radians, positive = counter-clockwise) and returns when
        the turn is done. The initial image is sent; when the service asks to rotate, the robot
        turns, captures again and the view is sent. With ``turn_back=True`` the robot turns back
        to its initial heading afterwards. Returns the node's :class:`Inherit` or
        :class:`Recognized`.

        ``deadline`` (default: the client's) covers the whole node: every request with its
        retries, and the time ``capture`` and ``rotate`` take (the SDK cannot interrupt them; it
        checks after each). Past it :class:`DeadlineExceeded` (``.node_id``; ``.pending`` when the
        service still awaits the node's view). The turn back, once the label is in, is not cut.
        """
        steps = self._label_steps(robot_id, node_id, pose, new_path, turn_back, abandon_pending, price, turn_price,
                                  deadline, unknown_below)
        done: object = None
        while True:
            try:
                step = steps.send(done)
            except StopIteration as finished:
                return cast(Labelled, finished.value)
            if isinstance(step, _Capture):
                done = capture()
            elif isinstance(step, _Rotate):
                done = rotate(step.angle)
            else:
                done = self._call(step.call, step.deadline)


def _node_deadline(core: Core, robot_id: str, node_id: str, deadline: float | None) -> Deadline:
    dl = Deadline(core.deadline if deadline is None else deadline, f"label_node({robot_id!r}, node {node_id!r})")
    dl.node_id = node_id
    return dl


def _check(dl: Deadline, waiting_on: str) -> None:
    """Raise DeadlineExceeded when ``label_node``'s deadline ran out during ``waiting_on``."""
    if dl.remaining() <= 0:
        raise dl.exceeded(waiting_on)


def _labelled(result: NodeResult) -> Labelled:
    if isinstance(result, RotateRequest):
        raise ScenePolicyError(f"the service still asks for a view after {MAX_VIEWS_PER_NODE} views, expected a label",
                               code="unexpected_answer", body=result.model_dump())
    return result


def _view_answer(body: object) -> Recognized | RotateRequest:
    answer = parse_answer(body)
    if isinstance(answer, (Recognized, RotateRequest)):
        return answer
    raise ScenePolicyError(f"the service answered a view with decision {answer.decision!r}, expected "
                           "recognize or rotate", code="unexpected_answer", body=answer.model_dump())


def _is_ready(body: object) -> bool:
    return isinstance(body, dict) and body.get("ready") is True


def _text(body: object) -> str:
    return body if isinstance(body, str) else str(body)


def _json_object(body: object) -> dict[str, Any]:
    if not isinstance(body, dict):
        raise ScenePolicyError(f"expected a JSON object from the service, got {body!r}", code="unexpected_answer",
                               body=body)
    return {str(k): v for k, v in body.items()}


async def _maybe_await(value: object) -> object:
    if inspect.isawaitable(value):
        return await value
    return value


async def _capture(capture: AsyncCapture) -> ImageLike:
    image = capture()
    if inspect.isawaitable(image):
        return await image
    return image


class AsyncClient(BaseClient):
    __doc__ = "Asynchronous client of the scenepolicy service (methods are coroutines).\n" + _DOC_ARGS

    def __init__(self, base_url: str = DEFAULT_URL, *, api_key: str | None = None, api_key_header: str = "X-API-Key",
                 timeout: float | httpx.Timeout | None = DEFAULT_TIMEOUT,
                 connect_timeout: float | None = DEFAULT_CONNECT_TIMEOUT,
                 retry: RetryPolicy | int | None = None, deadline: float | None = DEFAULT_DEADLINE,
                 on_retry: RetryHook | None = None, image_format: str = "jpeg", jpeg_quality: int = 95,
                 headers: Mapping[str, str] | None = None, transport: httpx.AsyncBaseTransport | None = None,
                 limits: httpx.Limits | None = None, max_image_bytes: int | None = DEFAULT_MAX_IMAGE_BYTES,
                 sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
                 convention: ConventionLike = "service") -> None:
        super().__init__(base_url, api_key=api_key, api_key_header=api_key_header, timeout=timeout,
                         connect_timeout=connect_timeout, retry=retry, deadline=deadline, on_retry=on_retry,
                         image_format=image_format, jpeg_quality=jpeg_quality, headers=headers,
                         max_image_bytes=max_image_bytes, convention=convention)
        kw: dict[str, Any] = {"limits": limits} if limits is not None else {}
        self._http = httpx.AsyncClient(**self._http_settings(), transport=transport, **kw)
        self._sleep = sleep

    async def _send(self, req: Request, deadline: float | None | Deadline = None) -> object:
        att = Attempts(self._core, req, self._core.deadline_for(req, deadline))
        while True:
            timeout = att.timeout()
            try:
                resp = await self._http.request(req.method, req.path, timeout=timeout, **req.kwargs())
            except httpx.TransportError as exc:
                event = att.failed(exc)
            else:
                retry = att.answered(resp)
                if retry is None:
                    return self._core.finish(req, resp, att.sent - 1)
                event = retry
            await _maybe_await(self._core.announce(event))
            await self._sleep(event.wait_s)

    async def _call(self, call: Call[T], deadline: float | None | Deadline) -> T:
        return call.parse(await self._send(call.request, deadline))

    async def aclose(self) -> None:
        await self._http.aclose()

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def node(self, robot_id: str, image: ImageLike, node_id: str | None = None, pose: PoseLike = None,
                   new_path: bool = False, *, abandon_pending: bool = False, price: float | None = None,
                   turn_price: float | None = None, unknown_below: float | None = None,
             deadline: float | None = None) -> NodeResult:
        """See :meth:`Client.node`."""
        return await self._call(self._node_call(robot_id, image, node_id, pose, new_path, abandon_pending, price,
                                                turn_price, unknown_below), deadline)

    async def view(self, robot_id: str, node_id: str, image: ImageLike, *,
                   deadline: float | None = None) -> Recognized | RotateRequest:
        """See :meth:`Client.view`."""
        return await self._call(self._view_call(robot_id, node_id, image), deadline)

    async def map(self, robot_id: str, *, deadline: float | None = None) -> NodeMap:
        """See :meth:`Client.map`."""
        return await self._call(self._map_call(robot_id), deadline)

    async def map_svg(self, robot_id: str, *, deadline: float | None = None) -> str:
        """See :meth:`Client.map_svg`."""
        return await self._call(self._map_svg_call(robot_id), deadline)

    async def end(self, robot_id: str, *, deadline: float | None = None) -> Ended:
        """See :meth:`Client.end`."""
        return await self._call(self._end_call(robot_id), deadline)

    async def labels(self, *, deadline: float | None = None) -> list[str]:
        """See :meth:`Client.labels`."""
        return await self._call(self._labels_call(), deadline)

    async def health(self, *, deadline: float | None = None) -> dict[str, Any]:
        """See :meth:`Client.health`."""
        return await self._call(self._health_call(), deadline)

    async def ready(self, *, deadline: float | None = None) -> Ready:
        """See :meth:`Client.ready`."""
        return await self._call(self._ready_call(), deadline)

    async def wait_ready(self, timeout: float = 30.0, interval: float = 0.2) -> Ready:
        """See :meth:`Client.wait_ready`."""
        poll = _ReadyPoll(self, timeout)
        while True:
            req = poll.call.request
            try:
                ready = poll.answered(await self._http.request(req.method, req.path, timeout=poll.attempt_timeout()))
                if ready is not None:
                    return ready
            except httpx.TransportError as exc:
                poll.failed(exc)
            poll.check()
            await self._sleep(interval)

    async def label_node(self, robot_id: str, capture: AsyncCapture, rotate: Rotate, *,
                         node_id: str | None = None, pose: PoseLike = None, new_path: bool = False,
                         turn_back: bool = False, abandon_pending: bool = False, price: float | None = None,
                         turn_price: float | None = None, unknown_below: float | None = None,
                   deadline: float | None = None) -> Labelled:
        """See :meth:`Client.label_node`; ``capture`` and ``rotate`` may be plain functions or
        coroutine functions."""
        steps = self._label_steps(robot_id, node_id, pose, new_path, turn_back, abandon_pending, price, turn_price,
                                  deadline, unknown_below)
        done: object = None
        while True:
            try:
                step = steps.send(done)
            except StopIteration as finished:
                return cast(Labelled, finished.value)
            if isinstance(step, _Capture):
                done = await _capture(capture)
            elif isinstance(step, _Rotate):
                done = await _maybe_await(rotate(step.angle))
            else:
                done = await self._call(step.call, step.deadline)
