"""Python client SDK for the scenepolicy service.

    from scenepolicy_client import Client, RotateRequest

    with Client("http://127.0.0.1:8000") as c:
        r = c.node("robot-1", "view.jpg", new_path=True)
        if isinstance(r, RotateRequest):      # turn by r.angle_deg (negative = counter-clockwise)
            r = c.view("robot-1", r.node_id, "turned.jpg")
        print(r.label, r.score)

Depends on httpx and pydantic only; PIL images and numpy arrays are accepted when those are
installed (they are never imported by the SDK itself). Typed (``py.typed``): mypy and pyright
see every call's arguments and answers.
"""

__version__ = "0.1.0"
# the HTTP API this SDK is written for: the service's info.version in /openapi.json (scenepolicy.versions.API_VERSION)
API_VERSION = "1.0.0"

from scenepolicy_client._core import (  # noqa: E402
    DEFAULT_CONNECT_TIMEOUT,
    DEFAULT_DEADLINE,
    DEFAULT_TIMEOUT,
    RetryEvent,
    RetryHook,
    RetryPolicy,
    new_node_id,
)
from scenepolicy_client.client import AsyncCapture, AsyncClient, Capture, Client, Rotate  # noqa: E402
from scenepolicy_client.conventions import REP103, SERVICE, Convention, ConventionLike, get_convention  # noqa: E402
from scenepolicy_client.errors import (  # noqa: E402
    ERRORS,
    BodiesOverBudget,
    BodyTooLarge,
    ClientError,
    Conflict,
    DeadlineExceeded,
    FleetBusy,
    Forbidden,
    ImageCorrupt,
    ImageTooComplex,
    ImageTooLarge,
    InternalError,
    InvalidImage,
    InvalidNodeId,
    InvalidParameter,
    InvalidPose,
    InvalidRequest,
    InvalidRobotId,
    MethodNotAllowed,
    MissingImage,
    NodeAlreadyLabelled,
    NodeExists,
    NotFound,
    NotReady,
    RequestTimeout,
    RobotBusy,
    ScenePolicyError,
    ServerError,
    ServiceUnavailable,
    SessionExpired,
    SessionLimit,
    SessionLost,
    StoreOutcomeUnknown,
    StoreUnavailable,
    TooManyConnections,
    TransportError,
    Unauthorized,
    UnknownNode,
    UnknownRobot,
    UnsupportedImageType,
    UnsupportedMediaType,
    ViewPending,
    error_for,
)
from scenepolicy_client.images import ImageLike  # noqa: E402
from scenepolicy_client.models import (  # noqa: E402
    AbandonedNode,
    BundleInfo,
    Edge,
    Ended,
    Inherit,
    Labelled,
    MapNode,
    NodeAnswer,
    NodeMap,
    NodeResult,
    PendingInfo,
    Pose,
    PoseLike,
    Ready,
    Recognized,
    RotateRequest,
    Timings,
    parse_answer,
)

__all__ = [
    "__version__", "API_VERSION",
    # clients and their settings
    "Client", "AsyncClient", "RetryPolicy", "RetryEvent", "RetryHook",
    "DEFAULT_TIMEOUT", "DEFAULT_CONNECT_TIMEOUT", "DEFAULT_DEADLINE", "new_node_id",
    # what label_node / node take
    "Capture", "AsyncCapture", "Rotate", "ImageLike", "PoseLike",
    "Convention", "ConventionLike", "REP103", "SERVICE", "get_convention",
    # answers
    "NodeResult", "Labelled", "NodeAnswer", "Inherit", "Recognized", "RotateRequest", "AbandonedNode",
    "Timings", "BundleInfo", "Pose", "NodeMap", "MapNode", "Edge", "PendingInfo", "Ended", "Ready",
    "parse_answer",
    # errors: the base, the client's own, then one class per service error code
    "ScenePolicyError", "ClientError", "ServerError", "TransportError", "DeadlineExceeded",
    "ERRORS", "error_for",
    "InvalidRequest", "InvalidRobotId", "InvalidNodeId", "InvalidPose", "InvalidParameter",
    "InvalidImage", "MissingImage", "ImageCorrupt", "UnsupportedImageType", "ImageTooLarge", "ImageTooComplex",
    "BodiesOverBudget", "StoreOutcomeUnknown",
    "UnsupportedMediaType", "BodyTooLarge", "Unauthorized", "Forbidden",
    "NotFound", "UnknownRobot", "UnknownNode", "MethodNotAllowed",
    "Conflict", "ViewPending", "NodeExists", "NodeAlreadyLabelled", "SessionExpired", "SessionLost",
    "InternalError", "ServiceUnavailable", "SessionLimit", "RobotBusy", "StoreUnavailable", "NotReady",
    "RequestTimeout", "TooManyConnections", "FleetBusy",
]
