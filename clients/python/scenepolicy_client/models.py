"""Typed answers of the service, mirroring ``service/schemas.py`` (pydantic models; unknown
fields are kept, so a newer service never breaks an older client).

An answer to ``POST /v1/node`` is one of:

- :class:`Inherit`: the node took the previous node's label; done.
- :class:`Recognized`: the classifier ran: on the initial image (``decision == "recognize"``,
  ``angle_deg == 0``), or, as the answer to :meth:`Client.view`, on the post-rotation view
  (``decision == "rotate"``, ``angle_deg`` the turn); done.
- :class:`RotateRequest`: turn by ``angle_deg`` (negative = counter-clockwise seen from above,
  positive = clockwise; one AVD ``rotate_cw`` hop is +30) and send the new image with
  ``view(robot_id, node_id, image)``; that answer is a :class:`Recognized`.
"""

from __future__ import annotations

from typing import Any, Literal, Mapping, Optional, Sequence, Union

from pydantic import BaseModel, ConfigDict, Field


class _Model(BaseModel):
    model_config = ConfigDict(extra="allow", protected_namespaces=())


class Pose(_Model):
    x: float
    y: float
    yaw: float = Field(default=0.0, description="degrees")


# what ``pose=`` takes: a Pose, (x, y) / (x, y, yaw), or a mapping with x, y (and yaw); None = no pose
PoseLike = Union[Pose, Sequence[float], Mapping[str, float], None]


class Timings(_Model):
    """Server-side time of one request per stage, milliseconds (0 where a stage did not run)."""

    queued: float = 0.0  # waiting for a decode or inference slot
    decode: float = 0.0
    gate: float = 0.0
    classifier: float = 0.0
    policy: float = 0.0
    store: float = 0.0  # reading the robot's session
    total: float = 0.0


class BundleInfo(_Model):
    name: str
    version: str
    policy_kind: Optional[str] = None
    precision: Optional[str] = None


class AbandonedNode(_Model):
    node_id: str
    label: str
    score: float


class NodeAnswer(_Model):
    """Fields every answer to ``/v1/node`` and ``/v1/node/{id}/view`` carries."""

    robot_id: str
    node_id: str
    decision: str
    action: Optional[str] = Field(default=None, description="policy action name: rotate_-60 .. rotate_+60 or inherit")
    status: str = "done"
    index: Optional[int] = Field(default=None, description="1-based node number in this robot's session")
    path: Optional[int] = Field(default=None, description="0-based path number")
    first_node: bool = False
    classifier_runs: int = 0
    views_deg: Optional[list[int]] = Field(default=None, description="gated bundles: views classified at this node, degrees from the arrival heading")
    abandoned: Optional[AbandonedNode] = None
    timings_ms: Timings = Field(default_factory=Timings)
    bundle: Optional[BundleInfo] = None

    @property
    def done(self) -> bool:
        """True when the node has its label (no view still to send)."""
        return self.status == "done"

    @property
    def bundle_version(self) -> Optional[str]:
        return self.bundle.version if self.bundle else None


class Inherit(NodeAnswer):
    decision: Literal["inherit"] = "inherit"
    angle_deg: Optional[int] = None
    label: str
    score: float
    recognized: bool = False
    probs: Optional[dict[str, float]] = None
    unknown: bool = Field(default=False, description="label is \"unknown\": the score was below the robot's unknown_below")


class Recognized(NodeAnswer):
    """The classifier ran on a view of this node."""

    decision: Literal["recognize", "rotate"] = "recognize"
    angle_deg: int = 0
    label: str
    score: float
    recognized: bool = True
    probs: Optional[dict[str, float]] = None
    unknown: bool = Field(default=False, description="label is \"unknown\": the score was below the robot's unknown_below")


class RotateRequest(NodeAnswer):
    """Turn by ``angle_deg`` (negative = counter-clockwise) and send the view."""

    decision: Literal["rotate"] = "rotate"
    angle_deg: int
    status: Literal["awaiting_view"] = "awaiting_view"
    label: Optional[str] = None
    score: Optional[float] = None
    recognized: bool = False
    probs: Optional[dict[str, float]] = None


Labelled = Union[Inherit, Recognized]
NodeResult = Union[Inherit, Recognized, RotateRequest]


def parse_answer(data: Any) -> NodeResult:
    """Answer JSON -> the typed result (chosen by ``decision`` and ``status``)."""
    if not isinstance(data, dict):
        raise ValueError(f"unexpected answer from the service: {data!r}")
    decision = data.get("decision")
    if decision == "inherit":
        return Inherit.model_validate(data)
    if decision == "rotate" and data.get("status") == "awaiting_view":
        return RotateRequest.model_validate(data)
    if decision in ("recognize", "rotate"):
        return Recognized.model_validate(data)
    raise ValueError(f"unexpected answer from the service (decision {decision!r}): {data}")


class MapNode(_Model):
    node_id: str
    index: int
    path: int = 0
    label: str
    score: float
    unknown: bool = False
    probs: dict[str, float] = Field(default_factory=dict)
    decision: str
    angle_deg: Optional[int] = None
    inherited: bool = False
    recognized: bool = False
    view: Optional[str] = Field(default=None, description="initial, rotated, none (inherited) or initial_abandoned")
    pose: Optional[Pose] = None
    seen_at: Optional[float] = None
    labelled_at: Optional[float] = None


class Edge(_Model):
    source: str
    target: str
    path: int = 0


class PendingInfo(_Model):
    node_id: str
    angle_deg: int
    action: Optional[str] = None
    since: Optional[float] = None


class NodeMap(_Model):
    """A robot's topological semantic map so far (``GET /v1/robots/{robot_id}/map``)."""

    robot_id: str
    labels: list[str] = Field(default_factory=list)
    nodes: list[MapNode] = Field(default_factory=list)
    edges: list[Edge] = Field(default_factory=list)
    pending: Optional[PendingInfo] = None
    dropped_nodes: int = 0
    created_at: Optional[float] = None
    updated_at: Optional[float] = None
    bundle: Optional[BundleInfo] = None

    def node(self, node_id: str) -> MapNode:
        for n in self.nodes:
            if n.node_id == node_id:
                return n
        raise KeyError(node_id)

    def __len__(self) -> int:
        return len(self.nodes)


class Ended(_Model):
    """Answer of ``DELETE /v1/robots/{robot_id}``."""

    robot_id: str
    deleted: bool = True
    nodes: int = 0


class Ready(_Model):
    """``GET /readyz``: whether the bundle is loaded and warmed up, and what runs it."""

    ready: bool
    bundle: Optional[BundleInfo] = None
    providers: dict[str, list[str]] = Field(default_factory=dict)
    provider: Optional[str] = None
    available_providers: list[str] = Field(default_factory=list)
    warmup_ms: Optional[float] = None
    store: Optional[str] = None
    store_ok: Optional[bool] = None
    detail: Optional[str] = None
