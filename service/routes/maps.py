"""A robot's session: its topological semantic map (JSON or SVG), and ending it."""

from __future__ import annotations

from collections import OrderedDict
from typing import Annotated

import anyio
from fastapi import APIRouter, Depends, Request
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


class SvgRenders:
    """``map.svg`` renders: at most ``max_concurrent_svg`` at once (the others wait on the event
    loop, holding no thread), each kept per robot for its map's version (session, last update,
    node count, pending node), so a map polled again unchanged is not drawn again."""

    def __init__(self, n: int, keep: int = 256):
        self.limiter = anyio.CapacityLimiter(n)
        self.cache: OrderedDict[str, tuple[tuple, bytes]] = OrderedDict()
        self.keep = keep
        self.renders = 0

    @staticmethod
    def version(m: dict) -> tuple:
        p = m.get("pending")
        return (m.get("session_id"), m.get("updated_at"), len(m["nodes"]), m.get("dropped_nodes"),
                None if p is None else (p["node_id"], p["angle_deg"]), m.get("bundle", {}).get("version"))

    async def svg(self, robot_id: str, m: dict) -> bytes:
        v = self.version(m)
        hit = self.cache.get(robot_id)
        if hit is not None and hit[0] == v:
            self.cache.move_to_end(robot_id)
            return hit[1]
        body = await anyio.to_thread.run_sync(lambda: mapsvg.render(m).encode(), limiter=self.limiter)
        self.renders += 1
        self.cache[robot_id] = (v, body)
        self.cache.move_to_end(robot_id)
        while len(self.cache) > self.keep:
            self.cache.popitem(last=False)
        return body


def _renders(request: Request) -> SvgRenders:
    r = getattr(request.app.state, "svg_renders", None)
    if r is None:
        r = request.app.state.svg_renders = SvgRenders(request.app.state.core.settings.max_concurrent_svg)
    return r


@router.get("/v1/robots/{robot_id}/map.svg", operation_id="getMapSvg", response_class=Response,
            responses={200: {"content": {"image/svg+xml": {}}, "description": "SVG picture"}, **ROBOT_ERRORS},
            summary="The map as an SVG picture")
async def get_map_svg(request: Request, robot_id: Robot, core: Core):
    m = await anyio.to_thread.run_sync(core.map, robot_id)
    return Response(await _renders(request).svg(robot_id, m), media_type="image/svg+xml")


@router.delete("/v1/robots/{robot_id}", operation_id="deleteRobot", response_model=DeleteResponse,
               responses=error_responses(*COMMON_ERRORS, "invalid_robot_id", "unknown_robot", "robot_busy"),
               summary="End the robot's session")
def delete_robot(robot_id: Robot, core: Core):
    return core.delete(robot_id)
