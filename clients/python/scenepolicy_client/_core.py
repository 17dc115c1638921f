"""What the sync and the async client share: building requests, reading answers, the retry
policy. Only the sending differs between :class:`Client` and :class:`AsyncClient`."""

from __future__ import annotations

import email.utils
import logging
import math
import random
import re
import time
import uuid
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping
from urllib.parse import quote

import httpx

from scenepolicy_client import __version__
from scenepolicy_client.errors import BodyTooLarge, DeadlineExceeded, ScenePolicyError, TransportError, error_for
from scenepolicy_client.images import ImageLike, image_bytes, sniff_type
from scenepolicy_client.models import Pose, PoseLike

DEFAULT_URL = "http://127.0.0.1:8000"
API_KEY_HEADER = "X-API-Key"
RETRY_STATUSES = frozenset({502, 503, 504})
DEFAULT_MAX_IMAGE_BYTES = 8 * 1024 * 1024  # the service's default body limit
# per attempt: read/write timeout (above the service's 2 s robot-lock wait plus inference) and connect
DEFAULT_TIMEOUT = 5.0
DEFAULT_CONNECT_TIMEOUT = 2.0
# per call, overall (every attempt and every wait between them); label_node: the whole node
DEFAULT_DEADLINE = 10.0

logger = logging.getLogger("scenepolicy_client")


@dataclass(frozen=True)
class RetryPolicy:
    """Retries on connection errors, timeouts and 502/503/504 answers (safe: every node request
    carries a node_id and the service answers a repeated request from what it stored).

    Attempt ``n`` (0-based) waits ``min(backoff_max, backoff * 2**n)``, less up to ``jitter`` of
    it at random. A ``Retry-After`` header (503 ``session_limit``, ``robot_busy``) is honoured
    when it is at most ``retry_after_max`` seconds; a longer one is not waited for: the error is
    raised at once with its ``.retry_after``, for the caller to decide. Every retry is logged
    (logger ``scenepolicy_client``, WARNING) and passed to the client's ``on_retry`` hook; the
    call's ``deadline`` bounds all of it.
    """

    retries: int = 3
    backoff: float = 0.25
    backoff_max: float = 2.0
    jitter: float = 0.2
    retry_after_max: float = 3.0
    statuses: frozenset[int] = field(default=RETRY_STATUSES)

    def delay(self, attempt: int, retry_after: float | None = None,
              rng: Callable[[], float] = random.random) -> float:
        """Seconds to wait after failed attempt ``attempt`` (0-based); a ``retry_after`` is
        honoured as given (see :meth:`honours`)."""
        d = min(self.backoff_max, self.backoff * 2.0 ** attempt)
        d *= 1.0 - self.jitter * rng()
        if retry_after is not None:
            d = max(d, retry_after)
        return max(0.0, d)

    def honours(self, retry_after: float | None) -> bool:
        """Whether an answer with this ``Retry-After`` is retried (None: no header)."""
        return retry_after is None or retry_after <= self.retry_after_max


NO_RETRY = RetryPolicy(retries=0)


@dataclass(frozen=True)
class RetryEvent:
    """One retry, as the client logs it and passes it to ``on_retry``: attempt ``attempt``
    (1-based) of ``method path`` failed for ``reason`` and the client waits ``wait_s`` seconds
    before attempt ``attempt + 1``.

    ``reason`` is the service's error code when it answered (``session_limit``, ``robot_busy``,
    ``store_unavailable``, ``not_ready``, or ``http_502`` for a proxy's bare answer) or what
    went wrong on the way (``connect_error``, ``connect_timeout``, ``read_timeout``,
    ``remote_protocol_error``, ...); ``status`` is the HTTP status (None when there was no
    answer), ``retry_after`` the answer's ``Retry-After`` seconds, ``error`` the typed error the
    attempt got. ``elapsed_s`` counts from the start of the call (of ``label_node``'s node for its
    requests), ``deadline_s`` is the call's deadline (None: none).
    """

    method: str
    path: str
    attempt: int
    retries: int
    wait_s: float
    reason: str
    status: int | None
    retry_after: float | None
    elapsed_s: float
    deadline_s: float | None
    error: ScenePolicyError

    def message(self) -> str:
        """The log line: ``POST /v1/node: 503 robot_busy (Retry-After 1 s); retry 1 of 3 in 1.00 s ...``."""
        got = f"{self.status} {self.reason}" if self.status is not None else self.reason
        if self.retry_after is not None:
            got += f" (Retry-After {self.retry_after:g} s)"
        budget = f" of the {self.deadline_s:g} s deadline" if self.deadline_s is not None else ""
        return (f"{self.method} {self.path}: {got}; retry {self.attempt} of {self.retries} in {self.wait_s:.2f} s "
                f"({self.elapsed_s:.2f} s{budget} used)")


RetryHook = Callable[[RetryEvent], object]


class Deadline:
    """The time one call (or one ``label_node``) may take, all attempts and waits included."""

    def __init__(self, seconds: float | None, what: str, clock: Callable[[], float] = time.monotonic) -> None:
        self.seconds = check_deadline(seconds)
        self.what = what
        self.clock = clock
        self.start = clock()
        self.node_id: str | None = None  # label_node's node
        self.pending = False  # label_node: the service awaits the node's view

    def elapsed(self) -> float:
        return self.clock() - self.start

    def remaining(self) -> float:
        return math.inf if self.seconds is None else self.seconds - self.elapsed()

    def exceeded(self, waiting_on: str, *, attempts: int = 0,
                 last_error: ScenePolicyError | None = None) -> DeadlineExceeded:
        return DeadlineExceeded(self.what, deadline=self.seconds if self.seconds is not None else math.inf,
                                elapsed=self.elapsed(), waiting_on=waiting_on, attempts=attempts,
                                last_error=last_error, node_id=self.node_id, pending=self.pending)


def check_deadline(seconds: float | None) -> float | None:
    """A deadline argument: positive seconds, or None (``math.inf`` too) for none."""
    if seconds is None or seconds == math.inf:
        return None
    if not seconds > 0:  # also refuses NaN
        raise ValueError(f"deadline must be a positive number of seconds or None, got {seconds!r}")
    return float(seconds)


def cap_timeout(t: httpx.Timeout, left: float) -> httpx.Timeout:
    """``t`` with each part (connect, read, write, pool) cut to ``left`` seconds."""
    parts = (t.connect, t.read, t.write, t.pool)
    if all(v is not None and v <= left for v in parts):
        return t
    c, r, w, p = (left if v is None else min(v, left) for v in parts)
    return httpx.Timeout(connect=c, read=r, write=w, pool=p)


# a timeout that fires this close to the deadline was the deadline's (timers are not exact)
_TIMER_SLACK = 0.02


def _snake(name: str) -> str:
    return re.sub(r"(?<!^)(?=[A-Z])", "_", name).lower()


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


ImageFile = tuple[str, bytes, str]


@dataclass
class Request:
    method: str
    path: str
    data: dict[str, str] | None = None
    files: dict[str, ImageFile] | None = None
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
        timeout: float | httpx.Timeout | None = DEFAULT_TIMEOUT,
        connect_timeout: float | None = DEFAULT_CONNECT_TIMEOUT,
        retry: RetryPolicy | int | None = None,
        image_format: str = "jpeg",
        jpeg_quality: int = 95,
        headers: Mapping[str, str] | None = None,
        max_image_bytes: int | None = DEFAULT_MAX_IMAGE_BYTES,
        deadline: float | None = DEFAULT_DEADLINE,
        on_retry: RetryHook | None = None,
    ) -> None:
        self.deadline = check_deadline(deadline)
        self.on_retry = on_retry
        self.max_image_bytes = max_image_bytes
        self.base_url = base_url.rstrip("/")
        if isinstance(retry, int):
            retry = RetryPolicy(retries=retry)
        self.retry = retry or RetryPolicy()
        self.timeout: httpx.Timeout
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

    def _image_file(self, image: ImageLike) -> ImageFile:
        data = image_bytes(image, self.image_format, self.jpeg_quality)
        if self.max_image_bytes is not None and len(data) > self.max_image_bytes:
            # refused here: a server closing on an oversized upload often reads as a reset connection
            raise BodyTooLarge(f"image of {len(data)} bytes is over the {self.max_image_bytes}-byte limit "
                               "(max_image_bytes; the service's default body limit is 8 MB)")
        ctype = sniff_type(data)
        ext = {"image/jpeg": "jpg", "image/png": "png"}.get(ctype, "bin")
        return (f"image.{ext}", data, ctype)

    def node_request(self, robot_id: str, image: ImageLike, node_id: str | None, pose: PoseLike, new_path: bool,
                     abandon_pending: bool, price: float | None = None, turn_price: float | None = None,
                     unknown_below: float | None = None) -> Request:
        data = {"robot_id": robot_id, "node_id": node_id or new_node_id()}
        for name, value in (("price", price), ("turn_price", turn_price)):
            if value is not None:
                if not 0.0 <= float(value) <= 10.0:
                    raise ValueError(f"{name} must be from 0 to 10, got {value!r}")
                data[name] = repr(float(value))
        if unknown_below is not None:
            if not 0.0 <= float(unknown_below) <= 1.0:
                raise ValueError(f"unknown_below must be from 0 to 1, got {unknown_below!r}")
            data["unknown_below"] = repr(float(unknown_below))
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

    def view_request(self, robot_id: str, node_id: str, image: ImageLike) -> Request:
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

    def transport_error(self, req: Request, exc: Exception, attempts: int) -> TransportError:
        return TransportError(
            f"{req.method} {self.base_url}{req.path} failed after {attempts} attempt(s): "
            f"{type(exc).__name__}: {exc}"
        )

    def deadline_for(self, req: Request, deadline: float | None | Deadline) -> Deadline:
        """The call's deadline: ``label_node``'s own, the call's ``deadline=``, or the client's."""
        if isinstance(deadline, Deadline):
            return deadline
        return Deadline(self.deadline if deadline is None else deadline, f"{req.method} {req.path}")

    def announce(self, event: RetryEvent) -> object:
        """Log a retry and pass it to the ``on_retry`` hook (whose result is returned: the async
        client awaits an awaitable)."""
        logger.warning("%s", event.message(), extra={"retry_event": event})
        return self.on_retry(event) if self.on_retry is not None else None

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


class Attempts:
    """The retry loop of one request, the same for both clients (only sending and sleeping
    differ): ``timeout()`` before each attempt, then ``failed(exc)`` or ``answered(resp)``, which
    say how long to wait before the next attempt (a :class:`RetryEvent`), or raise, or (answered)
    return None when the answer is final."""

    def __init__(self, core: Core, req: Request, deadline: Deadline) -> None:
        self.core, self.req, self.deadline = core, req, deadline
        self.policy = core.retry
        self.sent = 0

    def timeout(self) -> httpx.Timeout:
        """The next attempt's timeouts: the client's, each cut to the time left."""
        left = self.deadline.remaining()
        if left <= 0:
            raise self.deadline.exceeded(f"{self.req.method} {self.req.path} (no time left to send it)",
                                         attempts=self.sent)
        self.sent += 1
        return cap_timeout(self.core.timeout, left)

    def failed(self, exc: httpx.TransportError) -> RetryEvent:
        """The attempt raised ``exc``: the retry to make, or raise :class:`DeadlineExceeded` /
        :class:`TransportError`."""
        err = self.core.transport_error(self.req, exc, self.sent)
        reason = _snake(type(exc).__name__)
        if isinstance(exc, httpx.TimeoutException) and self.deadline.remaining() <= _TIMER_SLACK:
            raise self.deadline.exceeded(f"the answer to {self.req.method} {self.req.path} ({reason})",
                                         attempts=self.sent, last_error=err) from exc
        if isinstance(exc, (httpx.UnsupportedProtocol, httpx.LocalProtocolError)) or self.sent > self.policy.retries:
            raise err from exc
        return self._retry(err, reason, None, None)

    def answered(self, resp: httpx.Response) -> RetryEvent | None:
        """The attempt got ``resp``: the retry to make, or None (the answer is final: a result, or
        the typed error to raise: retries spent, or a ``Retry-After`` over ``retry_after_max``)."""
        if resp.status_code not in self.policy.statuses or self.sent > self.policy.retries:
            return None
        err = self.core.error_of(resp)
        if not self.policy.honours(err.retry_after):
            return None
        return self._retry(err, err.code, resp.status_code, err.retry_after)

    def _retry(self, err: ScenePolicyError, reason: str, status: int | None, retry_after: float | None) -> RetryEvent:
        wait = self.policy.delay(self.sent - 1, retry_after)
        left = self.deadline.remaining()
        if wait >= left:
            got = f"{status} {reason}" if status is not None else reason
            raise self.deadline.exceeded(
                f"a retry of {self.req.method} {self.req.path} after {got}, which would wait {wait:.2f} s "
                f"with {max(0.0, left):.2f} s left", attempts=self.sent, last_error=err) from err
        return RetryEvent(self.req.method, self.req.path, self.sent, self.policy.retries, wait, reason, status,
                          retry_after, self.deadline.elapsed(), self.deadline.seconds, err)


def labels_of(body: Any) -> list[str]:
    if isinstance(body, dict):
        body = body.get("labels", body)
    return [str(x) for x in body]

