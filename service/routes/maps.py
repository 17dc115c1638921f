"""A robot's session: its topological semantic map (JSON or SVG), and ending it."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends
from fastapi.responses import Response

from scenepolicy.service import mapsvg
from scenepolicy.service.core import ServiceCore
from scenepolicy.service.deps import authorised_robot, get_core
from scenepolicy.service.schemas import COMMON_ERRORS, DeleteResponse, MapResponse, error_responses

router = APIRouter(tags=["maps"])

Core = Annotated[ServiceCore, Depends(get_core)]
Robot = Annotated[str, Depends(authorised_robot)]
ROBOT_ERRORS = error_responses(*COMMON_ERRORS, "invalid_robot_id", "unknown_robot", "session_expired")


@router.get("/v1/robots/{robot_id}/map", operation_id="getMap", response_model=MapResponse, responses=ROBOT_ERRORS,
            summary="The robot's topological semantic map (JSON)")
def get_map(robot_id: Robot, core: Core):
    """Nodes with label, label distribution, score, decision, inherited/recognised, pose and
    timestamps; edges between consecutive nodes of a path; the pending node if any. Reading
    does not refresh the session's TTL."""
    return core.map(robot_id)


@router.get("/v1/robots/{robot_id}/map.svg", operation_id="getMapSvg", response_class=Response,
            responses={200: {"content": {"image/svg+xml": {}}, "description": "SVG picture"}, **ROBOT_ERRORS},
            summary="The map as an SVG picture")
def get_map_svg(robot_id: Robot, core: Core):
    return Response(mapsvg.render(core.map(robot_id)), media_type="image/svg+xml")


@router.delete("/v1/robots/{robot_id}", operation_id="deleteRobot", response_model=DeleteResponse,
               responses=error_responses(*COMMON_ERRORS, "invalid_robot_id", "unknown_robot", "robot_busy"),
               summary="End the robot's session")
def delete_robot(robot_id: Robot, core: Core):
    return core.delete(robot_id)
