"""Typed errors: one exception class per error code of the service.

The service answers every failure as 4xx/5xx JSON ``{"error": code, "detail": ...}``. The client
raises the class registered for ``code`` (all subclasses of :class:`ScenePolicyError`, which
carries ``.code``, ``.status`` and ``.detail``); a code this client does not know yet raises
:class:`ScenePolicyError` itself (or :class:`ClientError` / :class:`ServerError` by status), so
new server codes never break old clients. Failures to reach the service at all (after the
retries) raise :class:`TransportError` (``.status`` is None).
"""

from __future__ import annotations

from typing import Any


class ScenePolicyError(Exception):
    """Base of every error the client raises."""

    code: str = "error"

    def __init__(self, detail: Any = None, *, code: str | None = None, status: int | None = None,
                 body: Any = None, retry_after: float | None = None) -> None:
        self.code = code or type(self).code
        self.status = status
        self.detail = detail
        self.body = body
        self.retry_after = retry_after
        super().__init__(self._message())

    def _message(self) -> str:
        where = f" (HTTP {self.status})" if self.status is not None else ""
        detail = self.detail
        if isinstance(detail, (dict, list)):
            import json

            detail = json.dumps(detail, sort_keys=True)
        return f"{self.code}{where}: {detail}" if detail not in (None, "") else f"{self.code}{where}"


class ClientError(ScenePolicyError):
    """A 4xx answer with a code this client has no class for."""


class ServerError(ScenePolicyError):
    """A 5xx answer with a code this client has no class for."""


class TransportError(ScenePolicyError):
    """The service could not be reached (connection refused, reset, timed out), retries spent."""

    code = "transport_error"


# --- 4xx ---------------------------------------------------------------------------------


class InvalidRequest(ClientError):
    """422: a parameter has the wrong type or is missing."""

    code = "invalid_request"


class InvalidRobotId(InvalidRequest):
    code = "invalid_robot_id"


class InvalidNodeId(InvalidRequest):
    code = "invalid_node_id"


class InvalidPose(InvalidRequest):
    code = "invalid_pose"


class InvalidParameter(InvalidRequest):
    code = "invalid_parameter"


class InvalidImage(ClientError):
    """Base of every problem with the image itself (missing, corrupt, not JPEG/PNG, too large)."""

    code = "invalid_image"


class MissingImage(InvalidImage):
    code = "missing_image"


class ImageCorrupt(InvalidImage):
    code = "image_corrupt"


class UnsupportedImageType(InvalidImage):
    code = "unsupported_image_type"


class ImageTooLarge(InvalidImage):
    code = "image_too_large"


class UnsupportedMediaType(ClientError):
    code = "unsupported_media_type"


class BodyTooLarge(ClientError):
    code = "body_too_large"


class Unauthorized(ClientError):
    """401: no API key or an unknown one."""

    code = "unauthorized"


class Forbidden(ClientError):
    """403: the API key may not use this robot id."""

    code = "forbidden"


class NotFound(ClientError):
    code = "not_found"


class UnknownRobot(NotFound):
    code = "unknown_robot"


class UnknownNode(NotFound):
    code = "unknown_node"


class MethodNotAllowed(ClientError):
    code = "method_not_allowed"


class Conflict(ClientError):
    """409 answers."""

    code = "conflict"


class ViewPending(Conflict):
    """A new initial image while the robot's previous node still awaits its view (409).

    ``.detail`` says what is pending. Send that view, or pass ``abandon_pending=True``.
    """

    code = "view_pending"

    @property
    def pending(self) -> Any:
        """The pending node as the service describes it (``node_id``, ``angle_deg``, ...)."""
        if isinstance(self.detail, dict):
            return self.detail.get("pending")
        return None


class NodeExists(Conflict):
    """This node_id was already used with another image."""

    code = "node_exists"


class NodeAlreadyLabelled(Conflict):
    code = "node_already_labelled"


class SessionExpired(ClientError):
    """410: the robot's session expired (idle past the service's TTL). Start again with
    ``new_path=True`` or ``end()`` the robot."""

    code = "session_expired"


class SessionLost(ClientError):
    """410: the service no longer has the robot's session (its store lost its data: a restart of
    the in-memory store, or of Redis without persistence). The map built so far is gone. The
    client sends each robot's session id, so this is reported instead of a silent restart; go on
    with ``node(..., new_path=True)``, which starts a new session (``new_session`` is true on its
    answer)."""

    code = "session_lost"


# --- 5xx ---------------------------------------------------------------------------------


class InternalError(ServerError):
    code = "internal_error"


class ServiceUnavailable(ServerError):
    """503 answers (retried by the client before being raised)."""

    code = "service_unavailable"


class TooManySessions(ServiceUnavailable):
    """503 ``session_limit``: the service holds its maximum of live sessions; ``.retry_after``
    says how many seconds to wait."""

    code = "session_limit"


SessionLimit = TooManySessions


class RobotBusy(ServiceUnavailable):
    code = "robot_busy"


class StoreUnavailable(ServiceUnavailable):
    """503: the session store (Redis) cannot be reached."""

    code = "store_unavailable"


class NotReady(ServiceUnavailable):
    code = "not_ready"


ERRORS: dict[str, type[ScenePolicyError]] = {}


def register(cls: type[ScenePolicyError], *aliases: str) -> type[ScenePolicyError]:
    ERRORS[cls.code] = cls
    for alias in aliases:
        ERRORS[alias] = cls
    return cls


# The service's codes (service/schemas.py ERRORS) -> classes.
for _cls in (
    InvalidRequest, InvalidRobotId, InvalidNodeId, InvalidPose, InvalidParameter, MissingImage, ImageCorrupt,
    UnsupportedMediaType, UnsupportedImageType, BodyTooLarge, ImageTooLarge, Unauthorized, Forbidden,
    UnknownRobot, UnknownNode, NotFound, MethodNotAllowed, ViewPending, NodeExists, NodeAlreadyLabelled,
    SessionExpired, SessionLost, TooManySessions, RobotBusy, StoreUnavailable, NotReady, InternalError,
):
    register(_cls)
register(InvalidImage)
register(TooManySessions, "too_many_sessions")


def error_for(status: int, body: Any, retry_after: float | None = None) -> ScenePolicyError:
    """The exception for an error answer (``body`` is the decoded JSON, or text)."""
    code = None
    detail: Any = body
    if isinstance(body, dict):
        code = body.get("error") if isinstance(body.get("error"), str) else None
        detail = body.get("detail", body.get("message"))
    cls = ERRORS.get(code or "")
    if cls is None:
        cls = ServiceUnavailable if status == 503 else ServerError if status >= 500 else ClientError
        code = code or f"http_{status}"
    return cls(detail, code=code, status=status, body=body, retry_after=retry_after)

__all__ = ["ScenePolicyError", "ClientError", "ServerError", "TransportError", "Conflict", "ServiceUnavailable",
           "SessionLimit", "ERRORS", "error_for"] + sorted({c.__name__ for c in ERRORS.values()})
