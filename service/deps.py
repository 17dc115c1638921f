"""FastAPI dependencies and request parsing shared by the routes."""

from __future__ import annotations

from fastapi import Request
from starlette.datastructures import UploadFile

from scenepolicy.service.core import ServiceCore
from scenepolicy.service.schemas import ApiError

RAW_TYPES = ("image/jpeg", "image/png", "application/octet-stream")
FIELDS = ("robot_id", "node_id", "pose", "new_path", "abandon_pending", "session_id", "price", "turn_price", "image")


def get_core(request: Request) -> ServiceCore:
    return request.app.state.core


async def authenticated(request: Request) -> list[str] | None:
    """401 before the body is read; the robot check (403) follows once robot_id is known."""
    return request.app.state.core.auth.authenticate(request.headers)


async def read_image_request(request: Request, query: dict[str, str | None]) -> tuple[dict[str, str | None], bytes]:
    """The image and the fields, from a multipart form or a raw image body with query parameters."""
    ctype = (request.headers.get("content-type") or "").split(";")[0].strip().lower()
    fields = dict(query)
    if ctype == "multipart/form-data":
        try:
            form = await request.form(max_files=1, max_fields=len(FIELDS), max_part_size=64 * 1024)
        except ApiError:
            raise
        except Exception as e:  # starlette answers malformed multipart with HTTPException(400)
            raise ApiError("invalid_request", f"malformed multipart body: {getattr(e, 'detail', e)}") from None
        try:
            for key in form.keys():
                values = form.getlist(key)
                if key not in FIELDS:
                    raise ApiError("invalid_parameter", f"unknown form field {key!r}; fields are {', '.join(FIELDS)}")
                if len(values) > 1:
                    raise ApiError("invalid_parameter", f"form field {key!r} given {len(values)} times")
                if key != "image":
                    if not isinstance(values[0], str):
                        raise ApiError("invalid_parameter", f"form field {key!r} must be text, not a file")
                    if values[0] == "" and key in ("new_path", "abandon_pending", "session_id"):
                        raise ApiError("invalid_parameter", f"form field {key!r} is empty (leave it out instead)")
                    if query.get(key) not in (None, "", values[0]):
                        raise ApiError("invalid_parameter", f"{key!r} given as a query parameter and a form field with different values")
                    fields[key] = values[0]
            upload = form.get("image")
            if upload is None:
                raise ApiError("missing_image", "multipart field `image` (a JPEG or PNG file) is missing")
            if not isinstance(upload, UploadFile):
                raise ApiError("missing_image", "multipart field `image` must be a file part, not text")
            data = await upload.read()
        finally:
            await form.close()
        return fields, data
    if ctype in RAW_TYPES:
        return fields, await request.body()
    raise ApiError("unsupported_media_type",
                   f"Content-Type {ctype or '(none)'!r}: send multipart/form-data or a raw image/jpeg or image/png body")


async def read_raw_image(request: Request) -> bytes:
    """A raw image body (``image/jpeg``, ``image/png`` or ``application/octet-stream``)."""
    ctype = (request.headers.get("content-type") or "").split(";")[0].strip().lower()
    if ctype not in RAW_TYPES:
        raise ApiError("unsupported_media_type",
                       f"Content-Type {ctype or '(none)'!r}: send the image as a raw image/jpeg or image/png body")
    return await request.body()


class BodyLimitMiddleware:
    """Refuses bodies over ``max_bytes`` before the app reads them: by Content-Length at once,
    and by counting for chunked bodies."""

    def __init__(self, app, max_bytes: int):
        self.app, self.max_bytes = app, max_bytes

    async def _refuse(self, send, detail: str) -> None:
        import json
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
