"""The synchronous client (``Client``) and the asynchronous one (``AsyncClient``): same
constructor, same methods (the async ones are coroutines)."""

from __future__ import annotations

import asyncio
import inspect
import time
from typing import Any, Awaitable, Callable, Mapping

import httpx

from scenepolicy_client._core import (DEFAULT_MAX_IMAGE_BYTES, DEFAULT_URL, Core, PoseLike, Request, RetryPolicy,
                                      labels_of, new_node_id)
from scenepolicy_client.conventions import ConventionLike, get_convention
from scenepolicy_client.errors import ScenePolicyError
from scenepolicy_client.models import (Ended, Labelled, NodeMap, NodeResult, Ready, Recognized, RotateRequest,
                                      parse_answer)

__all__ = ["Client", "AsyncClient"]

_DOC_ARGS = """
    Args:
        base_url: the service, e.g. ``http://edge-box:8000``.
        api_key: sent as the ``X-API-Key`` header (``api_key_header`` to change it).
        timeout: seconds per request (or an ``httpx.Timeout``); ``connect_timeout`` for connecting.
        retry: a :class:`RetryPolicy` or a number of retries (0 = none). Connection errors and
            502/503/504 answers are retried with exponential backoff.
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


class Client:
    __doc__ = "Synchronous client of the scenepolicy service.\n" + _DOC_ARGS

    def __init__(self, base_url: str = DEFAULT_URL, *, api_key: str | None = None, api_key_header: str = "X-API-Key",
                 timeout: float | httpx.Timeout | None = 10.0, connect_timeout: float | None = 3.0,
                 retry: RetryPolicy | int | None = None, image_format: str = "jpeg", jpeg_quality: int = 95,
                 headers: Mapping[str, str] | None = None, transport: httpx.BaseTransport | None = None,
                 max_image_bytes: int | None = DEFAULT_MAX_IMAGE_BYTES,
                 sleep: Callable[[float], None] = time.sleep, convention: ConventionLike = "service") -> None:
        self._core = Core(base_url, api_key=api_key, api_key_header=api_key_header, timeout=timeout,
                          connect_timeout=connect_timeout, retry=retry, image_format=image_format,
                          jpeg_quality=jpeg_quality, headers=headers, max_image_bytes=max_image_bytes)
        self._http = httpx.Client(base_url=self._core.base_url, headers=self._core.headers,
                                  timeout=self._core.timeout, transport=transport)
        self._sleep = sleep
        self.convention = get_convention(convention)

    @property
    def base_url(self) -> str:
        return self._core.base_url

    @property
    def retry(self) -> RetryPolicy:
        return self._core.retry

    # --- plumbing ---

    def _send(self, req: Request) -> Any:
        core = self._core
        attempt = 0
        while True:
            try:
                resp = self._http.request(req.method, req.path, **req.kwargs())
            except httpx.TransportError as exc:
                if not core.should_retry_exc(exc, attempt):
                    raise core.transport_error(req, exc, attempt + 1) from exc
                self._sleep(core.retry.delay(attempt))
                attempt += 1
                continue
            if core.should_retry_status(resp, attempt):
                err = core.error_of(resp)
                self._sleep(core.retry.delay(attempt, err.retry_after))
                attempt += 1
                continue
            return core.finish(req, resp, attempt)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # --- the protocol ---

    def node(self, robot_id: str, image: Any, node_id: str | None = None, pose: PoseLike = None,
             new_path: bool = False, *, abandon_pending: bool = False, price: float | None = None,
             turn_price: float | None = None) -> NodeResult:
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
        """
        pose = self.convention.pose_to_service(pose)
        body = self._send(self._core.node_request(robot_id, image, node_id, pose, new_path, abandon_pending, price, turn_price))
        return parse_answer(body)

    def view(self, robot_id: str, node_id: str, image: Any) -> Recognized | RotateRequest:
        """Send the post-rotation image of a node the service asked to rotate. A gated bundle may
        answer with another :class:`RotateRequest` (look further around; ``angle_deg`` is relative
        to the heading the robot has now)."""
        return parse_answer(self._send(self._core.view_request(robot_id, node_id, image)))  # type: ignore[return-value]

    def map(self, robot_id: str) -> NodeMap:
        """The robot's topological semantic map so far."""
        return NodeMap.model_validate(self._send(Request("GET", self._core.robot_path(robot_id, "/map"))))

    def map_svg(self, robot_id: str) -> str:
        """The map as an SVG picture."""
        return self._send(Request("GET", self._core.robot_path(robot_id, "/map.svg")))

    def end(self, robot_id: str) -> Ended:
        """End the robot's session and forget its map (``DELETE /v1/robots/{robot_id}``).
        Raises :class:`UnknownRobot` when there is no such session."""
        return _ended(robot_id, self._send(Request("DELETE", self._core.robot_path(robot_id), missing_ok_on_retry=True)))

    def labels(self) -> list[str]:
        """The label set of the served bundle, in the classifier's order."""
        return labels_of(self._send(Request("GET", "/v1/labels")))

    def health(self) -> dict:
        """``GET /healthz``: the process is alive."""
        return self._send(Request("GET", "/healthz"))

    def ready(self) -> Ready:
        """``GET /readyz`` (a 503 "not ready" is answered, not raised): whether the bundle is
        loaded and warmed up (``.ready``) and which execution provider runs it."""
        return Ready.model_validate(self._send(Request("GET", "/readyz", accept_status=(503,))))

    def wait_ready(self, timeout: float = 30.0, interval: float = 0.2) -> Ready:
        """Poll :meth:`ready` until the service is ready; raise TimeoutError after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        last: Any = None
        while True:
            try:
                last = self._send_once(Request("GET", "/readyz", accept_status=(503,)))
                if _is_ready(last):
                    return Ready.model_validate(last)
            except httpx.TransportError as exc:
                last = exc
            if time.monotonic() >= deadline:
                raise TimeoutError(f"{self.base_url} not ready after {timeout:g} s (last: {last!r})")
            self._sleep(interval)

    def _send_once(self, req: Request) -> Any:
        resp = self._http.request(req.method, req.path, **req.kwargs())
        return self._core.finish(req, resp, 0)

    def label_node(self, robot_id: str, capture: Callable[[], Any], rotate: Callable[[int], Any], *,
                   node_id: str | None = None, pose: PoseLike = None, new_path: bool = False,
                   turn_back: bool = False, abandon_pending: bool = False, price: float | None = None,
                   turn_price: float | None = None) -> Labelled:
        """Label the node the robot stands at: the whole exchange of one node.

        ``capture()`` returns an image (anything :meth:`node` takes); ``rotate(angle_deg)`` turns
        the robot in place (negative = counter-clockwise, positive = clockwise seen from above;
        with ``convention="rep103"`` radians, positive = counter-clockwise) and returns when the
        turn is done. The initial image is sent; when the service asks to
        rotate, the robot turns, captures again and the view is sent. With ``turn_back=True`` the
        robot turns back to its initial heading afterwards. Returns the node's
        :class:`Inherit` or :class:`Recognized`.
        """
        node_id = node_id or new_node_id()
        answer = self.node(robot_id, capture(), node_id=node_id, pose=pose, new_path=new_path,
                           abandon_pending=abandon_pending, price=price, turn_price=turn_price)
        turned = 0
        for _ in range(MAX_VIEWS_PER_NODE):
            if not isinstance(answer, RotateRequest):
                break
            rotate(self.convention.turn(answer.angle_deg))
            turned += answer.angle_deg
            answer = self.view(robot_id, answer.node_id, capture())
        if turn_back and turned:
            rotate(self.convention.turn(-turned))
        return _labelled(answer)


# a node never asks for more views than this (the gated policy's limit is 3); a guard against a loop
MAX_VIEWS_PER_NODE = 8


def _labelled(result: NodeResult) -> Labelled:
    if isinstance(result, RotateRequest):
        raise ScenePolicyError(f"the service still asks for a view after {MAX_VIEWS_PER_NODE} views, expected a label",
                               code="unexpected_answer", body=result.model_dump())
    return result


def _is_ready(body: Any) -> bool:
    return isinstance(body, dict) and body.get("ready") is True


def _ended(robot_id: str, body: Any) -> Ended:
    if body is None:  # a retried DELETE whose first attempt went through
        return Ended(robot_id=robot_id, deleted=True, nodes=0)
    return Ended.model_validate(body)


async def _maybe_await(value: Any) -> Any:
    if inspect.isawaitable(value):
        return await value
    return value


class AsyncClient:
    __doc__ = "Asynchronous client of the scenepolicy service (methods are coroutines).\n" + _DOC_ARGS

    def __init__(self, base_url: str = DEFAULT_URL, *, api_key: str | None = None, api_key_header: str = "X-API-Key",
                 timeout: float | httpx.Timeout | None = 10.0, connect_timeout: float | None = 3.0,
                 retry: RetryPolicy | int | None = None, image_format: str = "jpeg", jpeg_quality: int = 95,
                 headers: Mapping[str, str] | None = None, transport: httpx.AsyncBaseTransport | None = None,
                 limits: httpx.Limits | None = None, max_image_bytes: int | None = DEFAULT_MAX_IMAGE_BYTES,
                 sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
                 convention: ConventionLike = "service") -> None:
        self._core = Core(base_url, api_key=api_key, api_key_header=api_key_header, timeout=timeout,
                          connect_timeout=connect_timeout, retry=retry, image_format=image_format,
                          jpeg_quality=jpeg_quality, headers=headers, max_image_bytes=max_image_bytes)
        kw: dict[str, Any] = {"limits": limits} if limits is not None else {}
        self._http = httpx.AsyncClient(base_url=self._core.base_url, headers=self._core.headers,
                                       timeout=self._core.timeout, transport=transport, **kw)
        self._sleep = sleep
        self.convention = get_convention(convention)

    @property
    def base_url(self) -> str:
        return self._core.base_url

    @property
    def retry(self) -> RetryPolicy:
        return self._core.retry

    async def _send(self, req: Request) -> Any:
        core = self._core
        attempt = 0
        while True:
            try:
                resp = await self._http.request(req.method, req.path, **req.kwargs())
            except httpx.TransportError as exc:
                if not core.should_retry_exc(exc, attempt):
                    raise core.transport_error(req, exc, attempt + 1) from exc
                await self._sleep(core.retry.delay(attempt))
                attempt += 1
                continue
            if core.should_retry_status(resp, attempt):
                err = core.error_of(resp)
                await self._sleep(core.retry.delay(attempt, err.retry_after))
                attempt += 1
                continue
            return core.finish(req, resp, attempt)

    async def aclose(self) -> None:
        await self._http.aclose()

    async def __aenter__(self) -> "AsyncClient":
        return self

    async def __aexit__(self, *exc: Any) -> None:
        await self.aclose()

    async def node(self, robot_id: str, image: Any, node_id: str | None = None, pose: PoseLike = None,
                   new_path: bool = False, *, abandon_pending: bool = False, price: float | None = None,
                   turn_price: float | None = None) -> NodeResult:
        """See :meth:`Client.node`."""
        pose = self.convention.pose_to_service(pose)
        return parse_answer(await self._send(
            self._core.node_request(robot_id, image, node_id, pose, new_path, abandon_pending, price, turn_price)))

    async def view(self, robot_id: str, node_id: str, image: Any) -> Recognized | RotateRequest:
        """See :meth:`Client.view`."""
        return parse_answer(await self._send(self._core.view_request(robot_id, node_id, image)))  # type: ignore[return-value]

    async def map(self, robot_id: str) -> NodeMap:
        return NodeMap.model_validate(await self._send(Request("GET", self._core.robot_path(robot_id, "/map"))))

    async def map_svg(self, robot_id: str) -> str:
        return await self._send(Request("GET", self._core.robot_path(robot_id, "/map.svg")))

    async def end(self, robot_id: str) -> Ended:
        return _ended(robot_id, await self._send(Request("DELETE", self._core.robot_path(robot_id), missing_ok_on_retry=True)))

    async def labels(self) -> list[str]:
        return labels_of(await self._send(Request("GET", "/v1/labels")))

    async def health(self) -> dict:
        return await self._send(Request("GET", "/healthz"))

    async def ready(self) -> Ready:
        return Ready.model_validate(await self._send(Request("GET", "/readyz", accept_status=(503,))))

    async def wait_ready(self, timeout: float = 30.0, interval: float = 0.2) -> Ready:
        deadline = time.monotonic() + timeout
        last: Any = None
        while True:
            try:
                req = Request("GET", "/readyz", accept_status=(503,))
                resp = await self._http.request(req.method, req.path)
                last = self._core.finish(req, resp, 0)
                if _is_ready(last):
                    return Ready.model_validate(last)
            except httpx.TransportError as exc:
                last = exc
            if time.monotonic() >= deadline:
                raise TimeoutError(f"{self.base_url} not ready after {timeout:g} s (last: {last!r})")
            await self._sleep(interval)

    async def label_node(self, robot_id: str, capture: Callable[[], Any], rotate: Callable[[int], Any], *,
                         node_id: str | None = None, pose: PoseLike = None, new_path: bool = False,
                         turn_back: bool = False, abandon_pending: bool = False, price: float | None = None,
                         turn_price: float | None = None) -> Labelled:
        """See :meth:`Client.label_node`; ``capture`` and ``rotate`` may be plain functions or
        coroutine functions."""
        node_id = node_id or new_node_id()
        answer = await self.node(robot_id, await _maybe_await(capture()), node_id=node_id, pose=pose,
                                 new_path=new_path, abandon_pending=abandon_pending, price=price, turn_price=turn_price)
        turned = 0
        for _ in range(MAX_VIEWS_PER_NODE):
            if not isinstance(answer, RotateRequest):
                break
            await _maybe_await(rotate(self.convention.turn(answer.angle_deg)))
            turned += answer.angle_deg
            answer = await self.view(robot_id, answer.node_id, await _maybe_await(capture()))
        if turn_back and turned:
            await _maybe_await(rotate(self.convention.turn(-turned)))
        return _labelled(answer)

