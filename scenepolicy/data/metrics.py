"""The evaluation metrics of the paper's Table II, per home and averaged over homes.

Every method (baselines, oracles, the policy through ``training.paper.walk``) produces, per path, one
record per node. Records only need these attributes (``NodeResult`` below has them;
``training.paper.walk.NodeRecord`` is converted by ``as_result``):

- ``correct``: the node's label equals the scan point's label;
- ``inherited``: the node took the previous node's label without running the classifier;
- ``n_classifier_runs``: classified views at this node (a classifier run = one view classified);
- ``initial`` and ``classified``: the arrival view and the views classified at the node, in the
  order the camera faced them; the turns are counted from these, so a method that decides
  several times at a node (the look-around walk, the service) is counted as it turned.

Figures (``home_metrics``):

- ``acc`` = correct nodes / nodes;
- ``re`` = classifier runs / correct nodes (lower is better; inf when no node is right);
- ``runs_per_node`` = classifier runs / nodes;
- ``inherit_rate`` = inherited nodes / nodes; ``inherit_precision`` = correct inherited /
  inherited (None when nothing was inherited);
- ``rotations_per_node`` = nodes where the camera turned away from the arrival view / nodes;
- ``views_per_node`` = classified views / nodes (each is one classifier run, so it equals
  ``runs_per_node``; it is the look-around figure the service's ``views_deg`` lists);
- ``turn_deg_per_node`` = degrees turned / nodes: from the arrival view to each classified view
  in turn, the short way round (the oracles that classify all 12 views turn 330 degrees or more).

``average`` takes the plain mean over homes of each figure (the paper averages per-home
accuracies); ``pooled`` figures over all nodes of all homes are given beside it.
``mct`` (ms of compute per node) is measured separately (``training.onnx_models``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Iterable, Sequence

from scenepolicy.actions import VIEW_STEP_DEG
from scenepolicy.data.homes import VIEWS_PER_POINT, ViewRef


@dataclass
class NodeResult:
    point: int
    initial: ViewRef
    action: int | None  # index into ACTIONS; None for methods without actions (SRM, oracles)
    classified: tuple[ViewRef, ...]  # views the classifier ran on at this node, in order
    label: int
    score: float
    correct: bool
    inherited: bool
    policy_runs: int = 0  # policy network evaluations at this node (for the timed replay)

    @property
    def n_classifier_runs(self) -> int:
        return len(self.classified)


def as_result(rec: Any) -> NodeResult:
    """A ``training.paper.walk.NodeRecord`` (or anything with its fields) -> ``NodeResult``."""
    if isinstance(rec, NodeResult):
        return rec
    initial = getattr(rec, "initial", None)
    initial = (int(rec.point), int(rec.view)) if initial is None else tuple(initial)
    classified = getattr(rec, "classified", None)
    classified = tuple(tuple(v) for v in (rec.classified_views if classified is None else classified))
    n_runs = getattr(rec, "n_classifier_runs", len(classified))
    if n_runs != len(classified):
        raise ValueError(f"record says {n_runs} classifier runs but lists {len(classified)} classified views")
    label = getattr(rec, "label")
    return NodeResult(
        point=int(getattr(rec, "point", initial[0])),
        initial=initial,
        action=None if getattr(rec, "action", None) is None else int(rec.action),
        classified=classified,
        label=int(label) if not isinstance(label, str) else label,
        score=float(getattr(rec, "score", float("nan"))),
        correct=bool(rec.correct),
        inherited=bool(rec.inherited),
        policy_runs=1,
    )


def turn_steps(initial: ViewRef, classified: Sequence[ViewRef]) -> list[int]:
    """Signed 30-degree steps of each turn at a node (positive = clockwise): from the arrival
    view to each classified view in order, the short way round; a view already faced is no turn."""
    steps, facing = [], int(initial[1])
    for _, k in classified:
        step = (int(k) - facing + VIEWS_PER_POINT // 2) % VIEWS_PER_POINT - VIEWS_PER_POINT // 2
        if step:
            steps.append(step)
        facing = int(k)
    return steps


def decision_of(r: Any) -> str:
    """The service's word for a node (``inherit``, ``recognize`` the frame in hand, ``rotate``)."""
    if r.inherited:
        return "inherit"
    return "rotate" if turn_steps(r.initial, r.classified) else "recognize"


@dataclass
class Counts:
    nodes: int = 0
    correct: int = 0
    runs: int = 0
    inherited: int = 0
    inherited_correct: int = 0
    rotations: int = 0  # nodes that turned
    turn_deg: int = 0

    def add(self, r: Any) -> None:
        self.nodes += 1
        self.correct += int(bool(r.correct))
        self.runs += int(r.n_classifier_runs)
        if r.inherited:
            self.inherited += 1
            self.inherited_correct += int(bool(r.correct))
        steps = turn_steps(r.initial, r.classified)
        self.rotations += int(bool(steps))
        self.turn_deg += VIEW_STEP_DEG * sum(abs(s) for s in steps)

    def __iadd__(self, other: "Counts") -> "Counts":
        for k in asdict(self):
            setattr(self, k, getattr(self, k) + getattr(other, k))
        return self

    def figures(self) -> dict[str, float | int | None]:
        n = self.nodes
        if n == 0:
            raise ValueError("no nodes to score")
        return {
            "nodes": n,
            "acc": self.correct / n,
            "re": (self.runs / self.correct) if self.correct else math.inf,
            "runs_per_node": self.runs / n,
            "inherit_rate": self.inherited / n,
            "inherit_precision": (self.inherited_correct / self.inherited) if self.inherited else None,
            "rotations_per_node": self.rotations / n,
            "views_per_node": self.runs / n,
            "turn_deg_per_node": self.turn_deg / n,
        }


FIGURES = ("acc", "re", "runs_per_node", "inherit_rate", "inherit_precision", "rotations_per_node", "views_per_node",
           "turn_deg_per_node")
LOOK_AROUND = ("rotations_per_node", "views_per_node", "turn_deg_per_node")  # how often a method looks around


def count(paths: Iterable[Sequence[Any]]) -> Counts:
    c = Counts()
    for path in paths:
        for r in path:
            c.add(r)
    return c


def home_metrics(paths: Iterable[Sequence[Any]]) -> dict[str, float | int | None]:
    """Figures for one home from its walked paths (a list of lists of node records)."""
    return count(paths).figures()


def average(per_home: dict[str, dict[str, Any]]) -> dict[str, float | None]:
    """Mean over homes of each figure (None where no home has a value, e.g. inherit precision
    for a method that never inherits)."""
    out: dict[str, float | None] = {}
    for key in FIGURES:
        vals = [h[key] for h in per_home.values() if h.get(key) is not None]
        out[key] = (sum(vals) / len(vals)) if vals else None
    return out


def pooled(per_home_counts: Iterable[Counts]) -> dict[str, float | int | None]:
    total = Counts()
    for c in per_home_counts:
        total += c
    return total.figures()


def mean_std(values: Sequence[float | None]) -> dict[str, float | None]:
    """Mean and sample standard deviation over training seeds (std 0.0 for one seed)."""
    vals = [float(v) for v in values if v is not None]
    if not vals:
        return {"mean": None, "std": None, "n": 0}
    m = sum(vals) / len(vals)
    sd = math.sqrt(sum((v - m) ** 2 for v in vals) / (len(vals) - 1)) if len(vals) > 1 else 0.0
    return {"mean": m, "std": sd, "n": len(vals)}


@dataclass
class Timing:
    """Measured compute per node for one method (see ``training.timed_replay``)."""

    ms_per_node: float
    decode_ms_per_node: float
    backend: str  # "onnxruntime fp32" | "onnxruntime int8" | "torch fp32"
    threads: int
    nodes_timed: int
    parts_ms: dict[str, float] = field(default_factory=dict)  # per graph role, ms per node

    def to_dict(self) -> dict:
        return asdict(self)
