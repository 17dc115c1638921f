"""FastAPI dependencies of the routes, and nothing else: the service core, the API key, the
robot a map route names.

API keys are the two schemes of ``fastapi.security`` (``X-API-Key`` and ``Authorization: Bearer``),
so the OpenAPI schema declares them (``securitySchemes``: Swagger UI's Authorize button, auth in
generated clients). ``create_app`` puts ``api_key`` on every router but the ops one, keys set or
not: without keys the schema says they are optional (``service.openapi``) and any request passes.
The key is checked before the body is read (401); the robot check (403) follows once the robot id
is known."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request, Security
from fastapi import Path as PathParam
from fastapi.security import APIKeyHeader, HTTPAuthorizationCredentials, HTTPBearer

from scenepolicy.service.auth import Grant
from scenepolicy.service.core import ServiceCore
from scenepolicy.service.parsing import check_id
from scenepolicy.service.schemas import ID_PATTERN

api_key_header = APIKeyHeader(name="X-API-Key", scheme_name="ApiKey", auto_error=False,
                              description="an API key of the service (`--api-key`, `--keys-file`)")
bearer_token = HTTPBearer(scheme_name="Bearer", auto_error=False,
                          description="the same API key as `Authorization: Bearer <key>`")

RobotIdPath = Annotated[str, PathParam(pattern=ID_PATTERN, description="the robot", examples=["robot-1"])]
NodeIdPath = Annotated[str, PathParam(pattern=ID_PATTERN, description="the node awaiting its view", examples=["n3"])]


def get_core(request: Request) -> ServiceCore:
    return request.app.state.core


def authenticated(request: Request) -> Grant | None:
    """The robots the request's key may use (None: keys are off); 401 for a missing or unknown key.
    Checked once per request."""
    if not hasattr(request.state, "grant"):
        request.state.grant = get_core(request).auth.authenticate(request.headers)
    return request.state.grant


async def api_key(
    grant: Annotated[Grant | None, Depends(authenticated)],
    _key: Annotated[str | None, Security(api_key_header)],
    _bearer: Annotated[HTTPAuthorizationCredentials | None, Security(bearer_token)],
) -> Grant | None:
    """The routers' dependency. The two schemes document the headers;
    ``Auth.key_from`` reads them (a Bearer key first, as a client sending both means it)."""
    return grant


def authorised_robot(robot_id: RobotIdPath, grant: Annotated[Grant | None, Depends(authenticated)],
                     core: Annotated[ServiceCore, Depends(get_core)]) -> str:
    """The path's robot id, once the key may use it (403 otherwise)."""
    rid = check_id(robot_id, "robot_id")
    core.auth.authorise(grant, rid)
    return rid
