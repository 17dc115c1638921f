"""The service's ASGI middleware: the body limit (checked before the app reads a body), the byte
budget of the bodies held at once, the framing check (Content-Length with Transfer-Encoding), the
request metrics (every answer, the body limit's 413s and unrouted 404s included), and the
connection's end on error paths (``Connection: close`` whenever the server closes after an answer)."""

from __future__ import annotations

import hmac
import json
import logging
import time

from starlette.requests import ClientDisconnect

from scenepolicy.service.fairshare import ClientGone
from scenepolicy.service.metrics import Metrics, method_label
from scenepolicy.service.schemas import ApiError

log = logging.getLogger("scenepolicy.service")
CLOSE = (b"connection", b"close")


def _has_body(scope) -> bool:
    for k, v in scope.get("headers", ()):
        if (k == b"content-length" and v.strip() not in (b"", b"0")) or k == b"transfer-encoding":
            return True
    return False


def _closing(headers) -> bool:
    return any(k.lower() == b"connection" and b"close" in v.lower() for k, v in headers)


class ConnectionCloseMiddleware:
    """Answers that end the connection say so. An unexpected exception answers 500
    ``internal_error`` (logged once) with ``Connection: close``, and the server closes after it;
    an answer sent before the request's body was read (a 401/403/415 refused from the headers)
    also closes, so the rest of an unwanted upload is never read. A client that went away while
    its body was read (a body timeout) gets nothing and logs nothing."""

    def __init__(self, app, metrics: Metrics):
        self.app, self.metrics = app, metrics

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        body_read = not _has_body(scope)
        started = False

        async def tracking_receive():
            nonlocal body_read
            message = await receive()
            if message["type"] != "http.request" or not message.get("more_body", False):
                body_read = True
            return message

        async def closing_send(message):
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
                headers = list(message.get("headers", ()))
                if (not body_read or message["status"] >= 500) and not _closing(headers):
                    message = {**message, "headers": headers + [CLOSE]}
            await send(message)

        try:
            await self.app(scope, tracking_receive, closing_send)
        except (ClientDisconnect, ClientGone):
            return
        except Exception as e:
            if started:
                raise
            log.exception("internal error on %s %s", method_label(scope.get("method", "")), scope.get("path", ""))
            self.metrics.errors.labels("internal_error").inc()
            body = json.dumps({"error": "internal_error", "detail": f"{type(e).__name__} (see the server log)"}).encode()
            await send({"type": "http.response.start", "status": 500,
                        "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()), CLOSE]})
            await send({"type": "http.response.body", "body": body})


class BodyLimitMiddleware:
    """Refuses bodies over ``max_bytes`` before the app reads them: by Content-Length at once,
    and by counting for chunked bodies."""

    def __init__(self, app, max_bytes: int):
        self.app, self.max_bytes = app, max_bytes

    async def _refuse(self, send, detail: str) -> None:
        body = json.dumps({"error": "body_too_large", "detail": detail}).encode()
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                                (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": body})

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        limit = self.max_bytes
        for k, v in scope.get("headers", []):
            if k == b"content-length":
                try:
                    n = int(v)
                except ValueError:
                    n = -1
                if n < 0 or n > limit:
                    return await self._refuse(send, f"body of {v.decode(errors='replace')} bytes; the limit is {limit} bytes")
        seen = 0
        started = False

        async def limited_receive():
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    raise ApiError("body_too_large", f"body over the limit of {limit} bytes")
            return message

        async def tracking_send(message):
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except ApiError as e:
            if e.code != "body_too_large" or started:
                raise
            await self._refuse(send, str(e.detail))


def _json_refusal(status: int, code: str, detail: str, extra: tuple = ()) -> tuple[dict, dict]:
    body = json.dumps({"error": code, "detail": detail}).encode()
    return ({"type": "http.response.start", "status": status,
             "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()), CLOSE,
                         *extra]},
            {"type": "http.response.body", "body": body})


class _Arriving:
    __slots__ = ("conn", "counted", "since", "done")

    def __init__(self, conn):
        self.conn, self.counted, self.since, self.done = conn, 0, time.monotonic(), False

    def rate(self, now: float) -> float:
        return self.counted / max(1e-3, now - self.since)


class BodyBudgetMiddleware:
    """Bounds the bytes of request bodies that the requests in progress hold, all together
    (``max_body_bytes_in_flight``). A body's bytes count from their arrival until the request's
    answer is sent (the body is held until then: read, waiting for a slot, decoded); they count as
    they arrive, not as declared, so a stalled upload holds only what it sent.

    When a request needs room (its Content-Length before a byte is read, or its chunks as they
    arrive), the bodies still arriving slowest (fewest bytes per second so far) are answered 503
    ``bodies_over_budget`` and closed to make it (``protocol.JsonErrorH11Protocol.end_slow_body``):
    uploads that stall cannot fill the budget against robots that send whole frames. Only when the
    budget is held by bodies that have arrived (requests at work) is the request itself answered 503
    ``bodies_over_budget`` with Retry-After, and closed. Bodies stay in memory (multipart parts are
    never spooled to disk), so the budget is what the memory limit must hold (docs/DEPLOY.md)."""

    def __init__(self, app, budget_bytes: int, retry_after_s: int = 1):
        self.app, self.budget, self.retry_after_s = app, budget_bytes, retry_after_s
        self.held = 0
        self.refused = 0
        self.arriving: dict[int, _Arriving] = {}

    def _detail(self, wanted: int) -> str:
        return (f"the server holds {self.held} bytes of request bodies; {wanted} more would pass its budget of "
                f"{self.budget} bytes; retry")

    def _make_room(self, wanted: int, me: _Arriving) -> bool:
        """Closes the slowest bodies still arriving until ``wanted`` bytes fit; whether they do."""
        if self.held + wanted <= self.budget:
            return True
        now = time.monotonic()
        for other in sorted((a for a in self.arriving.values() if a is not me and not a.done and a.conn is not None),
                            key=lambda a: a.rate(now)):
            if other.conn.end_slow_body("bodies_over_budget", "closed to make room: this request's body was the "
                                        "slowest to arrive while the server's budget for bodies was full; retry",
                                        "slowest body, over the bodies' budget", self.retry_after_s):
                self.held -= other.counted
                other.counted, other.done = 0, True
                if self.held + wanted <= self.budget:
                    return True
        return self.held + wanted <= self.budget

    async def _refuse(self, send, wanted: int) -> None:
        self.refused += 1
        body = json.dumps({"error": "bodies_over_budget", "detail": self._detail(wanted)}).encode()
        await send({"type": "http.response.start", "status": 503,
                    "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                                CLOSE, (b"retry-after", str(self.retry_after_s).encode())]})
        await send({"type": "http.response.body", "body": body})

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        from scenepolicy.service.protocol import CONNECTION

        declared = 0
        for k, v in scope.get("headers", ()):
            if k == b"content-length":
                try:
                    declared = max(0, int(v))
                except ValueError:
                    declared = 0
        me = _Arriving(CONNECTION.get())
        if declared and not self._make_room(declared, me):
            return await self._refuse(send, declared)
        started = False
        self.arriving[id(me)] = me

        async def counting_receive():
            message = await receive()
            if message["type"] == "http.request":
                n = len(message.get("body", b""))
                if n:
                    if not self._make_room(n, me):
                        self.refused += 1
                        raise ApiError("bodies_over_budget", self._detail(n), headers={"Retry-After": str(self.retry_after_s)})
                    me.counted += n
                    self.held += n
                if not message.get("more_body", False):
                    me.done = True
                    self.arriving.pop(id(me), None)
            return message

        async def tracking_send(message):
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, counting_receive, tracking_send)
        except ApiError as e:
            if e.code != "bodies_over_budget" or started:
                raise
            await self._refuse(send, 0)
        finally:
            self.arriving.pop(id(me), None)
            self.held -= me.counted
            me.counted = 0


class SideRouteKeyMiddleware:
    """With API keys set, the side routes need a key too: the documentation (``/docs``, ``/redoc``,
    their assets under ``/docs/``, ``/openapi.json``) unless ``public_docs``, and ``/metrics``,
    which also takes ``metrics_key`` (a scraper's key that opens nothing else). A refusal is 401
    ``unauthorized`` like every other route's. ``/healthz`` and ``/readyz`` never need a key."""

    def __init__(self, app, auth, public_docs: bool = False, metrics_key: str | None = None,
                 openapi_url: str = "/openapi.json"):
        self.app, self.auth, self.public_docs, self.metrics_key = app, auth, public_docs, metrics_key
        self.docs = {"/docs", "/redoc", openapi_url}

    def _guarded(self, path: str) -> str | None:
        if path == "/metrics":
            return "metrics"
        if not self.public_docs and (path in self.docs or path.startswith("/docs/")):
            return "docs"
        return None

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http" and self.auth.enabled:
            which = self._guarded(scope.get("path", ""))
            if which is not None:
                from starlette.datastructures import Headers

                headers = Headers(scope=scope)
                key = self.auth.key_from(headers)
                if not (which == "metrics" and self.metrics_key and key
                        and hmac.compare_digest(key.encode(), self.metrics_key.encode())):
                    try:
                        self.auth.authenticate(headers)
                    except ApiError as e:
                        for m in _json_refusal(e.status, e.code, str(e.detail),
                                               tuple((k.lower().encode(), v.encode()) for k, v in e.headers.items())):
                            await send(m)
                        return
        await self.app(scope, receive, send)


class FramingMiddleware:
    """A request with both Content-Length and Transfer-Encoding is refused with 400 and its
    connection closed (RFC 9112 6.1: such a message may be a request-smuggling attempt); nothing
    after its head is read or answered."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http":
            names = {k for k, _ in scope.get("headers", ())}
            if b"content-length" in names and b"transfer-encoding" in names:
                for m in _json_refusal(400, "invalid_request", "malformed HTTP request (Content-Length together with "
                                       "Transfer-Encoding)"):
                    await send(m)
                return
        await self.app(scope, receive, send)


class MetricsMiddleware:
    """Counts every answer (including 413s from the body limit and 404s) by route template."""

    def __init__(self, app, metrics: Metrics):
        self.app, self.metrics = app, metrics

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        status = {"code": 500}
        t0 = time.perf_counter()

        async def send_wrapper(message):
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_wrapper)
        finally:
            route = scope.get("route")
            name = getattr(route, "path", None) or "unmatched"
            self.metrics.requests.labels(name, method_label(scope.get("method", "")), str(status["code"])).inc()
            self.metrics.request_seconds.labels(name).observe(time.perf_counter() - t0)
