"""What the sync and the async client share: building requests, reading answers, the retry
policy. Only the sending differs between :class:`Client` and :class:`AsyncClient`."""

from __future__ import annotations

import email.utils
import random
import time
import uuid
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence, Union
from urllib.parse import quote

import httpx

from scenepolicy_client import __version__
from scenepolicy_client.errors import BodyTooLarge, ScenePolicyError, TransportError, error_for
from scenepolicy_client.images import image_bytes, sniff_type
from scenepolicy_client.models import Pose

DEFAULT_URL = "http://127.0.0.1:8000"
API_KEY_HEADER = "X-API-Key"
RETRY_STATUSES = frozenset({502, 503, 504})
DEFAULT_MAX_IMAGE_BYTES = 8 * 1024 * 1024  # the service's default body limit

PoseLike = Union[Pose, Sequence[float], Mapping[str, float], None]


@dataclass(frozen=True)
class RetryPolicy:
    """Retries on connection errors and 502/503/504 answers (safe: every node request carries a
    node_id and the service answers a repeated request from what it stored).

    Attempt ``n`` (0-based) waits ``min(backoff_max, backoff * 2**n)``, less up to ``jitter`` of
    it at random; a ``Retry-After`` header (503 too_many_sessions) is honoured up to
    ``retry_after_max`` seconds.
    """

    retries: int = 4
    backoff: float = 0.25
    backoff_max: float = 4.0
    jitter: float = 0.2
    retry_after_max: float = 10.0
    statuses: frozenset = field(default=RETRY_STATUSES)

    def delay(self, attempt: int, retry_after: float | None = None, rng: Callable[[], float] = random.random) -> float:
        d = min(self.backoff_max, self.backoff * (2 ** attempt))
        d *= 1.0 - self.jitter * rng()
        if retry_after is not None:
            d = max(d, min(retry_after, self.retry_after_max))
        return max(0.0, d)


NO_RETRY = RetryPolicy(retries=0)


def parse_retry_after(value: str | None) -> float | None:
    if not value:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    return max(0.0, when.timestamp() - time.time())


def new_node_id() -> str:
    """A fresh node id (32 hex digits) for callers that do not choose their own."""
    return uuid.uuid4().hex


def pose_field(pose: PoseLike) -> str | None:
    """``pose`` as the form field the service reads: ``"x,y,yaw"``."""
    if pose is None:
        return None
    if isinstance(pose, Pose):
        x, y, yaw = pose.x, pose.y, pose.yaw
    elif isinstance(pose, Mapping):
        x, y, yaw = pose["x"], pose["y"], pose.get("yaw", 0.0)
    else:
        vals = list(pose)
        if len(vals) not in (2, 3):
            raise ValueError(f"pose must be (x, y) or (x, y, yaw), got {pose!r}")
        x, y = vals[0], vals[1]
        yaw = vals[2] if len(vals) == 3 else 0.0
    # 9 significant digits (well under a micrometre or a micro-degree here): the service takes plain
    # decimals of at most 15 digits after the point, which a float's repr can exceed
    return f"{float(x):.9g},{float(y):.9g},{float(yaw):.9g}"


@dataclass
class Request:
    method: str
    path: str
    data: dict[str, str] | None = None
    files: dict[str, tuple] | None = None
    params: dict[str, str] | None = None
    accept_status: tuple[int, ...] = ()  # error statuses answered as a result instead of raised
    missing_ok_on_retry: bool = False  # DELETE: a 404 after a retried attempt means "already done"

    def kwargs(self) -> dict[str, Any]:
        kw: dict[str, Any] = {}
        if self.data:
            kw["data"] = self.data
        if self.files:
            kw["files"] = self.files
        if self.params:
            kw["params"] = self.params
        return kw


class Core:
    """Settings and request/answer handling shared by both clients."""

    def __init__(
        self,
        base_url: str = DEFAULT_URL,
        *,
        api_key: str | None = None,
        api_key_header: str = API_KEY_HEADER,
        timeout: float | httpx.Timeout | None = 10.0,
        connect_timeout: float | None = 3.0,
        retry: RetryPolicy | int | None = None,
        image_format: str = "jpeg",
        jpeg_quality: int = 95,
        headers: Mapping[str, str] | None = None,
        max_image_bytes: int | None = DEFAULT_MAX_IMAGE_BYTES,
    ) -> None:
        self.max_image_bytes = max_image_bytes
        self.base_url = base_url.rstrip("/")
        if isinstance(retry, int):
            retry = RetryPolicy(retries=retry)
        self.retry = retry or RetryPolicy()
        if isinstance(timeout, httpx.Timeout) or timeout is None:
            self.timeout = timeout if timeout is not None else httpx.Timeout(None)
        else:
            self.timeout = httpx.Timeout(timeout, connect=connect_timeout if connect_timeout is not None else timeout)
        self.sessions: dict[str, str] = {}  # robot id -> session_id of its last answer
        self.image_format = image_format
        self.jpeg_quality = jpeg_quality
        self.headers = {"User-Agent": f"scenepolicy-client/{__version__}", "Accept": "application/json"}
        if api_key:
            self.headers[api_key_header] = api_key
        if headers:
            self.headers.update(headers)

    # --- building requests ---

    def _image_file(self, image: Any) -> tuple:
        data = image_bytes(image, self.image_format, self.jpeg_quality)
        if self.max_image_bytes is not None and len(data) > self.max_image_bytes:
            # refused here: a server closing on an oversized upload often reads as a reset connection
            raise BodyTooLarge(f"image of {len(data)} bytes is over the {self.max_image_bytes}-byte limit "
                               "(max_image_bytes; the service's default body limit is 8 MB)")
        ctype = sniff_type(data)
        ext = {"image/jpeg": "jpg", "image/png": "png"}.get(ctype, "bin")
        return (f"image.{ext}", data, ctype)

    def node_request(self, robot_id: str, image: Any, node_id: str | None, pose: PoseLike, new_path: bool,
                     abandon_pending: bool, price: float | None = None, turn_price: float | None = None) -> Request:
        data = {"robot_id": robot_id, "node_id": node_id or new_node_id()}
        for name, value in (("price", price), ("turn_price", turn_price)):
            if value is not None:
                if not 0.0 <= float(value) <= 10.0:
                    raise ValueError(f"{name} must be from 0 to 10, got {value!r}")
                data[name] = repr(float(value))
        p = pose_field(pose)
        if p is not None:
            data["pose"] = p
        if new_path:
            data["new_path"] = "true"
        if abandon_pending:
            data["abandon_pending"] = "true"
        sid = self.sessions.get(robot_id)
        if sid:
            data["session_id"] = sid
        return Request("POST", "/v1/node", data=data, files={"image": self._image_file(image)})

    def view_request(self, robot_id: str, node_id: str, image: Any) -> Request:
        data = {"robot_id": robot_id}
        sid = self.sessions.get(robot_id)
        if sid:
            data["session_id"] = sid
        return Request("POST", f"/v1/node/{quote(node_id, safe='')}/view", data=data,
                       files={"image": self._image_file(image)})

    @staticmethod
    def robot_path(robot_id: str, suffix: str = "") -> str:
        return f"/v1/robots/{quote(robot_id, safe='')}{suffix}"

    # --- reading answers ---

    @staticmethod
    def body_of(resp: httpx.Response) -> Any:
        try:
            return resp.json()
        except ValueError:
            return resp.text

    def error_of(self, resp: httpx.Response) -> ScenePolicyError:
        return error_for(resp.status_code, self.body_of(resp), parse_retry_after(resp.headers.get("Retry-After")))

    def should_retry_status(self, resp: httpx.Response, attempt: int) -> bool:
        return resp.status_code in self.retry.statuses and attempt < self.retry.retries

    def should_retry_exc(self, exc: Exception, attempt: int) -> bool:
        if isinstance(exc, (httpx.UnsupportedProtocol, httpx.LocalProtocolError)):
            return False
        return isinstance(exc, httpx.TransportError) and attempt < self.retry.retries

    def transport_error(self, req: Request, exc: Exception, attempts: int) -> TransportError:
        return TransportError(
            f"{req.method} {self.base_url}{req.path} failed after {attempts} attempt(s): "
            f"{type(exc).__name__}: {exc}"
        )

    def finish(self, req: Request, resp: httpx.Response, attempt: int) -> Any:
        """The decoded answer, or raise its typed error."""
        if resp.is_success or resp.status_code in req.accept_status:
            body = self.body_of(resp)
            self._track_session(req, body)
            return body
        if req.missing_ok_on_retry and attempt > 0 and resp.status_code == 404:
            return None
        raise self.error_of(resp)


    def _track_session(self, req: Request, body: Any) -> None:
        """Remember each robot's session id (sent with its next requests, so that a session the
        service lost is reported as SessionLost); forget it when the robot's session ends."""
        if not isinstance(body, dict) or not isinstance(body.get("robot_id"), str):
            return
        if req.method == "DELETE":
            self.sessions.pop(body["robot_id"], None)
        elif req.method == "POST" and isinstance(body.get("session_id"), str):
            self.sessions[body["robot_id"]] = body["session_id"]


def labels_of(body: Any) -> list[str]:
    if isinstance(body, dict):
        body = body.get("labels", body)
    return [str(x) for x in body]

