"""The HTTP API. Routes are thin: parse, authorise, then run the blocking work
(decode, ONNX Runtime, store) in the thread pool, never on the event loop.

Run with ``scenepolicy serve --bundle DIR`` or ``uvicorn --factory scenepolicy.service.app:create_app``
(settings from ``SCENEPOLICY_*`` environment variables)."""

from __future__ import annotations

import contextlib
import logging
from functools import partial

import anyio

from fastapi import Depends, FastAPI, Query, Request
from fastapi import Path as PathParam
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException

from scenepolicy.actions import ACTIONS, ANGLES
from scenepolicy.service import mapsvg
from scenepolicy.service.core import FLAG_FALSE, FLAG_TRUE, ServiceCore, check_id, parse_flag, parse_pose
from scenepolicy.service.deps import FIELDS, BodyLimitMiddleware, authenticated, read_image_request, read_raw_image
from scenepolicy.service.lookaround import parse_price
from scenepolicy.service.metrics import MetricsMiddleware
from scenepolicy.service.runtime import Runtime
from scenepolicy.service.schemas import (COMMON_ERRORS, ID_PATTERN, ID_RE, POSE_PATTERN, ApiError, DeleteResponse, LabelsResponse, MapResponse, NodeResponse,
                             ReadyResponse, error_responses)
from scenepolicy.service.settings import Settings
from scenepolicy.service.store import ANONYMOUS, BaseStore

log = logging.getLogger("scenepolicy.service")

IMAGE_ERRORS = ("missing_image", "image_corrupt", "unsupported_media_type", "unsupported_image_type", "body_too_large",
                "image_too_large", "invalid_robot_id", "invalid_parameter")

def _or_empty(pattern: str) -> str:
    return "^(?:" + pattern[1:-1] + ")?$"


_form_schema = {
    "type": "object",
    "required": ["robot_id", "image"],
    "properties": {
        "robot_id": {"type": "string", "pattern": ID_PATTERN, "example": "robot-1"},
        "image": {"type": "string", "format": "binary", "description": "JPEG or PNG (type read from the content)"},
        "node_id": {"type": "string", "pattern": _or_empty(ID_PATTERN), "example": "n7",
                    "description": "chosen by the robot; needed for idempotent retries (empty or absent: the server picks n<k>)"},
        "pose": {"type": "string", "pattern": _or_empty(POSE_PATTERN), "example": "1.5,-0.4,90",
                 "description": "x,y,yaw (yaw in degrees; plain decimal numbers), kept in the map; empty = none"},
        "new_path": {"type": "string", "enum": [*FLAG_TRUE, *FLAG_FALSE], "description": "this node starts a new path (never inherits); also restarts an expired session"},
        "abandon_pending": {"type": "string", "enum": [*FLAG_TRUE, *FLAG_FALSE], "description": "label a node still awaiting its view from its initial image and go on"},
        "session_id": {"type": "string", "pattern": ID_PATTERN, "description": "the session_id of the robot's previous answer: "
                       "if the store lost that session, the answer is 410 session_lost instead of a new session"},
        "price": {"type": "number", "minimum": 0, "maximum": 10, "example": 0.25,
                  "description": "gated bundles: price of a classifier run (reward units; higher = fewer runs). Kept as the "
                                 "robot's setting for its next nodes; default: the bundle's"},
        "turn_price": {"type": "number", "minimum": 0, "maximum": 10, "example": 0.02,
                       "description": "gated bundles: price of turning 30 degrees; kept like price"},
    },
    "additionalProperties": False,
}
_view_schema = {"type": "object", "required": ["robot_id", "image"], "additionalProperties": False,
                "properties": {k: _form_schema["properties"][k] for k in ("robot_id", "image", "session_id")}}
_binary = {"schema": {"type": "string", "format": "binary"}}


def _body(schema: dict) -> dict:
    """/v1/node and its view: a multipart form (documented). A raw image body with the fields as
    query parameters is still accepted there; /v1/robots/{robot_id}/nodes documents that form."""
    return {"requestBody": {"required": True, "content": {"multipart/form-data": {"schema": schema}}}}


def _raw_body() -> dict:
    return {"requestBody": {"required": True, "description": "the image: JPEG or PNG (type read from the content)",
                            "content": {"image/jpeg": _binary, "image/png": _binary, "application/octet-stream": _binary}}}


_QUERY_CODES = {"robot_id": "invalid_robot_id", "node_id": "invalid_node_id", "pose": "invalid_pose"}


UNAUTHENTICATED_ROUTES = ("/healthz", "/readyz", "/metrics")


def _document_security(app: FastAPI) -> None:
    """With API keys on, the schema says every route but the ops ones needs a key (so schema-driven
    clients and fuzzers know it)."""
    plain = app.openapi

    def openapi():
        if app.openapi_schema:
            return app.openapi_schema
        spec = plain()
        spec.setdefault("components", {})["securitySchemes"] = {
            "ApiKey": {"type": "apiKey", "in": "header", "name": "X-API-Key"},
            "Bearer": {"type": "http", "scheme": "bearer"},
        }
        for path, ops in spec.get("paths", {}).items():
            if path in UNAUTHENTICATED_ROUTES:
                continue
            for op in ops.values():
                op["security"] = [{"ApiKey": []}, {"Bearer": []}]
        app.openapi_schema = spec
        return spec

    app.openapi = openapi


def _error_response(e: ApiError) -> JSONResponse:
    return JSONResponse({"error": e.code, "detail": e.detail}, status_code=e.status, headers=e.headers)


def create_app(settings: Settings | None = None, runtime: Runtime | None = None, store: BaseStore | None = None) -> FastAPI:
    settings = settings or Settings()
    core = ServiceCore(settings, runtime=runtime, store=store)

    @contextlib.asynccontextmanager
    async def lifespan(app):
        yield
        core.close()

    app = FastAPI(
        title="scenepolicy",
        version=core.runtime.describe()["version"],
        description=(
            "Labels each node of a robot's topological map with its scene type. A DQN policy decides per node: "
            "inherit the previous label, or rotate by -60/-30/0/+30/+60 degrees and classify. Angles: negative = "
            "counter-clockwise, positive = clockwise, seen from above. Every error answers "
            "`{\"error\": code, \"detail\": ...}` and leaves the robot's session unchanged."
        ),
        lifespan=lifespan,
    )
    app.state.core = core
    ops_limiter = anyio.CapacityLimiter(2)
    if core.auth.enabled:
        _document_security(app)
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes)
    app.add_middleware(MetricsMiddleware, metrics=core.metrics)

    @app.exception_handler(ApiError)
    async def _api_error(request: Request, e: ApiError):
        core.metrics.errors.labels(e.code).inc()
        return _error_response(e)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, e: RequestValidationError):
        errs = e.errors()
        name = str(errs[0].get("loc", ("", ""))[-1]) if errs else ""
        code = _QUERY_CODES.get(name, "invalid_parameter" if errs and errs[0].get("loc", ("",))[0] == "query" else "invalid_request")
        core.metrics.errors.labels(code).inc()
        return JSONResponse({"error": code, "detail": [
            {"loc": list(err.get("loc", ())), "msg": err.get("msg")} for err in errs]}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, e: StarletteHTTPException):
        code = {404: "not_found", 405: "method_not_allowed"}.get(e.status_code, "invalid_request")
        core.metrics.errors.labels(code).inc()
        return JSONResponse({"error": code, "detail": e.detail}, status_code=e.status_code, headers=getattr(e, "headers", None))

    @app.exception_handler(Exception)
    async def _internal(request: Request, e: Exception):
        log.exception("internal error on %s %s", request.method, request.url.path)
        core.metrics.errors.labels("internal_error").inc()
        return JSONResponse({"error": "internal_error", "detail": f"{type(e).__name__} (see the server log)"}, status_code=500)

    def _session_id(fields: dict) -> str | None:
        v = fields.get("session_id")
        if v in (None, ""):
            return None
        if not ID_RE.fullmatch(v):
            raise ApiError("invalid_parameter", f"session_id {v[:80]!r} is not a session id")
        return v

    def _owner(allowed) -> str:
        return getattr(allowed, "owner", ANONYMOUS)

    def _answer(result: tuple[dict, bool]) -> JSONResponse:
        answer, replayed = result
        return JSONResponse(answer, headers={"Idempotent-Replay": "true" if replayed else "false"})

    node_errors = error_responses(*COMMON_ERRORS, *IMAGE_ERRORS, "invalid_node_id", "invalid_pose", "view_pending",
                                  "node_exists", "session_expired", "session_lost", "session_limit", "robot_busy")

    async def _node(request, allowed, fields: dict, data: bytes) -> JSONResponse:
        rid = check_id(fields.get("robot_id"), "robot_id")
        core.auth.authorise(allowed, rid)
        nid = None if fields.get("node_id") in (None, "") else check_id(fields["node_id"], "node_id")
        p = parse_pose(fields.get("pose"))
        np_ = parse_flag(fields.get("new_path"), "new_path")
        ab = parse_flag(fields.get("abandon_pending"), "abandon_pending")
        sid = _session_id(fields)
        prices = (parse_price(fields.get("price"), "price"), parse_price(fields.get("turn_price"), "turn_price"))
        return _answer(await run_in_threadpool(partial(core.node, prices=prices), rid, data, nid, p, np_, ab, sid, _owner(allowed)))

    async def _view(request, allowed, robot_id, node_id: str, fields: dict, data: bytes) -> JSONResponse:
        for k in ("node_id", "pose", "new_path", "abandon_pending", "price", "turn_price"):
            if fields.get(k) not in (None, ""):
                raise ApiError("invalid_parameter", f"{k!r} does not belong to a view request")
        rid = check_id(robot_id, "robot_id")
        core.auth.authorise(allowed, rid)
        nid = check_id(node_id, "node_id")
        return _answer(await run_in_threadpool(core.view, rid, nid, data, _session_id(fields)))

    def _query(request: Request, names) -> dict:
        return {k: request.query_params.get(k) for k in names}

    node_errors = error_responses(*COMMON_ERRORS, *IMAGE_ERRORS, "invalid_node_id", "invalid_pose", "view_pending",
                                  "node_exists", "session_expired", "session_lost", "session_limit", "robot_busy")

    @app.post("/v1/node", response_model=NodeResponse, responses=node_errors, openapi_extra=_body(_form_schema),
              summary="Send the initial image of a new node", tags=["nodes"])
    async def post_node(request: Request, allowed=Depends(authenticated)):
        """Runs the policy on (previous node's cached initial image, this image). Answers
        `inherit` / `recognize` (done) or `rotate` with `status: awaiting_view`: turn by
        `angle_deg` (negative = counter-clockwise) and POST the new image to
        `/v1/node/{node_id}/view`. The same robot + node_id + image bytes (+ pose and new_path)
        again returns the stored answer (header `Idempotent-Replay: true`) without advancing the
        session. A raw image body with the fields as query parameters is accepted too (see
        `POST /v1/robots/{robot_id}/nodes`, which documents that form)."""
        fields, data = await read_image_request(request, _query(request, FIELDS[:-1]))
        return await _node(request, allowed, fields, data)

    @app.post("/v1/robots/{robot_id}/nodes", response_model=NodeResponse, responses=node_errors,
              openapi_extra=_raw_body(), summary="Send the initial image of a new node (raw image body)", tags=["nodes"])
    async def post_robot_node(
        request: Request,
        robot_id: str = PathParam(pattern=ID_PATTERN, examples=["robot-1"]),
        allowed=Depends(authenticated),
        node_id: str | None = Query(None, pattern=ID_PATTERN, description="node id chosen by the robot (needed for retries)"),
        pose: str | None = Query(None, pattern=POSE_PATTERN, description="x,y,yaw (degrees)", examples=["1.5,-0.4,90"]),
        new_path: bool = Query(False, description="this node starts a new path"),
        abandon_pending: bool = Query(False, description="label a pending node from its initial image first"),
        session_id: str | None = Query(None, pattern=ID_PATTERN, description="the session_id of the previous answer"),
        price: float | None = Query(None, ge=0, le=10, description="gated bundles: price of a classifier run (kept for the robot)"),
        turn_price: float | None = Query(None, ge=0, le=10, description="gated bundles: price of a 30-degree turn (kept like price)"),
    ):
        """`POST /v1/node` with the image as the body and the robot in the path."""
        data = await read_raw_image(request)
        fields = dict(robot_id=robot_id, node_id=node_id, pose=pose, new_path=str(new_path), abandon_pending=str(abandon_pending),
                      session_id=session_id, price=None if price is None else str(price),
                      turn_price=None if turn_price is None else str(turn_price))
        return await _node(request, allowed, fields, data)

    view_errors = error_responses(*COMMON_ERRORS, *IMAGE_ERRORS, "invalid_node_id", "unknown_robot", "unknown_node",
                                  "node_already_labelled", "session_expired", "session_lost", "robot_busy")

    @app.post("/v1/node/{node_id}/view", response_model=NodeResponse, responses=view_errors,
              openapi_extra=_body(_view_schema), summary="Send the post-rotation view of a pending node", tags=["nodes"])
    async def post_view(request: Request, node_id: str = PathParam(pattern=ID_PATTERN), allowed=Depends(authenticated)):
        """The image after turning by the `angle_deg` of the `rotate` answer; classified, it gives
        the node's label and score. Retrying with the same image returns the stored answer."""
        fields, data = await read_image_request(request, _query(request, ("robot_id", "session_id")))
        return await _view(request, allowed, fields.get("robot_id"), node_id, fields, data)

    @app.post("/v1/robots/{robot_id}/nodes/{node_id}/view", response_model=NodeResponse, responses=view_errors,
              openapi_extra=_raw_body(), summary="Send the post-rotation view of a pending node (raw image body)",
              tags=["nodes"])
    async def post_robot_view(
        request: Request,
        robot_id: str = PathParam(pattern=ID_PATTERN, examples=["robot-1"]),
        node_id: str = PathParam(pattern=ID_PATTERN),
        allowed=Depends(authenticated),
        session_id: str | None = Query(None, pattern=ID_PATTERN, description="the session_id of the previous answer"),
    ):
        data = await read_raw_image(request)
        return await _view(request, allowed, robot_id, node_id, {"session_id": session_id}, data)

    robot_errors = error_responses(*COMMON_ERRORS, "invalid_robot_id", "unknown_robot", "session_expired")

    def _robot(robot_id: str, allowed) -> str:
        rid = check_id(robot_id, "robot_id")
        core.auth.authorise(allowed, rid)
        return rid

    @app.get("/v1/robots/{robot_id}/map", response_model=MapResponse, responses=robot_errors, tags=["maps"],
             summary="The robot's topological semantic map (JSON)")
    def get_map(robot_id: str = PathParam(pattern=ID_PATTERN), allowed=Depends(authenticated)):
        """Nodes with label, label distribution, score, decision, inherited/recognised, pose and
        timestamps; edges between consecutive nodes of a path; the pending node if any. Reading
        does not refresh the session's TTL."""
        return core.map(_robot(robot_id, allowed))

    @app.get("/v1/robots/{robot_id}/map.svg", responses={200: {"content": {"image/svg+xml": {}}, "description": "SVG picture"},
                                                           **robot_errors}, tags=["maps"], summary="The map as an SVG picture",
             response_class=Response)
    def get_map_svg(robot_id: str = PathParam(pattern=ID_PATTERN), allowed=Depends(authenticated)):
        return Response(mapsvg.render(core.map(_robot(robot_id, allowed))), media_type="image/svg+xml")

    @app.delete("/v1/robots/{robot_id}", response_model=DeleteResponse, responses=error_responses(*COMMON_ERRORS,
                "invalid_robot_id", "unknown_robot", "robot_busy"), tags=["maps"], summary="End the robot's session")
    def delete_robot(robot_id: str = PathParam(pattern=ID_PATTERN), allowed=Depends(authenticated)):
        return core.delete(_robot(robot_id, allowed))

    @app.get("/v1/labels", response_model=LabelsResponse, responses=error_responses("unauthorized"), tags=["info"])
    def labels(allowed=Depends(authenticated)):
        return {"labels": list(core.runtime.labels), "actions": list(ACTIONS), "angles_deg": list(ANGLES),
                "bundle": core.runtime.describe()}

    @app.get("/healthz", tags=["ops"], summary="Liveness")
    async def healthz():
        return {"status": "ok"}

    @app.get("/readyz", response_model=ReadyResponse, tags=["ops"], summary="Readiness: bundle loaded, warmed up, store reachable",
             responses={503: {"model": ReadyResponse, "description": "not ready (see detail)"}})
    async def readyz():
        # its own small thread budget: requests waiting for busy robots never delay readiness probes
        info = await anyio.to_thread.run_sync(core.readiness, limiter=ops_limiter)
        return JSONResponse(info, status_code=200 if info["ready"] else 503)

    @app.get("/metrics", tags=["ops"], summary="Prometheus metrics", response_class=Response)
    def metrics():
        return Response(core.metrics.render(), media_type=core.metrics.content_type)

    return app
