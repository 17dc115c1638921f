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

from scenepolicy_client.models import PendingInfo


class ScenePolicyError(Exception):
    """Base of every error the client raises."""

    code: str = "error"

    def __init__(self, detail: object = None, *, code: str | None = None, status: int | None = None,
                 body: object = None, retry_after: float | None = None) -> None:
        self.code = code or type(self).code
        self.status = status
        self.detail: Any = detail  # the answer's "detail": a string, or an object for some codes
        self.body: Any = body  # the whole decoded answer (JSON, or text)
        self.retry_after = retry_after  # seconds, from a Retry-After header
        super().__init__(self._message())

    def __reduce__(self) -> tuple[Any, ...]:
        # pickled as built (message and attributes), not rebuilt from the message
        return (_restore, (type(self), self.args, self.__dict__))

    def _message(self) -> str:
        where = f" (HTTP {self.status})" if self.status is not None else ""
        detail = self.detail
        if isinstance(detail, (dict, list)):
            import json

            detail = json.dumps(detail, sort_keys=True)
        return f"{self.code}{where}: {detail}" if detail not in (None, "") else f"{self.code}{where}"


def _restore(cls: type[ScenePolicyError], args: tuple[Any, ...], state: dict[str, Any]) -> ScenePolicyError:
    err = cls.__new__(cls)
    err.args = args
    err.__dict__.update(state)
    return err


class ClientError(ScenePolicyError):
    """A 4xx answer with a code this client has no class for."""


class ServerError(ScenePolicyError):
    """A 5xx answer with a code this client has no class for."""


class TransportError(ScenePolicyError):
    """The service could not be reached (connection refused, reset, timed out), retries spent."""

    code = "transport_error"


class DeadlineExceeded(ScenePolicyError, TimeoutError):
    """A call's ``deadline`` (seconds, overall: every attempt, every wait between attempts and,
    for ``label_node``, the robot's captures and turns) ran out, or the next wait would run past
    it. Raised by the client, never by the service (``.status`` is None); also a built-in
    :class:`TimeoutError`.

    ``.deadline`` and ``.elapsed`` are seconds, ``.attempts`` the requests sent, ``.waiting_on``
    what the call was waiting for when time ran out, ``.last_error`` the error of the last
    attempt (a :class:`SessionLimit` with its ``.retry_after``, a :class:`TransportError`...) or
    None. For ``label_node``, ``.node_id`` is the node, and ``.pending`` is True when the service
    still awaits that node's view (send it with ``view()``, or pass ``abandon_pending=True`` with
    the next node).
    """

    code = "deadline_exceeded"

    def __init__(self, what: str, *, deadline: float, elapsed: float, waiting_on: str, attempts: int = 0,
                 last_error: ScenePolicyError | None = None, node_id: str | None = None,
                 pending: bool = False) -> None:
        self.what = what
        self.deadline = deadline
        self.elapsed = elapsed
        self.waiting_on = waiting_on
        self.attempts = attempts
        self.last_error = last_error
        self.node_id = node_id
        self.pending = pending
        tries = f", {attempts} attempt{'s' if attempts != 1 else ''}" if attempts else ""
        last = f"; last: {last_error}" if last_error is not None else ""
        left = (f"; node {node_id!r} awaits its view (send it, or pass abandon_pending=True with the next node)"
                if pending else "")
        super().__init__(f"{what}: deadline of {deadline:g} s exceeded after {elapsed:.2f} s{tries}, "
                         f"waiting on {waiting_on}{last}{left}",
                         retry_after=last_error.retry_after if last_error is not None else None)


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


class ImageTooComplex(InvalidImage):
    """422: the image's structure is not what a camera writes (too many JPEG scans, a marker or
    chunk flood); refused before it was decoded."""

    code = "image_too_complex"


class UnsupportedMediaType(ClientError):
    code = "unsupported_media_type"


class BodyTooLarge(ClientError):
    code = "body_too_large"


class RequestTimeout(ClientError):
    """408: the request's headers or body did not reach the service in time; the connection was closed."""

    code = "request_timeout"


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

    ``.pending`` says which node awaits its view (``node_id``, ``angle_deg``, ...). Send that
    view, or pass ``abandon_pending=True``.
    """

    code = "view_pending"

    @property
    def pending(self) -> PendingInfo | None:
        """The pending node as the service describes it (``node_id``, ``angle_deg``, ``action``,
        ``since``); None when the answer did not say."""
        if isinstance(self.detail, dict) and isinstance(self.detail.get("pending"), dict):
            return PendingInfo.model_validate(self.detail["pending"])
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


class SessionLimit(ServiceUnavailable):
    """503 ``session_limit``: the service holds its maximum of live sessions (or this API key
    its share); ``.retry_after`` says how many seconds to wait. Retried only when that is at most
    the retry policy's ``retry_after_max`` (default 3 s; the service's default is 30 s), so by
    default it is raised at once."""

    code = "session_limit"


class RobotBusy(ServiceUnavailable):
    code = "robot_busy"


class StoreUnavailable(ServiceUnavailable):
    """503: the session store (Redis) cannot be reached."""

    code = "store_unavailable"


class NotReady(ServiceUnavailable):
    code = "not_ready"


class TooManyConnections(ServiceUnavailable):
    """503: every connection the service keeps is busy with a request."""

    code = "too_many_connections"


class FleetBusy(ServiceUnavailable):
    """503: the fleet reads (``GET /v1/robots``, ``.../map/nodes``) used their share of the service."""

    code = "fleet_busy"


class BodiesOverBudget(ServiceUnavailable):
    """503: the request bodies the service holds at once fill its byte budget; retried."""

    code = "bodies_over_budget"


class StoreOutcomeUnknown(ServiceUnavailable):
    """503: the session store did not say whether the node was saved. Retried with the same
    request, node id included (the client always sends one): a saved node is answered from its
    stored answer (``Idempotent-Replay: true``), never labelled twice."""

    code = "store_outcome_unknown"


# The service's error codes (service/schemas.py ERRORS), each to the one class named after it.
ERRORS: dict[str, type[ScenePolicyError]] = {
    cls.code: cls
    for cls in (
        InvalidRequest, InvalidRobotId, InvalidNodeId, InvalidPose, InvalidParameter, MissingImage, ImageCorrupt,
        UnsupportedMediaType, UnsupportedImageType, BodyTooLarge, ImageTooLarge, Unauthorized, Forbidden,
        UnknownRobot, UnknownNode, NotFound, MethodNotAllowed, ViewPending, NodeExists, NodeAlreadyLabelled,
        SessionExpired, SessionLost, SessionLimit, RobotBusy, StoreUnavailable, NotReady, InternalError,
        RequestTimeout, TooManyConnections, FleetBusy, ImageTooComplex, BodiesOverBudget, StoreOutcomeUnknown,
    )
}


def error_for(status: int, body: Any, retry_after: float | None = None) -> ScenePolicyError:
    """The exception for an error answer (``body`` is the decoded JSON, or text)."""
    code: str | None = None
    detail: Any = body
    if isinstance(body, dict):
        code = body.get("error") if isinstance(body.get("error"), str) else None
        detail = body.get("detail", body.get("message"))
    cls = ERRORS.get(code or "")
    if cls is None:
        cls = ServiceUnavailable if status == 503 else ServerError if status >= 500 else ClientError
        code = code or f"http_{status}"
    return cls(detail, code=code, status=status, body=body, retry_after=retry_after)



__all__ = [
    "ERRORS", "error_for",
    "ScenePolicyError", "ClientError", "ServerError", "TransportError", "DeadlineExceeded",
    "InvalidRequest", "InvalidRobotId", "InvalidNodeId", "InvalidPose", "InvalidParameter",
    "InvalidImage", "MissingImage", "ImageCorrupt", "UnsupportedImageType", "ImageTooLarge", "ImageTooComplex",
    "BodiesOverBudget", "StoreOutcomeUnknown",
    "UnsupportedMediaType", "BodyTooLarge", "Unauthorized", "Forbidden",
    "NotFound", "UnknownRobot", "UnknownNode", "MethodNotAllowed",
    "Conflict", "ViewPending", "NodeExists", "NodeAlreadyLabelled", "SessionExpired", "SessionLost",
    "InternalError", "ServiceUnavailable", "SessionLimit", "RobotBusy", "StoreUnavailable", "NotReady",
    "RequestTimeout", "TooManyConnections", "FleetBusy",
]
