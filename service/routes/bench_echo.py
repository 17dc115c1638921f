"""No-model twins of the frame routes, for measuring the HTTP limit (``bench/serving_limits.py``):
each parses its request exactly as its frame route does (the multipart form or the raw image body,
the robot id checked and authorised, the node fields parsed, by the same functions of
``service.multipart`` and ``service.parsing``) and answers one fixed body, doing no decode, no
model work, no session. Mounted only with ``--bench-endpoints`` (``SCENEPOLICY_BENCH_ENDPOINTS``),
behind the same API-key dependency and middleware as the frame routes; left out of the schema."""

from __future__ import annotations

from fastapi import APIRouter, FastAPI, Request, Security
from fastapi.responses import Response

from scenepolicy.service.deps import api_key, authenticated, get_core
from scenepolicy.service.multipart import FIELDS, read_image_request, read_raw_image
from scenepolicy.service.parsing import check_id, node_params, parse_session_id, refuse_node_fields

router = APIRouter(tags=["bench"], include_in_schema=False)

# what every bench route answers: the size of a small answer, parsed by nothing
FIXED_BODY = b'{"status":"done","bench":"echo"}'


def _answer() -> Response:
    return Response(FIXED_BODY, media_type="application/json")


def _robot(request: Request, robot_id: str | None) -> str:
    rid = check_id(robot_id, "robot_id")
    get_core(request).auth.authorise(authenticated(request), rid)
    return rid


def _query(request: Request, names) -> dict[str, str | None]:
    return {k: request.query_params.get(k) for k in names}


@router.post("/v1/bench/node")
async def bench_node(request: Request) -> Response:
    """``POST /v1/node``'s parsing, then the fixed body."""
    fields, _image = await read_image_request(request, _query(request, FIELDS[:-1]))
    _robot(request, fields.get("robot_id"))
    node_params(fields)
    return _answer()


@router.post("/v1/bench/node/{node_id}/view")
async def bench_view(request: Request, node_id: str) -> Response:
    """``POST /v1/node/{node_id}/view``'s parsing, then the fixed body."""
    fields, _image = await read_image_request(request, _query(request, ("robot_id", "session_id")))
    refuse_node_fields(fields)
    _robot(request, fields.get("robot_id"))
    check_id(node_id, "node_id")
    parse_session_id(fields.get("session_id"))
    return _answer()


@router.post("/v1/bench/robots/{robot_id}/nodes")
async def bench_robot_node(request: Request, robot_id: str) -> Response:
    """``POST /v1/robots/{robot_id}/nodes``'s parsing (raw image body, fields as query parameters)."""
    _robot(request, robot_id)
    await read_raw_image(request)
    node_params(_query(request, FIELDS[1:-1]))
    return _answer()


@router.post("/v1/bench/robots/{robot_id}/nodes/{node_id}/view")
async def bench_robot_view(request: Request, robot_id: str, node_id: str) -> Response:
    """``POST /v1/robots/{robot_id}/nodes/{node_id}/view``'s parsing."""
    _robot(request, robot_id)
    check_id(node_id, "node_id")
    await read_raw_image(request)
    parse_session_id(request.query_params.get("session_id"))
    return _answer()


def install(app: FastAPI, enabled: bool) -> None:
    """Mount the bench routes when ``enabled`` (the ``bench_endpoints`` setting)."""
    if enabled:
        app.include_router(router, dependencies=[Security(api_key)])
