"""Reading a frame request's body: a multipart form (``POST /v1/node`` and its view) or a raw
image body (``POST /v1/robots/{robot_id}/nodes`` and its view), with the limits checked while
reading; and the OpenAPI schema of the multipart forms, generated from the form models of
``service.schemas`` so that the schema and this parser name the same fields.

The form's text fields come back as text, for ``service.parsing``. The multipart routes also
accept a raw image body with the fields as query parameters (the form of earlier clients; not in
the schema); a field given both ways must have one value.
"""

from __future__ import annotations

from typing import Any

from fastapi import Request
from pydantic import BaseModel
from starlette.datastructures import UploadFile
from starlette.requests import ClientDisconnect

from scenepolicy.service.schemas import ApiError, NodeQuery

RAW_TYPES = ("image/jpeg", "image/png", "application/octet-stream")
FIELDS = ("robot_id", *NodeQuery.model_fields, "image")  # every field a form may have
EMPTY_REFUSED = ("new_path", "abandon_pending", "session_id")  # other text fields: empty = absent
MAX_PART_BYTES = 64 * 1024  # a text field; the image part is bounded by the body limit


def _content_type(request: Request) -> str:
    return (request.headers.get("content-type") or "").split(";")[0].strip().lower()


async def read_image_request(request: Request, query: dict[str, str | None]) -> tuple[dict[str, str | None], bytes]:
    """The image and the fields, from a multipart form or a raw image body with query parameters."""
    ctype = _content_type(request)
    fields = dict(query)
    if ctype == "multipart/form-data":
        try:
            form = await request.form(max_files=1, max_fields=len(FIELDS), max_part_size=MAX_PART_BYTES)
        except (ApiError, ClientDisconnect):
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
                    if values[0] == "" and key in EMPTY_REFUSED:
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
    ctype = _content_type(request)
    if ctype not in RAW_TYPES:
        raise ApiError("unsupported_media_type",
                       f"Content-Type {ctype or '(none)'!r}: send the image as a raw image/jpeg or image/png body")
    return await request.body()


def _or_empty(pattern: str) -> str:
    return "^(?:" + pattern[1:-1] + ")?$"


def form_schema(model: type[BaseModel]) -> dict[str, Any]:
    """The multipart schema of a form model: its fields with their types, constraints and
    descriptions; an optional text field may also be empty (= absent) unless this parser refuses
    that (``EMPTY_REFUSED``)."""
    schema = model.model_json_schema()
    required = list(schema.get("required", ()))
    props: dict[str, Any] = {}
    for name in sorted(schema["properties"], key=lambda n: (n not in required, FIELDS.index(n))):
        p = dict(schema["properties"][name])
        p.pop("title", None)
        p.pop("default", None)
        branches = p.pop("anyOf", None)
        if branches:  # `X | None`: a form field is either sent or left out
            p = {**next(b for b in branches if b.get("type") != "null"), **p}
        if name not in required and "pattern" in p and name not in EMPTY_REFUSED:
            p["pattern"] = _or_empty(p["pattern"])
            p["description"] = p.get("description", "") + "; empty = absent"
        props[name] = p
    return {"type": "object", "required": required, "properties": props, "additionalProperties": False}


def multipart_body(model: type[BaseModel]) -> dict[str, Any]:
    """``openapi_extra`` of a multipart route."""
    return {"requestBody": {"required": True, "content": {"multipart/form-data": {"schema": form_schema(model)}}}}


_binary = {"schema": {"type": "string", "format": "binary"}}


def raw_image_body() -> dict[str, Any]:
    """``openapi_extra`` of a raw-body route."""
    return {"requestBody": {"required": True, "description": "the image: JPEG or PNG (type read from the content)",
                            "content": {"image/jpeg": _binary, "image/png": _binary, "application/octet-stream": _binary}}}

