"""The service's ASGI middleware: the body limit (checked before the app reads a body), the byte
budget of the bodies held at once, the framing check (Content-Length with Transfer-Encoding), the
request metrics (every answer, the body limit's 413s and unrouted 404s included), and the
connection's end on error paths (``Connection: close`` whenever the server closes after an answer)."""

from __future__ import annotations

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


class BodyBudgetMiddleware:
    """Bounds the bytes of request bodies that the requests in progress hold, all together
    (``max_body_bytes_in_flight``). A body's bytes count from their arrival until the request's
    answer is sent (the body is held until then: read, waiting for a slot, decoded). A request whose
    Content-Length would take the total past the budget is answered 503 ``bodies_over_budget`` with
    Retry-After before its body is read; one whose arriving bytes would (a chunked body, or many
    bodies admitted at once) is answered the same as soon as they arrive. Its connection is closed
    either way. Bytes count as they arrive, not as declared, so a stalled upload holds only what it
    sent (and for at most ``body_timeout_s``). Bodies stay in memory (multipart parts are never
    spooled to disk), so the budget is what the memory limit must hold (docs/DEPLOY.md)."""

    def __init__(self, app, budget_bytes: int, retry_after_s: int = 1):
        self.app, self.budget, self.retry_after_s = app, budget_bytes, retry_after_s
        self.held = 0
        self.refused = 0

    def _refusal(self, wanted: int) -> tuple[dict, dict]:
        self.refused += 1
        return _json_refusal(503, "bodies_over_budget", f"the server holds {self.held} bytes of request bodies; "
                             f"{wanted} more would pass its budget of {self.budget} bytes; retry",
                             ((b"retry-after", str(self.retry_after_s).encode()),))

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        declared = 0
        for k, v in scope.get("headers", ()):
            if k == b"content-length":
                try:
                    declared = max(0, int(v))
                except ValueError:
                    declared = 0
        if declared and self.held + declared > self.budget:
            for m in self._refusal(declared):
                await send(m)
            return
        counted = 0
        started = False

        async def counting_receive():
            nonlocal counted
            message = await receive()
            if message["type"] == "http.request":
                n = len(message.get("body", b""))
                if n:
                    if self.held + n > self.budget:
                        self.refused += 1
                        raise ApiError("bodies_over_budget", f"the server holds {self.held} bytes of request bodies; "
                                       f"{n} more would pass its budget of {self.budget} bytes; retry",
                                       headers={"Retry-After": str(self.retry_after_s)})
                    counted += n
                    self.held += n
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
            body = json.dumps({"error": e.code, "detail": e.detail}).encode()
            await send({"type": "http.response.start", "status": e.status,
                        "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                                    CLOSE, (b"retry-after", str(self.retry_after_s).encode())]})
            await send({"type": "http.response.body", "body": body})
        finally:
            self.held -= counted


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
