"""Request/response models and the error catalogue of the HTTP API (shown in the OpenAPI schema).

Each request field is declared once, as an annotated type below (``RobotId``, ``NodeId``,
``NewPath``...): ``NodeForm``/``ViewForm`` (the multipart bodies of ``POST /v1/node`` and its
view) and ``NodeQuery``/``ViewQuery`` (the query parameters of the raw-body routes) are made of
them, so a field has one name, one type and one description wherever it appears.

Angles: ``angle_deg`` is the yaw change the robot makes before sending the view;
negative = counter-clockwise seen from above, positive = clockwise (one AVD ``rotate_cw`` hop
is +30 degrees)."""

from __future__ import annotations

import re
from enum import Enum
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

# 1-64 characters of [A-Za-z0-9._-], not starting with a dot: "." and ".." would be rewritten by
# HTTP clients as path segments (/v1/node/../view), so such a node could never get its view.
ID_PATTERN = r"^[A-Za-z0-9_-][A-Za-z0-9._-]{0,63}$"
# x,y,yaw: plain decimal numbers (ASCII digits, no "_" separators, at most 15 digits before and after
# the point and a 2-digit exponent, so every match is finite), commas with optional spaces.
_NUM = r"[+-]?(?:[0-9]{1,15}(?:\.[0-9]{0,15})?|\.[0-9]{1,15})(?:[eE][+-]?[0-9]{1,2})?"
POSE_PATTERN = rf"^ *{_NUM} *, *{_NUM} *, *{_NUM} *$"
POSE_RE = re.compile(POSE_PATTERN)
# a price: a plain decimal number of ASCII digits (no "_", no other scripts' digits), any precision
NUMBER_RE = re.compile(r"^ *[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]{1,3})? *$")
ID_RULE = "1-64 characters of [A-Za-z0-9._-], not starting with a dot"
ID_RE = re.compile(ID_PATTERN)

# code -> (HTTP status, meaning). Every error answer is {"error": code, "detail": ...}.
ERRORS: dict[str, tuple[int, str]] = {
    "invalid_request": (422, "a parameter has the wrong type or is missing"),
    "invalid_robot_id": (422, "robot_id must be 1-64 characters of [A-Za-z0-9._-], not starting with a dot"),
    "invalid_node_id": (422, "node_id must be 1-64 characters of [A-Za-z0-9._-], not starting with a dot"),
    "invalid_pose": (422, "pose must be 'x,y,yaw' (three finite numbers; yaw in degrees)"),
    "invalid_parameter": (422, "a flag is not true/false, or a form field is repeated"),
    "missing_image": (422, "no image in the request (multipart field `image` or a raw body)"),
    "image_corrupt": (422, "the image is truncated or cannot be decoded"),
    "unsupported_media_type": (415, "the request's Content-Type is not multipart/form-data, image/jpeg, image/png or application/octet-stream"),
    "unsupported_image_type": (415, "the bytes are not a JPEG or PNG (the type is read from the content, not the name)"),
    "body_too_large": (413, "the request body exceeds the limit (default 8 MB)"),
    "request_timeout": (408, "the request's headers or body did not arrive in time (header_timeout_s, body_timeout_s); "
                        "the connection is closed"),
    "image_too_complex": (422, "the image's structure is not what a camera writes: more JPEG scans than max_jpeg_scans, "
                               "a flood of markers, chunks or metadata (refused before decoding)"),
    "image_too_large": (413, "the image exceeds the pixel limit (default 4096x4096) or is a decompression bomb"),
    "unauthorized": (401, "no API key or an unknown one (send `Authorization: Bearer <key>` or `X-API-Key`)"),
    "forbidden": (403, "the API key may not use this robot id"),
    "unknown_robot": (404, "no session for this robot"),
    "unknown_node": (404, "this node is not known to the robot's session"),
    "not_found": (404, "no such route"),
    "method_not_allowed": (405, "method not allowed on this route"),
    "view_pending": (409, "a node awaits its post-rotation view; send it, or pass abandon_pending=true"),
    "node_exists": (409, "this node_id was already used with another image"),
    "node_already_labelled": (409, "this node was already labelled; its view cannot change"),
    "session_expired": (410, "the robot's session expired (idle longer than the TTL); start again with new_path=true or DELETE the robot"),
    "session_lost": (410, "the store no longer has the session this request continues (the store lost its data); "
                     "the map is gone: send the next node with new_path=true to start a new session"),
    "session_limit": (503, "too many live sessions; retry after Retry-After seconds"),
    "robot_busy": (503, "another request of this robot held its lock too long; retry"),
    "store_unavailable": (503, "the session store (Redis) cannot be reached; retry"),
    "not_ready": (503, "the service is still loading or warming up its models"),
    "fleet_busy": (503, "the fleet reads (GET /v1/robots, .../map/nodes) used their share of the server (fleet_read_share) "
                   "and others already wait; retry after Retry-After seconds"),
    "bodies_over_budget": (503, "the request bodies the server holds at once fill its byte budget (max_body_bytes_in_flight); "
                                "retry after Retry-After seconds"),
    "store_outcome_unknown": (503, "the session store did not answer whether the node was saved; retry with the same node_id "
                                   "(a saved node is answered from its stored answer, never twice)"),
    "too_many_connections": (503, "every connection the server keeps (max_connections) is busy with a request; retry"),
    "internal_error": (500, "unexpected server error (logged)"),
}


# One name per error: the member's name is the code on the wire (``ErrorCode.view_pending.value
# == "view_pending"``), and the schema's ``ErrorBody.error`` is this enum.
ErrorCode = Enum("ErrorCode", {code: code for code in ERRORS}, type=str, module=__name__)
ErrorCode.__doc__ = "The code of an error answer (``ERRORS`` gives its HTTP status and meaning)."


class ApiError(Exception):
    """Raised anywhere in the service; turned into ``{"error": code, "detail": detail}``."""

    def __init__(self, code: str | ErrorCode, detail=None, headers: dict[str, str] | None = None):
        code = code.value if isinstance(code, ErrorCode) else code
        if code not in ERRORS:
            raise ValueError(f"undocumented error code {code!r}")
        super().__init__(f"{code}: {detail}")
        self.code: str = code
        self.status = ERRORS[code][0]
        self.detail = detail if detail is not None else ERRORS[code][1]
        self.headers = headers or {}


class PendingInfo(BaseModel):
    node_id: str
    angle_deg: int
    action: str
    since: float = Field(description="unix time the node's initial image arrived")


class ViewPendingDetail(BaseModel):
    """``detail`` of a ``view_pending`` answer: what awaits its view."""

    message: str
    pending: PendingInfo


class ValidationIssue(BaseModel):
    """One item of the ``detail`` list of a request that fails the schema (a path or query parameter)."""

    loc: list[str | int] = Field(description="where: e.g. [\"query\", \"pose\"] or [\"path\", \"robot_id\"]")
    msg: str


# the detail of the examples, as the service words it (codes absent here: their meaning in ERRORS)
EXAMPLE_DETAILS: dict[str, Any] = {
    "invalid_request": "malformed multipart body: Too many files. Maximum number of files is 1.",
    "invalid_robot_id": "robot_id 'robot 1' must be 1-64 characters of [A-Za-z0-9._-], not starting with a dot",
    "invalid_node_id": "node_id 'a/b' must be 1-64 characters of [A-Za-z0-9._-], not starting with a dot",
    "invalid_pose": "pose '1.5,-0.4' must be 'x,y,yaw' (three plain decimal numbers, yaw in degrees)",
    "invalid_parameter": "new_path must be true or false, got 'maybe'",
    "missing_image": "multipart field `image` (a JPEG or PNG file) is missing",
    "unsupported_media_type": "Content-Type 'text/plain': send multipart/form-data or a raw image/jpeg or image/png body",
    "unauthorized": "missing or unknown API key",
    "forbidden": "this API key may not use robot robot-2",
    "unknown_robot": "no session for robot robot-1",
    "unknown_node": "robot robot-1 has no node n9 awaiting a view (node n3 does)",
    "view_pending": {
        "message": "node n3 awaits its view after a +30 deg turn; POST it to /v1/node/n3/view or pass abandon_pending=true",
        "pending": {"node_id": "n3", "angle_deg": 30, "action": "rotate_+30", "since": 1718000000.0},
    },
    "node_exists": "node n3 of robot robot-1 was already sent with another image",
    "node_already_labelled": "node n3 is already labelled; it awaits no view",
    "session_limit": "10000 live sessions; retry later",
    "robot_busy": "robot robot-1 is busy with another request; retry",
    "store_unavailable": "session store unavailable (ConnectionError)",
    "internal_error": "ValueError (see the server log)",
}


class ErrorBody(BaseModel):
    """Every error answer. ``detail`` is a message, except for ``view_pending`` (what is pending)
    and for a parameter that fails the schema (the list of what failed)."""

    error: ErrorCode = Field(description="machine-readable code (the table ERRORS of service/schemas.py)")
    detail: str | ViewPendingDetail | list[ValidationIssue] | None = Field(
        None, description="human-readable message; for view_pending what is pending; for a schema failure the list of issues")
    model_config = ConfigDict(json_schema_extra={"examples": [
        {"error": "view_pending", "detail": EXAMPLE_DETAILS["view_pending"]},
        {"error": "unknown_robot", "detail": EXAMPLE_DETAILS["unknown_robot"]},
        {"error": "invalid_pose", "detail": [{"loc": ["query", "pose"], "msg": "String should match pattern '...'"}]},
    ]})


def error_example(code: str) -> dict:
    return {"error": code, "detail": EXAMPLE_DETAILS.get(code, ERRORS[code][1])}


def error_responses(*codes: str) -> dict:
    """OpenAPI ``responses`` entry documenting the given error codes, grouped by status."""
    by_status: dict[int, list[str]] = {}
    for c in codes:
        by_status.setdefault(ERRORS[c][0], []).append(c)
    out = {}
    for status, cs in sorted(by_status.items()):
        out[status] = {
            "model": ErrorBody,
            "description": "; ".join(f"`{c}`: {ERRORS[c][1]}" for c in cs),
            "content": {"application/json": {"examples": {
                c: {"summary": ERRORS[c][1], "value": error_example(c)} for c in cs}}},
        }
    return out


COMMON_ERRORS = ("unauthorized", "forbidden", "store_unavailable", "not_ready", "internal_error", "invalid_request",
                 "request_timeout", "too_many_connections")

# ---- request fields: each declared once -----------------------------------------------------------
RobotId = Annotated[str, Field(pattern=ID_PATTERN, description="the robot (" + ID_RULE + ")", examples=["robot-1"])]
NodeId = Annotated[str | None, Field(
    pattern=ID_PATTERN, examples=["n7"],
    description="chosen by the robot; needed for idempotent retries (absent: the server names it n1, n2, ... by its index)")]
PoseText = Annotated[str | None, Field(
    pattern=POSE_PATTERN, examples=["1.5,-0.4,90"],
    description="x,y,yaw (yaw in degrees; plain decimal numbers), kept in the map")]
NewPath = Annotated[bool, Field(
    description="this node starts a new path (never inherits); also restarts an expired session. "
                "`true` or `false` (also accepted: 1/0, yes/no, on/off)")]
AbandonPending = Annotated[bool, Field(
    description="label a node still awaiting its view from the views seen so far and go on. `true` or `false`")]
SessionId = Annotated[str | None, Field(
    pattern=ID_PATTERN,
    description="the session_id of the robot's previous answer: if the store lost that session, the answer is "
                "410 session_lost instead of a new session")]
Price = Annotated[float | None, Field(
    ge=0, le=10, examples=[0.25],
    description="gated bundles: price of a classifier run (reward units; higher = fewer runs). Kept as the robot's "
                "setting for its next nodes; default: the bundle's")]
TurnPrice = Annotated[float | None, Field(
    ge=0, le=10, examples=[0.02], description="gated bundles: price of turning 30 degrees; kept like price")]
UnknownBelow = Annotated[float | None, Field(
    ge=0, le=1, examples=[0.6],
    description="label the node `unknown` when its score is below this (the probabilities stay in the answer and the map). "
                "Kept as the robot's setting for its next nodes; 0 turns it off; default: the server's --unknown-below (off)")]
ImageFile = Annotated[bytes, Field(description="JPEG or PNG (type read from the content)")]


class ViewQuery(BaseModel):
    """Query parameters of ``POST /v1/robots/{robot_id}/nodes/{node_id}/view``."""

    session_id: SessionId = None


class NodeQuery(BaseModel):
    """Query parameters of ``POST /v1/robots/{robot_id}/nodes``."""

    node_id: NodeId = None
    pose: PoseText = None
    new_path: NewPath = False
    abandon_pending: AbandonPending = False
    session_id: SessionId = None
    price: Price = None
    turn_price: TurnPrice = None
    unknown_below: UnknownBelow = None


class ViewForm(ViewQuery):
    """Multipart form of ``POST /v1/node/{node_id}/view``."""

    robot_id: RobotId
    image: ImageFile


class NodeForm(NodeQuery):
    """Multipart form of ``POST /v1/node``."""

    robot_id: RobotId
    image: ImageFile


class Timings(BaseModel):
    """Milliseconds per stage of one request inside the service, 0.0 where a stage did not run."""

    queued: float = Field(0.0, description="waiting for a decode or inference slot, ms")
    decode: float = Field(0.0, description="image decode + preprocessing, ms")
    gate: float = Field(0.0, description="the gate's features and scene probabilities (gated bundles), ms")
    classifier: float = Field(0.0, description="classifier runs, ms")
    policy: float = Field(0.0, description="policy features and Q values, ms")
    store: float = Field(0.0, description="reading the robot's session from the store, ms (its write follows the answer)")
    total: float = Field(0.0, description="whole request inside the service, ms")


class BundleInfo(BaseModel):
    name: str
    version: str
    policy_kind: str
    precision: str


class Pose(BaseModel):
    x: float
    y: float
    yaw: float = Field(description="degrees")


class AbandonedNode(BaseModel):
    node_id: str
    label: str
    score: float


NODE_EXAMPLES = [
    {
        "robot_id": "robot-1", "node_id": "n2", "index": 2, "path": 0, "decision": "inherit", "action": "inherit",
        "angle_deg": None, "status": "done", "label": "kitchen", "score": 0.91, "recognized": False,
        "first_node": False, "probs": {"kitchen": 0.91, "bedroom": 0.09}, "classifier_runs": 0,
        "q": [0.1, 0.2, 0.3, 0.2, 0.1, 0.9],
        "timings_ms": {"decode": 2.1, "policy": 6.0, "classifier": 0.0, "total": 8.9},
        "bundle": {"name": "default", "version": "1", "policy_kind": "shared_backbone", "precision": "fp32"},
    },
    {
        "robot_id": "robot-1", "node_id": "n3", "index": 3, "path": 0, "decision": "rotate", "action": "rotate_+30",
        "angle_deg": 30, "status": "awaiting_view", "label": None, "score": None, "recognized": False,
        "first_node": False, "probs": None, "classifier_runs": 0,
        "q": [0.1, 0.2, 0.3, 0.8, 0.1, 0.4],
        "timings_ms": {"decode": 2.0, "policy": 6.1, "classifier": 0.0, "total": 8.8},
        "bundle": {"name": "default", "version": "1", "policy_kind": "shared_backbone", "precision": "fp32"},
    },
]


class NodeResponse(BaseModel):
    """The answer for a node. ``status`` is ``done`` (label and score set) or ``awaiting_view``
    (decision ``rotate``: turn by ``angle_deg`` and POST the new image to
    ``/v1/node/{node_id}/view``)."""

    model_config = ConfigDict(json_schema_extra={"examples": NODE_EXAMPLES})
    robot_id: str
    node_id: str
    index: int = Field(description="1-based node number in this robot's session")
    path: int = Field(description="0-based path number (new_path=true starts the next one)")
    decision: Literal["inherit", "recognize", "rotate"]
    action: str = Field(description="policy action name: rotate_-60 .. rotate_+60 or inherit")
    angle_deg: int | None = Field(description="yaw change; negative = counter-clockwise, positive = clockwise; null for inherit")
    status: Literal["done", "awaiting_view"]
    label: str | None = Field(description="the node's label: one of the bundle's labels, or `unknown` when the score is below "
                                          "the robot's unknown_below")
    score: float | None = Field(description="max of the node's label distribution")
    unknown: bool = Field(False, description="true when the label is `unknown` (score below the threshold; probs still given)")
    recognized: bool = Field(description="true when the classifier ran for this node")
    first_node: bool = Field(description="first node of a path (inherit is masked)")
    probs: dict[str, float] | None = Field(description="the node's label distribution (belief)")
    classifier_runs: int
    abandoned: AbandonedNode | None = None
    views_deg: list[int] | None = Field(None, description="gated bundles: the views classified at this node so far, in "
                                         "degrees from the arrival heading (clockwise positive)")
    q: list[float] = Field(description="the policy's Q values in action order (rotate_-60 .. rotate_+60, inherit), before masking")
    timings_ms: Timings
    bundle: BundleInfo
    session_id: str | None = Field(None, description="the robot's session; send it with the next requests so that a "
                                   "session the store lost is answered 410 session_lost instead of starting over")
    new_session: bool = Field(False, description="true on the answer that started the robot's session")


class MapNode(BaseModel):
    node_id: str
    index: int
    path: int
    label: str = Field(description="one of the map's labels, or `unknown` (score below the robot's unknown_below)")
    score: float
    unknown: bool = False
    probs: dict[str, float]
    decision: Literal["inherit", "recognize", "rotate"]
    angle_deg: int | None
    inherited: bool
    recognized: bool
    view: Literal["initial", "rotated", "none", "initial_abandoned"] = Field(
        description="which view was classified: initial (0 deg), rotated, none (inherited), initial_abandoned"
    )
    pose: Pose | None
    seen_at: float = Field(description="unix time the initial image arrived")
    labelled_at: float


class MapEdge(BaseModel):
    source: str
    target: str
    path: int


class MapResponse(BaseModel):
    robot_id: str
    labels: list[str]
    nodes: list[MapNode]
    edges: list[MapEdge]
    pending: PendingInfo | None
    dropped_nodes: int = Field(0, description="oldest nodes dropped past max_map_nodes")
    created_at: float
    updated_at: float
    bundle: BundleInfo
    session_id: str | None = None


class LabelsResponse(BaseModel):
    labels: list[str]
    unknown_label: str = Field("unknown", description="the label of a node whose score is below the robot's unknown_below")
    actions: list[str]
    angles_deg: list[int | None]
    angle_convention: str = "negative = counter-clockwise, positive = clockwise, seen from above"
    bundle: BundleInfo


class DeleteResponse(BaseModel):
    robot_id: str
    deleted: bool
    nodes: int


class ReadyResponse(BaseModel):
    ready: bool
    bundle: BundleInfo | None = None
    providers: dict[str, list[str]] = Field(default_factory=dict, description="active execution providers per graph")
    provider: str | None = Field(None, description="the provider that runs the models (first of the policy graph)")
    available_providers: list[str] = Field(default_factory=list)
    warmup_ms: float | None = None
    store: str
    store_ok: bool
    detail: str | None = None
