"""Exception handlers: every error the service answers is ``{"error": code, "detail": ...}``
(``schemas.ErrorBody``), counted by code in the metrics."""

from __future__ import annotations

import logging

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from scenepolicy.service.schemas import ApiError

log = logging.getLogger("scenepolicy.service")

# a path or query parameter that fails the schema -> its own code (others: invalid_parameter)
PARAMETER_CODES = {"robot_id": "invalid_robot_id", "node_id": "invalid_node_id", "pose": "invalid_pose"}


def _count(request: Request, code: str) -> None:
    request.app.state.core.metrics.errors.labels(code).inc()


def error_response(e: ApiError) -> JSONResponse:
    return JSONResponse({"error": e.code, "detail": e.detail}, status_code=e.status, headers=e.headers)


async def api_error(request: Request, e: ApiError) -> JSONResponse:
    _count(request, e.code)
    return error_response(e)


async def validation_error(request: Request, e: RequestValidationError) -> JSONResponse:
    errs = e.errors()
    name = str(errs[0].get("loc", ("", ""))[-1]) if errs else ""
    code = PARAMETER_CODES.get(name, "invalid_parameter" if errs and errs[0].get("loc", ("",))[0] == "query" else "invalid_request")
    _count(request, code)
    return JSONResponse({"error": code, "detail": [
        {"loc": list(err.get("loc", ())), "msg": err.get("msg")} for err in errs]}, status_code=422)


async def http_error(request: Request, e: StarletteHTTPException) -> JSONResponse:
    code = {404: "not_found", 405: "method_not_allowed"}.get(e.status_code, "invalid_request")
    _count(request, code)
    return JSONResponse({"error": code, "detail": e.detail}, status_code=e.status_code, headers=getattr(e, "headers", None))


async def internal_error(request: Request, e: Exception) -> JSONResponse:
    log.exception("internal error on %s %s", request.method, request.url.path)
    _count(request, "internal_error")
    return JSONResponse({"error": "internal_error", "detail": f"{type(e).__name__} (see the server log)"}, status_code=500)


def install(app: FastAPI) -> None:
    app.add_exception_handler(ApiError, api_error)
    app.add_exception_handler(RequestValidationError, validation_error)
    app.add_exception_handler(StarletteHTTPException, http_error)
    app.add_exception_handler(Exception, internal_error)
