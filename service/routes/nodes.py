"""The frames: a new node's initial image and the view after a turn, each as a multipart form
(``POST /v1/node``, ``POST /v1/node/{node_id}/view``) or as a raw image body with the robot in
the path (``POST /v1/robots/{robot_id}/nodes``, ``.../nodes/{node_id}/view``). Each route
parses and authorises, then runs the blocking work (decode, ONNX Runtime, store) in the thread
pool, never on the event loop. While it runs, a watch on the connection marks the request
abandoned when its client goes away (``fairshare.Abandon``): a request still waiting for a decode
or inference slot then leaves the queue without taking one."""

from __future__ import annotations

import asyncio
import contextlib
import time
from functools import partial
from typing import Annotated

import anyio
from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import JSONResponse

from scenepolicy.service.auth import Grant
from scenepolicy.service.core import ServiceCore
from scenepolicy.service.deps import NodeIdPath, RobotIdPath, authenticated, get_core
from scenepolicy.service.fairshare import ABANDON, FRAME_PIXELS, SMALL_FRAME_PIXELS, Abandon, ClientGone, FairQueue
from scenepolicy.service.images import pixels
from scenepolicy.service.multipart import FIELDS, multipart_body, raw_image_body, read_image_request, read_raw_image
from scenepolicy.service.parsing import (NodeParams, check_id, node_params, parse_pose, parse_price, parse_session_id,
                                         parse_threshold, refuse_node_fields)
from scenepolicy.service.schemas import (COMMON_ERRORS, ApiError, NodeForm, NodeQuery, NodeResponse, ViewForm, ViewQuery,
                                         error_responses)
from scenepolicy.service.store import ANONYMOUS

router = APIRouter(tags=["nodes"])

IMAGE_ERRORS = ("missing_image", "image_corrupt", "unsupported_media_type", "unsupported_image_type", "body_too_large",
                "image_too_large", "image_too_complex", "bodies_over_budget", "invalid_robot_id", "invalid_parameter")
NODE_ERRORS = error_responses(*COMMON_ERRORS, *IMAGE_ERRORS, "invalid_node_id", "invalid_pose", "view_pending",
                              "node_exists", "session_expired", "session_lost", "session_limit", "robot_busy",
                              "store_outcome_unknown")
VIEW_ERRORS = error_responses(*COMMON_ERRORS, *IMAGE_ERRORS, "invalid_node_id", "unknown_robot", "unknown_node",
                              "node_already_labelled", "session_expired", "session_lost", "robot_busy",
                              "store_outcome_unknown")

Core = Annotated[ServiceCore, Depends(get_core)]
Allowed = Annotated[Grant | None, Depends(authenticated)]


def _robot(core: ServiceCore, allowed: Grant | None, robot_id: str | None) -> str:
    rid = check_id(robot_id, "robot_id")
    core.auth.authorise(allowed, rid)
    return rid


def _robot_before_body(core: ServiceCore, allowed: Grant | None, request: Request) -> None:
    """The multipart routes learn the robot from the form; given as a query parameter it is checked
    before the body is read."""
    if request.query_params.get("robot_id"):
        _robot(core, allowed, request.query_params["robot_id"])


def _answer(result: tuple[dict, bool]) -> JSONResponse:
    answer, replayed = result
    return JSONResponse(answer, headers={"Idempotent-Replay": "true" if replayed else "false"})


async def _watch(request: Request, abandon: Abandon) -> None:
    """Waits for the client to go away (the body was read: the next message is the disconnect)."""
    while True:
        message = await request.receive()
        if message["type"] == "http.disconnect":
            abandon.set()
            return


async def _run(request: Request, fn, who: tuple[str, str], data: bytes, mid_turn: bool = False):
    """``fn`` on a thread once the fair queue (``fairshare.FairQueue``) gives the request a place;
    while it waits it holds no thread. A frame of at most ``SMALL_FRAME_PIXELS`` (its header) takes
    a general place when one is free, else one of the places kept for such frames. Abandoned (``fairshare.ClientGone``) if the client goes away
    while it waits, in the queue or for a slot on its thread. The queue's wait is added to the
    answer's ``queued`` stage."""
    px = pixels(data)
    FRAME_PIXELS.set(px)  # the decode slots' lane for small frames (fairshare.DecodeSlots)
    queue: FairQueue = request.app.state.frames
    small: FairQueue = request.app.state.small_frames
    cap = request.app.state.core.settings.max_lock_waiters_per_robot + 1  # its lock's holder and waiters
    if queue.of_robot(who[1]) + small.of_robot(who[1]) >= cap:  # the store would refuse them: at once, no place held
        raise ApiError("robot_busy", f"robot {who[1]} is busy and other requests already wait for it; retry",  # as the store says
                       headers={"Retry-After": "1"})
    if px is not None and px <= SMALL_FRAME_PIXELS and (queue.free <= 0 or queue.waiting):
        queue = request.app.state.small_frames  # places kept for camera frames: never behind 4096x4096 ones
    abandon = Abandon()
    token = ABANDON.set(abandon)
    watch = asyncio.ensure_future(_watch(request, abandon))
    try:
        place = asyncio.ensure_future(queue.acquire(who, mid_turn))
        await asyncio.wait({place, watch}, return_when=asyncio.FIRST_COMPLETED)
        if not place.done() or place.cancelled():
            place.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await place
            raise ClientGone()
        waited = place.result()
        t0 = time.monotonic()
        try:
            answer, replayed = await anyio.to_thread.run_sync(fn, limiter=queue.limiter)
        finally:
            queue.release(who, time.monotonic() - t0)
        if waited and isinstance(answer.get("timings_ms"), dict):
            answer = {**answer, "timings_ms": {**answer["timings_ms"]}}
            t = answer["timings_ms"]
            t["queued"] = round(t.get("queued", 0.0) + waited * 1000, 3)
            t["total"] = round(t.get("total", 0.0) + waited * 1000, 3)
        return answer, replayed
    finally:
        ABANDON.reset(token)
        watch.cancel()


async def _node(request: Request, core: ServiceCore, allowed: Grant | None, robot_id: str, p: NodeParams, data: bytes) -> JSONResponse:
    owner = getattr(allowed, "owner", ANONYMOUS)
    run = partial(core.node, robot_id, data, node_id=p.node_id, pose=p.pose, new_path=p.new_path,
                  abandon_pending=p.abandon_pending, session_id=p.session_id, owner=owner, prices=(p.price, p.turn_price),
                  unknown_below=p.unknown_below)
    return _answer(await _run(request, run, (owner, robot_id), data))


def _query(request: Request, names) -> dict[str, str | None]:
    return {k: request.query_params.get(k) for k in names}


@router.post("/v1/node", operation_id="postNode", response_model=NodeResponse, responses=NODE_ERRORS,
             openapi_extra=multipart_body(NodeForm), summary="Send the initial image of a new node")
async def post_node(request: Request, core: Core, allowed: Allowed):
    """Runs the policy on (previous node's cached initial image, this image). Answers
    `inherit` / `recognize` (done) or `rotate` with `status: awaiting_view`: turn by
    `angle_deg` (negative = counter-clockwise) and POST the new image to
    `/v1/node/{node_id}/view`. The same robot + node_id + image bytes (+ pose and new_path)
    again returns the stored answer (header `Idempotent-Replay: true`) without advancing the
    session. To send the image as the raw body instead, use `POST /v1/robots/{robot_id}/nodes`."""
    _robot_before_body(core, allowed, request)
    fields, data = await read_image_request(request, _query(request, FIELDS[:-1]))
    rid = _robot(core, allowed, fields.get("robot_id"))
    return await _node(request, core, allowed, rid, node_params(fields), data)


@router.post("/v1/robots/{robot_id}/nodes", operation_id="postRobotNode", response_model=NodeResponse,
             responses=NODE_ERRORS, openapi_extra=raw_image_body(),
             summary="Send the initial image of a new node (raw image body)")
async def post_robot_node(request: Request, core: Core, allowed: Allowed, robot_id: RobotIdPath,
                          query: Annotated[NodeQuery, Query()]):
    """`POST /v1/node` with the image as the body, the robot in the path and the other fields as
    query parameters."""
    rid = _robot(core, allowed, robot_id)  # before the body is read: another robot's key reads none of it
    data = await read_raw_image(request)
    p = NodeParams(node_id=query.node_id, pose=parse_pose(query.pose), new_path=query.new_path,
                   abandon_pending=query.abandon_pending, session_id=query.session_id,
                   price=parse_price(request.query_params.get("price"), "price"),
                   turn_price=parse_price(request.query_params.get("turn_price"), "turn_price"),
                   unknown_below=parse_threshold(request.query_params.get("unknown_below"), "unknown_below"))
    return await _node(request, core, allowed, rid, p, data)


async def _view(request: Request, core: ServiceCore, allowed: Grant | None, robot_id: str | None, node_id: str,
                session_id: str | None, data: bytes) -> JSONResponse:
    rid = _robot(core, allowed, robot_id)
    nid = check_id(node_id, "node_id")
    owner = getattr(allowed, "owner", ANONYMOUS)
    return _answer(await _run(request, partial(core.view, rid, nid, data, parse_session_id(session_id), owner),
                              (owner, rid), data, mid_turn=True))


@router.post("/v1/node/{node_id}/view", operation_id="postView", response_model=NodeResponse, responses=VIEW_ERRORS,
             openapi_extra=multipart_body(ViewForm), summary="Send the post-rotation view of a pending node")
async def post_view(request: Request, core: Core, allowed: Allowed, node_id: NodeIdPath):
    """The image after turning by the `angle_deg` of the `rotate` answer; classified, it gives
    the node's label and score. Retrying with the same image returns the stored answer."""
    _robot_before_body(core, allowed, request)
    fields, data = await read_image_request(request, _query(request, ("robot_id", "session_id")))
    refuse_node_fields(fields)
    return await _view(request, core, allowed, fields.get("robot_id"), node_id, fields.get("session_id"), data)


@router.post("/v1/robots/{robot_id}/nodes/{node_id}/view", operation_id="postRobotView", response_model=NodeResponse,
             responses=VIEW_ERRORS, openapi_extra=raw_image_body(),
             summary="Send the post-rotation view of a pending node (raw image body)")
async def post_robot_view(request: Request, core: Core, allowed: Allowed, robot_id: RobotIdPath, node_id: NodeIdPath,
                          query: Annotated[ViewQuery, Query()]):
    """`POST /v1/node/{node_id}/view` with the image as the body and the robot in the path."""
    _robot(core, allowed, robot_id)  # before the body is read
    data = await read_raw_image(request)
    return await _view(request, core, allowed, robot_id, node_id, query.session_id, data)
