"""Request fields as text (form fields or query parameters) -> typed values, each refusal an
``ApiError`` with its own code and a message that says what is expected. The routes parse with
these before anything reaches the robot's session, so a bad input never changes it."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

from scenepolicy.service.schemas import ID_RE, ID_RULE, NUMBER_RE, POSE_RE, ApiError, Pose

FLAG_TRUE = ("true", "True", "1", "yes", "on")
FLAG_FALSE = ("false", "False", "0", "no", "off")
# the fields a node request may carry besides `robot_id` and the image
NODE_ONLY = ("node_id", "pose", "new_path", "abandon_pending", "price", "turn_price", "unknown_below")


def check_id(value: str | None, what: str) -> str:
    """A robot or node id (``what``: ``robot_id`` or ``node_id``, whose codes are ``invalid_<what>``)."""
    if value is None or value == "":
        raise ApiError(f"invalid_{what}", f"{what} is required ({ID_RULE})")
    if not isinstance(value, str) or not ID_RE.fullmatch(value):
        raise ApiError(f"invalid_{what}", f"{what} {str(value)[:80]!r} must be {ID_RULE}")
    return value


def parse_pose(value: str | None) -> Pose | None:
    if value is None or value == "":
        return None
    if not isinstance(value, str) or not POSE_RE.fullmatch(value):
        raise ApiError("invalid_pose", f"pose {str(value)[:80]!r} must be 'x,y,yaw' (three plain decimal numbers, yaw in degrees)")
    x, y, yaw = (float(p) for p in value.split(","))
    return Pose(x=x, y=y, yaw=yaw)


def parse_flag(value: str | None, name: str) -> bool:
    if value is None or value == "":
        return False
    if value in FLAG_TRUE:
        return True
    if value in FLAG_FALSE:
        return False
    raise ApiError("invalid_parameter", f"{name} must be true or false, got {str(value)[:40]!r}")


def _number(value: str | None, name: str, top: float, what: str) -> float | None:
    """A plain decimal number (ASCII digits, no ``_``) from 0 to ``top``, or None when absent."""
    if value is None or value == "":
        return None
    v = float(value) if isinstance(value, str) and len(value) <= 64 and NUMBER_RE.fullmatch(value) else math.nan
    if not math.isfinite(v) or not 0.0 <= v <= top:
        raise ApiError("invalid_parameter", f"{name} must be a number from 0 to {top:g} ({what}), got {str(value)[:40]!r}")
    return v


def parse_price(value: str | None, name: str) -> float | None:
    """A price: the one parser of every route's prices."""
    return _number(value, name, 10.0, "reward units")


def parse_threshold(value: str | None, name: str) -> float | None:
    """A probability threshold (``unknown_below``)."""
    return _number(value, name, 1.0, "a probability")


def parse_session_id(value: str | None) -> str | None:
    if value in (None, ""):
        return None
    if not ID_RE.fullmatch(value):
        raise ApiError("invalid_parameter", f"session_id {value[:80]!r} is not a session id")
    return value


@dataclass(frozen=True)
class NodeParams:
    """The fields of a node request, parsed (``robot_id`` checked and authorised first)."""

    node_id: str | None = None
    pose: Pose | None = None
    new_path: bool = False
    abandon_pending: bool = False
    session_id: str | None = None
    price: float | None = None
    turn_price: float | None = None
    unknown_below: float | None = None


def node_params(fields: Mapping[str, str | None]) -> NodeParams:
    """Parsed in this order, so the first bad field is the one answered."""
    nid = fields.get("node_id")
    return NodeParams(
        node_id=None if nid in (None, "") else check_id(nid, "node_id"),
        pose=parse_pose(fields.get("pose")),
        new_path=parse_flag(fields.get("new_path"), "new_path"),
        abandon_pending=parse_flag(fields.get("abandon_pending"), "abandon_pending"),
        session_id=parse_session_id(fields.get("session_id")),
        price=parse_price(fields.get("price"), "price"),
        turn_price=parse_price(fields.get("turn_price"), "turn_price"),
        unknown_below=parse_threshold(fields.get("unknown_below"), "unknown_below"),
    )


def refuse_node_fields(fields: Mapping[str, str | None]) -> None:
    """A view request carries robot_id, session_id and the image only."""
    for k in NODE_ONLY:
        if fields.get(k) not in (None, ""):
            raise ApiError("invalid_parameter", f"{k!r} does not belong to a view request")
