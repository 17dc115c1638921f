"""The node step of "The walk" (docs/ARCHITECTURE.md) over a Runtime and a robot's typed session
state (``service.state``). ``ServiceCore`` (``service.core``) runs these steps inside the robot's
store transaction.

Per node: first node of a path -> previous memory = this node's, ``prev_probs`` uniform, inherit
masked. Greedy action over q. inherit -> ``next_belief(rule, prev, None)``; rotate_0 -> classify
this image; another rotation -> ``awaiting_view`` until the rotated view arrives, then classify
it. Memory for the next node = this node's *initial* view (policy features for the shared-backbone
policy, the resized crop for the two-input policy) and its belief. Gated bundles run the
look-around steps of ``service.lookaround`` instead of the policy step.
"""

from __future__ import annotations

import contextlib
import hashlib
import time
from dataclasses import dataclass, field
from typing import Any, Iterator, NamedTuple

import numpy as np
from PIL import Image

from scenepolicy.actions import ACTIONS, ANGLES, INHERIT, ROTATE_0
from scenepolicy.labelling import label_and_score, masked_argmax, next_belief, uniform
from scenepolicy.service.schemas import ApiError, Pose
from scenepolicy.service.state import (AnswerEntry, Edge, Encoded, NodeDraft, NodeRecord, PendingView, PrevNode,
                                       SessionState, StoredAnswer)

__all__ = ["Engine", "NodeRequest", "SessionState", "Step", "Stopwatch", "ViewRequest", "dec", "enc", "sha256"]


def enc(a: np.ndarray) -> Encoded:
    return Encoded.of(a)


def dec(e: Encoded) -> np.ndarray:
    return e.array()


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


STAGES = ("queued", "decode", "gate", "classifier", "policy", "store")


class Stopwatch:
    """Milliseconds per stage of one request: the answer's ``timings_ms``, every stage of ``STAGES``
    (0.0 where it did not run) and ``total``. ``queued`` is the time spent waiting for a decode or
    inference slot."""

    def __init__(self, started: float | None = None):
        self.ms = dict.fromkeys(STAGES, 0.0)
        self.written_ms = 0.0  # the session's write, after the answer is fixed (the metrics count it as store)
        self.started = time.perf_counter() if started is None else started

    def add(self, name: str, seconds: float) -> None:
        self.ms[name] += seconds * 1000

    @contextlib.contextmanager
    def stage(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.ms[name] += (time.perf_counter() - t0) * 1000

    def timings(self) -> dict[str, float]:
        out = {k: round(v, 3) for k, v in self.ms.items()}
        out["total"] = round((time.perf_counter() - self.started) * 1000, 3)
        return out


@dataclass(frozen=True)
class NodeRequest:
    """A new node's initial image, decoded and checked (``ServiceCore.node`` builds it)."""

    image: Image.Image
    sha: str  # what a retry must repeat (image bytes, pose, new_path): ``ServiceCore._fingerprint``
    node_id: str | None = None  # None: the engine names it n<index>
    pose: Pose | None = None
    new_path: bool = False
    abandon_pending: bool = False
    now: float = field(default_factory=time.time)
    clock: Stopwatch = field(default_factory=Stopwatch)  # started when the request arrived; decode and queue time in it


@dataclass(frozen=True)
class ViewRequest:
    """The post-rotation view of a pending node."""

    node_id: str
    image: Image.Image
    sha: str
    now: float = field(default_factory=time.time)
    clock: Stopwatch = field(default_factory=Stopwatch)


class Step(NamedTuple):
    answer: dict[str, Any]  # NodeResponse's JSON; the stored answer itself (ServiceCore stamps it)
    replayed: bool  # answered from the stored answer of an identical earlier request
    events: list[str]  # what happened, for the metrics: decisions, "abandoned", "classifier_run"


def _probs_dict(labels, belief) -> dict[str, float]:
    return {lab: float(p) for lab, p in zip(labels, belief)}


class Engine:
    """Pure node logic: Runtime + SessionState in, new SessionState + answer out."""

    def __init__(self, runtime, max_map_nodes: int = 5000, max_answers: int = 64):
        self.rt = runtime
        self.max_map_nodes = max_map_nodes
        self.max_answers = max_answers
        if runtime.kind == "gated":
            from scenepolicy.service.lookaround import LookAroundSteps

            self.lookaround = LookAroundSteps(self)

    # ---- the two requests ------------------------------------------------------------------------
    def start(self, state: SessionState, req: NodeRequest) -> Step:
        """A new node's initial image. Mutates ``state`` unless the answer is a replay."""
        stored = self._stored_initial(state, req)
        if stored is not None:
            return Step(stored, True, [])
        events: list[str] = []
        clock = req.clock
        abandoned = self._settle_pending(state, req, clock, events)
        first = state.prev is None or req.new_path
        node = self._new_node(state, req, first)
        if self.rt.kind == "gated":
            fields = self.lookaround.start(state, node, req.image, first, req.now, events, clock)
            answer = self._answer(state, node, first_node=first, abandoned=abandoned, **fields)
        else:
            answer = self._policy_step(state, node, req, first, abandoned, clock, events)
        events.append(answer["decision"])
        return self._close(state, node.node_id, "initial", req.sha, answer, events, req.now, clock)

    def view(self, state: SessionState, req: ViewRequest) -> Step:
        """The rotated view of the pending node. Mutates ``state`` unless the answer is a replay."""
        p = state.pending
        stored = state.answers.get(req.node_id, {}).get("view")
        awaited = p is not None and p.node_id == req.node_id
        # a retry of the last view: of a node done, or of a gated node that now awaits its next view
        if stored is not None and stored["sha"] == req.sha and (not awaited or p.gated):
            return Step(stored["response"], True, [])
        if not awaited:
            self._refuse_view(state, req.node_id)
        clock = req.clock
        events: list[str] = []
        if p.gated:
            fields = self.lookaround.view(state, req.image, req.now, events, clock)
            answer = self._answer(state, p.node, first_node=p.first_node, **fields)
        else:
            answer = self._classify_view(state, p, req.image, req.now, clock, events)
        return self._close(state, req.node_id, "view", req.sha, answer, events, req.now, clock)

    def map_of(self, state: SessionState) -> dict:
        p = state.pending
        return {
            "robot_id": state.robot_id, "labels": list(self.rt.labels), "nodes": [n.dump() for n in state.nodes],
            "edges": [e.dump() for e in state.edges],
            "pending": None if p is None else {"node_id": p.node_id, "angle_deg": p.angle_deg, "action": p.action, "since": p.seen_at},
            "dropped_nodes": state.dropped, "created_at": state.created_at, "updated_at": state.updated_at,
            "bundle": self.rt.describe(),
        }

    # ---- start, step by step ---------------------------------------------------------------------
    def _stored_initial(self, state: SessionState, req: NodeRequest) -> dict | None:
        """The stored answer of an identical earlier request; ``node_exists`` for a reused node id."""
        if req.node_id is None:
            return None
        stored = state.answers.get(req.node_id, {}).get("initial")
        if stored is not None and stored["sha"] == req.sha:
            return stored["response"]
        if req.node_id in state.node_ids():
            raise ApiError("node_exists", f"node {req.node_id} of robot {state.robot_id} was already sent with another image")
        return None

    def _settle_pending(self, state: SessionState, req: NodeRequest, clock: Stopwatch, events: list[str]) -> dict | None:
        """A node still awaiting its view: ``view_pending``, or (``abandon_pending``) labelled from
        the views seen so far. Returns the answer's ``abandoned`` field."""
        p = state.pending
        if p is None:
            return None
        if not req.abandon_pending:
            raise ApiError("view_pending", {
                "message": f"node {p.node_id} awaits its view after a {p.angle_deg:+d} deg turn; "
                           f"POST it to /v1/node/{p.node_id}/view or pass abandon_pending=true",
                "pending": {"node_id": p.node_id, "angle_deg": p.angle_deg, "action": p.action, "since": p.seen_at},
            })
        if p.gated:  # the belief after the views seen so far labels it
            done = self.lookaround.abandon(state, p, req.now, clock)
        else:
            with clock.stage("classifier"):
                probs = self.rt.classify(self._classifier_features(p))
            belief = next_belief(self.rt.rule, None if p.prev_belief is None else np.asarray(p.prev_belief), probs)
            done = self._finish(state, p.node, p.memory, belief, req.now, view="initial_abandoned", recognized=True,
                                classifier_runs=1)
        state.pending = None
        events += ["abandoned", "classifier_run"]
        return {"node_id": done.node_id, "label": done.label, "score": done.score}

    def _new_node(self, state: SessionState, req: NodeRequest, first: bool) -> NodeDraft:
        """The node's place: its path (``new_path`` starts the next one), id and index."""
        if req.new_path and state.node_count > 0:
            state.path += 1
        node_id = req.node_id
        if node_id is None:
            n = state.node_count + 1
            ids = state.node_ids()
            while f"n{n}" in ids:
                n += 1
            node_id = f"n{n}"
        state.node_count += 1
        return NodeDraft(node_id=node_id, index=state.node_count, path=state.path, pose=req.pose, seen_at=req.now,
                         prev_node_id=None if first else state.prev.node_id)

    def _policy_step(self, state: SessionState, node: NodeDraft, req: NodeRequest, first: bool, abandoned: dict | None,
                     clock: Stopwatch, events: list[str]) -> dict:
        """DQN bundles: the greedy action over q, then inherit / classify now / await the rotated view."""
        rt = self.rt
        with clock.stage("decode"):
            crop = rt.crop(req.image)
            x = rt.normalise(crop)
        with clock.stage("policy"):
            prev_belief = None if first else np.asarray(state.prev.belief, np.float64)
            prev_probs = uniform(len(rt.labels)) if first else prev_belief
            f_bb = None
            if rt.kind == "shared_backbone":
                f_bb = None if rt.separate_policy_backbone else rt.features(x)
                cur = rt.policy_features(x, f_bb)
                prev = cur if first else dec(state.prev.memory)
                memory = enc(cur)
                q = rt.q_values(prev, cur, prev_probs)
            else:
                prev = x if first else rt.normalise(dec(state.prev.memory))
                memory = enc(crop)
                q = rt.q_values(prev, x, prev_probs)
            action = masked_argmax(q, first_node=first)
        qs = [float(v) for v in q]
        common = dict(action=ACTIONS[action], first_node=first, abandoned=abandoned, q=qs)

        if action == INHERIT:
            belief = next_belief(rt.rule, prev_belief, None)
            node = node.model_copy(update=dict(decision="inherit", angle_deg=None, inherited=True))
            done = self._finish(state, node, memory, belief, req.now, recognized=False, view="none", classifier_runs=0)
        elif action == ROTATE_0:
            with clock.stage("classifier"):
                probs = rt.classify(f_bb if f_bb is not None else rt.features(x))
            belief = next_belief(rt.rule, prev_belief, probs)
            node = node.model_copy(update=dict(decision="recognize", angle_deg=0, inherited=False))
            done = self._finish(state, node, memory, belief, req.now, recognized=True, view="initial", classifier_runs=1)
            events.append("classifier_run")
        else:
            angle = ANGLES[action]
            pending = PendingView(node_id=node.node_id, action=ACTIONS[action], angle_deg=angle, memory=memory,
                                  prev_belief=None if prev_belief is None else [float(v) for v in prev_belief],
                                  first_node=first, seen_at=req.now, initial_sha=req.sha, q=qs,
                                  node=node.model_copy(update=dict(decision="rotate", angle_deg=angle, inherited=False)))
            if f_bb is None:  # two-input policy or a separate policy backbone: keep the image
                pending.crop = enc(crop)
            state.pending = pending
            return self._answer(state, node, decision="rotate", angle_deg=angle, status="awaiting_view", **common)
        return self._answer(state, done, decision=done.decision, angle_deg=done.angle_deg, status="done", label=done.label,
                            score=done.score, recognized=done.recognized, probs=done.probs,
                            classifier_runs=done.classifier_runs, **common)

    # ---- view, step by step ----------------------------------------------------------------------
    def _refuse_view(self, state: SessionState, node_id: str) -> None:
        p = state.pending
        if any(n.node_id == node_id for n in state.nodes):
            raise ApiError("node_already_labelled", f"node {node_id} is already labelled; it awaits no view")
        detail = f"robot {state.robot_id} has no node {node_id}"
        if p is not None:
            detail += f" awaiting a view (node {p.node_id} does)"
        raise ApiError("unknown_node", detail)

    def _classify_view(self, state: SessionState, p: PendingView, img, now: float, clock: Stopwatch,
                       events: list[str]) -> dict:
        rt = self.rt
        with clock.stage("decode"):
            x = rt.normalise(rt.crop(img))
        with clock.stage("classifier"):
            probs = rt.classify(rt.features(x))
        belief = next_belief(rt.rule, None if p.prev_belief is None else np.asarray(p.prev_belief), probs)
        done = self._finish(state, p.node, p.memory, belief, now, view="rotated", recognized=True, classifier_runs=1)
        state.pending = None
        events.append("classifier_run")
        return self._answer(state, done, decision="rotate", action=p.action, angle_deg=p.angle_deg, status="done",
                            label=done.label, score=done.score, recognized=True, probs=done.probs, classifier_runs=1,
                            first_node=p.first_node, q=p.q)

    # ---- shared bookkeeping ----------------------------------------------------------------------
    def _answer(self, state: SessionState, node: NodeDraft | NodeRecord, **kw) -> dict:
        base = {
            "robot_id": state.robot_id, "node_id": node.node_id, "index": node.index, "path": node.path,
            "label": None, "score": None, "recognized": False, "probs": None, "classifier_runs": 0, "abandoned": None,
            "bundle": self.rt.describe(),
        }
        base.update(kw)
        return base

    def _close(self, state: SessionState, node_id: str, kind: str, sha: str, answer: dict, events: list[str], now: float,
               clock: Stopwatch) -> Step:
        answer["timings_ms"] = clock.timings()
        self._remember(state, node_id, kind, sha, answer)
        state.updated_at = now
        return Step(answer, False, events)

    def _remember(self, state: SessionState, node_id: str, kind: str, sha: str, answer: dict) -> None:
        entry: AnswerEntry = state.answers.pop(node_id, {})
        entry[kind] = StoredAnswer(sha=sha, response=answer)  # `answer` itself: ServiceCore adds the session fields to it
        state.answers[node_id] = entry
        while len(state.answers) > self.max_answers:
            state.answers.popitem(last=False)

    def _finish(self, state: SessionState, node: NodeDraft, memory: Encoded, belief: np.ndarray, now: float,
                **outcome) -> NodeRecord:
        """Record a labelled node in the map and make it the memory for the next node. ``outcome``:
        the fields the draft does not have yet (view, recognized, classifier_runs, ...)."""
        k, score = label_and_score(belief)
        fields = node.model_dump(exclude={"prev_node_id"}, exclude_unset=True)
        done = NodeRecord.model_validate({**fields, **outcome, "label": self.rt.labels[k], "score": score,
                                          "probs": _probs_dict(self.rt.labels, belief), "labelled_at": now})
        state.nodes.append(done)
        if node.prev_node_id is not None:
            state.edges.append(Edge(source=node.prev_node_id, target=done.node_id, path=done.path))
        if len(state.nodes) > self.max_map_nodes:
            cut = len(state.nodes) - self.max_map_nodes
            gone = {n.node_id for n in state.nodes[:cut]}
            state.nodes = state.nodes[cut:]
            state.edges = [e for e in state.edges if e.source not in gone and e.target not in gone]
            state.dropped += cut
        state.prev = PrevNode(node_id=done.node_id, memory=memory, belief=[float(x) for x in belief], label=done.label,
                              score=score)
        return done

    def _classifier_features(self, pending: PendingView) -> np.ndarray:
        if pending.crop is None:  # shared backbone: the node's memory is the backbone's features
            return dec(pending.memory)
        return self.rt.features(self.rt.normalise(dec(pending.crop)))
