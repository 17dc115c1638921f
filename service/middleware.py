"""The service's ASGI middleware: the body limit (checked before the app reads a body) and the
request metrics (every answer, the body limit's 413s and unrouted 404s included)."""

from __future__ import annotations

import json
import time

from scenepolicy.service.metrics import Metrics
from scenepolicy.service.schemas import ApiError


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
            self.metrics.requests.labels(name, scope.get("method", ""), str(status["code"])).inc()
            self.metrics.request_seconds.labels(name).observe(time.perf_counter() - t0)
