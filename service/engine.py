"""The node step of "The walk" (docs/ARCHITECTURE.md), over a Runtime and a serialisable session
state, plus ``NodeService``: the same steps inside a store transaction.

Per node: first node of a path -> previous memory = this node's, ``prev_probs`` uniform, inherit
masked. Greedy action over q. inherit -> ``next_belief(rule, prev, None)``; rotate_0 -> classify
this image; another rotation -> ``awaiting_view`` until the rotated view arrives, then classify
it. Memory for the next node = this node's *initial* view (policy features for the shared-backbone
policy, the resized crop for the two-input policy) and its belief.
"""

from __future__ import annotations

import base64
import hashlib
import json
import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from scenepolicy.actions import ACTIONS, ANGLES, INHERIT, ROTATE_0
from scenepolicy.labelling import label_and_score, masked_argmax, next_belief, uniform
from scenepolicy.service.schemas import ApiError

STATE_VERSION = 1


def enc(a: np.ndarray) -> dict:
    a = np.ascontiguousarray(a)
    return {"dtype": str(a.dtype), "shape": list(a.shape), "b64": base64.b64encode(a.tobytes()).decode("ascii")}


def dec(d: dict) -> np.ndarray:
    return np.frombuffer(base64.b64decode(d["b64"]), dtype=np.dtype(d["dtype"])).reshape(d["shape"]).copy()


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@dataclass
class SessionState:
    robot_id: str
    created_at: float
    updated_at: float
    node_count: int = 0
    path: int = 0
    prev: dict | None = None  # node_id, memory (enc), belief (list), label, score
    pending: dict | None = None
    nodes: list = field(default_factory=list)
    edges: list = field(default_factory=list)
    dropped: int = 0
    answers: "OrderedDict[str, dict]" = field(default_factory=OrderedDict)  # node_id -> {initial|view: {sha, response}}
    price: list | None = None  # gated bundles: [per classifier run, per 30 degrees], set by the robot's requests

    def to_bytes(self) -> bytes:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["answers"] = list(self.answers.items())
        d["v"] = STATE_VERSION
        return json.dumps(d, separators=(",", ":")).encode()

    @classmethod
    def from_bytes(cls, blob: bytes) -> "SessionState":
        d = json.loads(blob)
        d.pop("v", None)
        d["answers"] = OrderedDict((k, v) for k, v in d["answers"])
        return cls(**d)

    def node_ids(self) -> set[str]:
        ids = {n["node_id"] for n in self.nodes}
        if self.pending:
            ids.add(self.pending["node_id"])
        return ids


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

    # ---- helpers ---------------------------------------------------------------------------------
    def _answer(self, state: SessionState, node: dict, **kw) -> dict:
        base = {
            "robot_id": state.robot_id, "node_id": node["node_id"], "index": node["index"], "path": node["path"],
            "label": None, "score": None, "recognized": False, "probs": None, "classifier_runs": 0, "abandoned": None,
            "bundle": self.rt.describe(),
        }
        base.update(kw)
        return base

    def _remember(self, state: SessionState, node_id: str, kind: str, sha: str, answer: dict) -> None:
        entry = state.answers.pop(node_id, {})
        entry[kind] = {"sha": sha, "response": answer}
        state.answers[node_id] = entry
        while len(state.answers) > self.max_answers:
            state.answers.popitem(last=False)

    def _finish(self, state: SessionState, node: dict, memory: dict, belief: np.ndarray, now: float) -> None:
        """Record a labelled node in the map and make it the memory for the next node."""
        k, score = label_and_score(belief)
        node.update(label=self.rt.labels[k], score=score, probs=_probs_dict(self.rt.labels, belief), labelled_at=now)
        prev_id = node.pop("prev_node_id", None)
        state.nodes.append(node)
        if prev_id is not None:
            state.edges.append({"source": prev_id, "target": node["node_id"], "path": node["path"]})
        if len(state.nodes) > self.max_map_nodes:
            cut = len(state.nodes) - self.max_map_nodes
            gone = {n["node_id"] for n in state.nodes[:cut]}
            state.nodes = state.nodes[cut:]
            state.edges = [e for e in state.edges if e["source"] not in gone and e["target"] not in gone]
            state.dropped += cut
        state.prev = {"node_id": node["node_id"], "memory": memory, "belief": [float(x) for x in belief],
                      "label": node["label"], "score": score}

    def _classifier_features(self, pending: dict) -> np.ndarray:
        if "crop" not in pending:  # shared backbone: the node's memory is the backbone's features
            return dec(pending["memory"])
        return self.rt.features(self.rt.normalise(dec(pending["crop"])))

    # ---- the two requests ------------------------------------------------------------------------
    def start(self, state: SessionState, img, sha: str, node_id: str | None, pose: dict | None, new_path: bool,
              abandon_pending: bool, now: float, t_decode_ms: float = 0.0, t_start: float | None = None) -> tuple[dict, bool, list[str]]:
        """A new node's initial image. Returns (answer, replayed, events); mutates ``state``."""
        events: list[str] = []
        if node_id is not None:
            stored = state.answers.get(node_id, {}).get("initial")
            if stored is not None and stored["sha"] == sha:
                return stored["response"], True, events
            if node_id in state.node_ids():
                raise ApiError("node_exists", f"node {node_id} of robot {state.robot_id} was already sent with another image")
        abandoned = None
        t_cls = 0.0
        if state.pending is not None:
            p = state.pending
            if not abandon_pending:
                raise ApiError("view_pending", {
                    "message": f"node {p['node_id']} awaits its view after a {p['angle_deg']:+d} deg turn; "
                               f"POST it to /v1/node/{p['node_id']}/view or pass abandon_pending=true",
                    "pending": {"node_id": p["node_id"], "angle_deg": p["angle_deg"], "action": p["action"], "since": p["seen_at"]},
                })
            if p.get("gated"):  # the belief after the views seen so far labels it
                look = p["look"]
                node = dict(p["node"], view="initial_abandoned", recognized=look["n_views"] > 0, classifier_runs=look["n_views"])
                self.lookaround.finish(state, node, look, now)
            else:
                t0 = time.perf_counter()
                probs = self.rt.classify(self._classifier_features(p))
                t_cls += (time.perf_counter() - t0) * 1000
                belief = next_belief(self.rt.rule, None if p["prev_belief"] is None else np.asarray(p["prev_belief"]), probs)
                node = dict(p["node"], view="initial_abandoned", recognized=True, classifier_runs=1)
                self._finish(state, node, p["memory"], belief, now)
            abandoned = {"node_id": node["node_id"], "label": node["label"], "score": node["score"]}
            state.pending = None
            events += ["abandoned", "classifier_run"]
        first = state.prev is None or new_path
        if new_path and state.node_count > 0:
            state.path += 1
        if node_id is None:
            n = state.node_count + 1
            ids = state.node_ids()
            while f"n{n}" in ids:
                n += 1
            node_id = f"n{n}"
        state.node_count += 1
        node = {"node_id": node_id, "index": state.node_count, "path": state.path, "pose": pose, "seen_at": now,
                "prev_node_id": None if first else state.prev["node_id"]}

        rt = self.rt
        if rt.kind == "gated":
            fields, t_pol, t_cls2 = self.lookaround.start(state, node, img, first, now, events)
            answer = self._answer(state, node, first_node=first, abandoned=abandoned, **fields)
            return self._close(state, node_id, "initial", sha, answer, events, now, t_decode_ms, t_pol, t_cls + t_cls2, t_start)
        t0 = time.perf_counter()
        crop = rt.crop(img)
        x = rt.normalise(crop)
        t_decode_ms += (time.perf_counter() - t0) * 1000
        t0 = time.perf_counter()
        prev_belief = None if first else np.asarray(state.prev["belief"], np.float64)
        prev_probs = uniform(len(rt.labels)) if first else prev_belief
        f_bb = None
        if rt.kind == "shared_backbone":
            f_bb = None if rt.separate_policy_backbone else rt.features(x)
            cur = rt.policy_features(x, f_bb)
            prev = cur if first else dec(state.prev["memory"])
            memory = enc(cur)
            q = rt.q_values(prev, cur, prev_probs)
        else:
            prev = x if first else rt.normalise(dec(state.prev["memory"]))
            memory = enc(crop)
            q = rt.q_values(prev, x, prev_probs)
        action = masked_argmax(q, first_node=first)
        t_pol = (time.perf_counter() - t0) * 1000
        qs = [float(v) for v in q]
        common = dict(action=ACTIONS[action], first_node=first, abandoned=abandoned, q=qs)

        if action == INHERIT or action == ROTATE_0:
            if action == INHERIT:
                belief = next_belief(rt.rule, prev_belief, None)
                node.update(decision="inherit", angle_deg=None, inherited=True, recognized=False, view="none", classifier_runs=0)
            else:
                t0 = time.perf_counter()
                probs = rt.classify(f_bb if f_bb is not None else rt.features(x))
                t_cls += (time.perf_counter() - t0) * 1000
                belief = next_belief(rt.rule, prev_belief, probs)
                node.update(decision="recognize", angle_deg=0, inherited=False, recognized=True, view="initial", classifier_runs=1)
                events.append("classifier_run")
            self._finish(state, node, memory, belief, now)
            answer = self._answer(state, node, decision=node["decision"], angle_deg=node["angle_deg"], status="done",
                                  label=node["label"], score=node["score"], recognized=node["recognized"],
                                  probs=node["probs"], classifier_runs=node["classifier_runs"], **common)
        else:
            angle = ANGLES[action]
            pending = {"node_id": node_id, "action": ACTIONS[action], "angle_deg": angle, "memory": memory,
                       "prev_belief": None if prev_belief is None else [float(v) for v in prev_belief],
                       "first_node": first, "seen_at": now, "initial_sha": sha, "q": qs,
                       "node": dict(node, decision="rotate", angle_deg=angle, inherited=False)}
            if f_bb is None:  # two-input policy or a separate policy backbone: keep the image
                pending["crop"] = enc(crop)
            state.pending = pending
            answer = self._answer(state, node, decision="rotate", angle_deg=angle, status="awaiting_view", **common)
        events.append(answer["decision"])
        answer["timings_ms"] = {"decode": round(t_decode_ms, 3), "policy": round(t_pol, 3), "classifier": round(t_cls, 3),
                                "total": round((time.perf_counter() - (t_start or t0)) * 1000, 3)}
        self._remember(state, node_id, "initial", sha, answer)
        state.updated_at = now
        return answer, False, events

    def _close(self, state: SessionState, node_id: str, kind: str, sha: str, answer: dict, events: list[str], now: float,
               t_decode_ms: float, t_pol: float, t_cls: float, t_start: float | None) -> tuple[dict, bool, list[str]]:
        if kind == "initial":
            events.append(answer["decision"])
        answer["timings_ms"] = {"decode": round(t_decode_ms, 3), "policy": round(t_pol, 3), "classifier": round(t_cls, 3),
                                "total": round((time.perf_counter() - (t_start or time.perf_counter())) * 1000, 3)}
        self._remember(state, node_id, kind, sha, answer)
        state.updated_at = now
        return answer, False, events

    def view(self, state: SessionState, node_id: str, img, sha: str, now: float,
             t_decode_ms: float = 0.0, t_start: float | None = None) -> tuple[dict, bool, list[str]]:
        p = state.pending
        stored = state.answers.get(node_id, {}).get("view")
        awaited = p is not None and p["node_id"] == node_id
        # a retry of the last view: of a node done, or of a gated node that now awaits its next view
        if stored is not None and stored["sha"] == sha and (not awaited or p.get("gated")):
            return stored["response"], True, []
        if not awaited:
            if any(n["node_id"] == node_id for n in state.nodes):
                raise ApiError("node_already_labelled", f"node {node_id} is already labelled; it awaits no view")
            detail = f"robot {state.robot_id} has no node {node_id}"
            if p is not None:
                detail += f" awaiting a view (node {p['node_id']} does)"
            raise ApiError("unknown_node", detail)
        rt = self.rt
        if p.get("gated"):
            events: list[str] = []
            node = dict(p["node"])
            fields, t_cls = self.lookaround.view(state, img, now, events)
            answer = self._answer(state, node, first_node=p["first_node"], **fields)
            return self._close(state, node_id, "view", sha, answer, events, now, t_decode_ms, 0.0, t_cls, t_start)
        t0 = time.perf_counter()
        x = rt.normalise(rt.crop(img))
        t_decode_ms += (time.perf_counter() - t0) * 1000
        t0 = time.perf_counter()
        probs = rt.classify(rt.features(x))
        t_cls = (time.perf_counter() - t0) * 1000
        belief = next_belief(rt.rule, None if p["prev_belief"] is None else np.asarray(p["prev_belief"]), probs)
        node = dict(p["node"], view="rotated", recognized=True, classifier_runs=1)
        self._finish(state, node, p["memory"], belief, now)
        state.pending = None
        answer = self._answer(state, node, decision="rotate", action=p["action"], angle_deg=p["angle_deg"], status="done",
                              label=node["label"], score=node["score"], recognized=True, probs=node["probs"],
                              classifier_runs=1, first_node=p["first_node"], q=p["q"])
        answer["timings_ms"] = {"decode": round(t_decode_ms, 3), "policy": 0.0, "classifier": round(t_cls, 3),
                                "total": round((time.perf_counter() - (t_start or t0)) * 1000, 3)}
        self._remember(state, node_id, "view", sha, answer)
        state.updated_at = now
        return answer, False, ["classifier_run"]

    def map_of(self, state: SessionState) -> dict:
        p = state.pending
        return {
            "robot_id": state.robot_id, "labels": list(self.rt.labels), "nodes": state.nodes, "edges": state.edges,
            "pending": None if p is None else {"node_id": p["node_id"], "angle_deg": p["angle_deg"], "action": p["action"], "since": p["seen_at"]},
            "dropped_nodes": state.dropped, "created_at": state.created_at, "updated_at": state.updated_at,
            "bundle": self.rt.describe(),
        }
