"""Python client SDK for the scenepolicy service.

    from scenepolicy_client import Client, RotateRequest

    with Client("http://127.0.0.1:8000") as c:
        r = c.node("robot-1", "view.jpg", new_path=True)
        if isinstance(r, RotateRequest):      # turn by r.angle_deg (negative = counter-clockwise)
            r = c.view("robot-1", r.node_id, "turned.jpg")
        print(r.label, r.score)

Depends on httpx and pydantic only; PIL images and numpy arrays are accepted when those are
installed (they are never imported by the SDK itself).
"""

__version__ = "0.1.0"

from scenepolicy_client._core import RetryPolicy, new_node_id  # noqa: E402
from scenepolicy_client.client import AsyncClient, Client  # noqa: E402
from scenepolicy_client import errors as _errors  # noqa: E402
from scenepolicy_client.errors import *  # noqa: E402,F401,F403
from scenepolicy_client.errors import ERRORS, ScenePolicyError  # noqa: E402
from scenepolicy_client.models import (  # noqa: E402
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
    Ready,
    Recognized,
    RotateRequest,
    Timings,
    parse_answer,
)

from scenepolicy_client.conventions import REP103, SERVICE, Convention, get_convention  # noqa: E402

__all__ = [
    "Convention", "REP103", "SERVICE", "get_convention",
    "AsyncClient", "Client", "RetryPolicy", "new_node_id", "ERRORS", "ScenePolicyError",
    "BundleInfo", "Edge", "Ended", "PendingInfo", "Ready", "Inherit", "Labelled", "MapNode", "NodeAnswer", "NodeMap", "NodeResult", "Pose", "Recognized",
    "RotateRequest", "Timings", "parse_answer",
] + [n for n in _errors.__all__ if n not in ("ERRORS", "ScenePolicyError")]
