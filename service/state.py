"""A robot's session state, typed: what the node step (``service.node_step``) reads and writes per
node, and how the stores serialise it.

``SessionState`` is the state record (one per robot, bounded: it holds the previous node's
memory, the pending node, the recent answers and the counters); the map is ``nodes`` (one
``NodeRecord`` per labelled node) and ``edges``, which the stores keep as appended records
(``service.session``). The records are pydantic models serialised with only the fields that
were set (``exclude_unset``): a key is present in the JSON exactly when the node step set it, as in
the dicts of the state's first layout (version 1), so states written by earlier versions load
unchanged and this version writes the same JSON. The stored answers are typed dicts (the
service's own answers, many per state: no validation on each request; kept as their JSON text until
one is read, ``service.stored_answers``). ``to_bytes`` /
``from_bytes`` round-trip (tests/test_service_contract.py checks it on states written by the
previous version and through both stores).
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal, TypedDict, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, TypeAdapter

from scenepolicy.service.schemas import Pose
from scenepolicy.service.stored_answers import StoredAnswers, split_record

STATE_VERSION = 1

Decision = Literal["inherit", "recognize", "rotate"]
View = Literal["initial", "rotated", "none", "initial_abandoned"]


class Record(BaseModel):
    """A stored record: unknown keys are ignored, assignments are not validated (the node step writes
    these in its hot path), and dumps leave out the fields never set."""

    model_config = ConfigDict(extra="ignore")

    def dump(self) -> dict[str, Any]:
        return self.model_dump(mode="json", exclude_unset=True)


class Encoded(Record):
    """A numpy array as JSON: dtype, shape and the raw bytes in base64."""

    dtype: str
    shape: list[int]
    b64: str

    @classmethod
    def of(cls, a: np.ndarray) -> "Encoded":
        a = np.ascontiguousarray(a)
        return cls(dtype=str(a.dtype), shape=list(a.shape), b64=base64.b64encode(a.tobytes()).decode("ascii"))

    def array(self) -> np.ndarray:
        return np.frombuffer(base64.b64decode(self.b64), dtype=np.dtype(self.dtype)).reshape(self.shape).copy()


class NodeDraft(Record):
    """A node between its initial image and its label: where it is, and the decision once known."""

    node_id: str
    index: int
    path: int
    pose: Pose | None
    seen_at: float
    prev_node_id: str | None  # the previous node of its path (the map's edge), None on a path's first node
    decision: Decision | None = None
    angle_deg: int | None = None
    inherited: bool | None = None


class NodeRecord(Record):
    """A labelled node of the map (what ``GET /v1/robots/{id}/map`` shows, plus ``classifier_runs``)."""

    node_id: str
    index: int
    path: int
    pose: Pose | None
    seen_at: float
    decision: Decision
    angle_deg: int | None
    inherited: bool
    recognized: bool
    view: View
    classifier_runs: int
    views_deg: list[int] | None = None  # gated bundles: the views classified, degrees from the arrival heading
    label: str
    score: float
    unknown: bool = False  # the score was below the robot's unknown_below: label is "unknown"
    probs: dict[str, float]
    labelled_at: float


class Edge(Record):
    source: str
    target: str
    path: int


class MapRecord(Record):
    """One appended map record of the stores: a node and the edge that reaches it (or null)."""

    node: NodeRecord
    edge: Edge | None


class PrevNode(Record):
    """The previous labelled node: the memory the policy compares the next node with."""

    node_id: str
    memory: Encoded  # policy features (shared backbone), the resized crop (two-input), gate features (gated)
    belief: list[float]
    label: str
    score: float
    # gated bundles only
    gate_probs: list[float] | None = None
    pose: Pose | None = None
    since_run: int = 0  # nodes since the classifier last ran
    run_pose: Pose | None = None  # the pose where it last ran
    run_memory: Encoded | None = None  # gate features of the arrival frame where it last ran (None: ``memory``)


class LookState(Record):
    """A gated node's look-around so far (``scenepolicy.gated_state`` reads these as its state vector)."""

    prior: list[float]
    belief: list[float]
    gate_cur: list[float]
    gate_prev: list[float]
    similarity: float
    n_views: int
    taken: list[bool]
    offset: int  # hops from the arrival heading the robot faces now
    first: bool
    angles: list[int]
    since_run: int
    pose: list[float]
    run_pose: Pose | None
    memory: Encoded
    run_similarity: float | None = None  # cosine of the gate features with those where the classifier last ran


class PendingView(Record):
    """A node of a DQN bundle that awaits its post-rotation view."""

    gated: ClassVar[bool] = False
    node_id: str
    action: str
    angle_deg: int
    memory: Encoded
    prev_belief: list[float] | None
    first_node: bool
    seen_at: float
    initial_sha: str
    q: list[float]
    node: NodeDraft
    crop: Encoded | None = None  # set when the classifier cannot reuse `memory` (two-input or a separate policy backbone)


class LookPending(Record):
    """A node of a gated bundle that awaits its next view."""

    node_id: str
    gated: Literal[True]
    action: str
    angle_deg: int
    look: LookState
    first_node: bool
    seen_at: float
    q: list[float]
    node: NodeDraft
    # a path's first node that turned before any view has nothing to inherit: its initial frame
    # (the classifier's crop) is kept, so that abandoning the node labels it from that frame
    initial_crop: Encoded | None = None


class StoredAnswer(TypedDict):
    sha: str  # the request's fingerprint (image bytes, pose, new_path)
    response: dict[str, Any]  # the answer as sent (NodeResponse's JSON), repeated to a retry


class AnswerEntry(TypedDict, total=False):
    """A node's stored answers. Typed dicts, not models: up to ``max_stored_answers`` of these are in
    every state record, read and written on every request, and they hold the service's own answers."""

    initial: StoredAnswer
    view: StoredAnswer


Pending = Union[LookPending, PendingView]
_pending = TypeAdapter(Pending | None)


@dataclass
class SessionState:
    """A robot's session; the stores keep ``to_bytes()`` without the map, and the map as records."""

    robot_id: str
    created_at: float
    updated_at: float
    node_count: int = 0
    path: int = 0
    prev: PrevNode | None = None
    pending: Pending | None = None
    nodes: list[NodeRecord] = field(default_factory=list)
    edges: list[Edge] = field(default_factory=list)
    dropped: int = 0
    answers: StoredAnswers = field(default_factory=StoredAnswers)  # node id -> its answers (AnswerEntry), oldest first
    price: tuple[float, float] | None = None  # gated bundles: (per classifier run, per 30 degrees), set by the robot
    unknown_below: float | None = None  # the robot's threshold for an "unknown" label (None: the server's)

    def to_dict(self, answers: bool = True) -> dict[str, Any]:
        d = {
            "robot_id": self.robot_id, "created_at": self.created_at, "updated_at": self.updated_at,
            "node_count": self.node_count, "path": self.path,
            "prev": None if self.prev is None else self.prev.dump(),
            "pending": None if self.pending is None else self.pending.dump(),
            "nodes": [n.dump() for n in self.nodes], "edges": [e.dump() for e in self.edges],
            "dropped": self.dropped, "answers": [[k, v] for k, v in self.answers.items()] if answers else None,
            "price": None if self.price is None else list(self.price),
        }
        if self.unknown_below is not None:
            d["unknown_below"] = self.unknown_below
        if not answers:
            del d["answers"]
        return d

    def to_bytes(self) -> bytes:
        """The same JSON as ``json.dumps({**self.to_dict(), "v": STATE_VERSION})`` without spaces; the
        stored answers are spliced in as their text (``service.stored_answers``)."""
        d = self.to_dict(answers=False)
        head = json.dumps({k: d[k] for k in d if k != "price"}, separators=(",", ":")).encode()
        extra = {"unknown_below": self.unknown_below} if self.unknown_below is not None else {}  # absent: as before
        tail = json.dumps({"price": d["price"], **extra, "v": STATE_VERSION}, separators=(",", ":")).encode()
        return head[:-1] + b',"answers":' + self.answers.text() + b"," + tail[1:]

    @classmethod
    def from_dict(cls, d: dict[str, Any], answers: StoredAnswers | None = None) -> "SessionState":
        return cls(
            robot_id=d["robot_id"], created_at=d["created_at"], updated_at=d["updated_at"],
            node_count=d.get("node_count", 0), path=d.get("path", 0),
            prev=None if d.get("prev") is None else PrevNode.model_validate(d["prev"]),
            pending=_pending.validate_python(d.get("pending")),
            nodes=[NodeRecord.model_validate(n) for n in d.get("nodes", ())],
            edges=[Edge.model_validate(e) for e in d.get("edges", ())],
            dropped=d.get("dropped", 0),
            answers=answers if answers is not None else StoredAnswers((k, v) for k, v in d.get("answers", ())),
            price=None if d.get("price") is None else tuple(d["price"]),
            unknown_below=d.get("unknown_below"),
        )

    @classmethod
    def from_bytes(cls, blob: bytes) -> "SessionState":
        split = split_record(blob)
        if split is None:  # a record of another layout: parsed whole
            return cls.from_dict(json.loads(blob))
        return cls.from_dict(*split)

    def node_ids(self) -> set[str]:
        ids = {n.node_id for n in self.nodes}
        if self.pending is not None:
            ids.add(self.pending.node_id)
        return ids
