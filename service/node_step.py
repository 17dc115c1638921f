"""Where a frame goes: one node step of the service, top to bottom.

A new node's initial image (``NodeStep.node``) or the view after a turn (``NodeStep.view``):

1. **decode** the bytes once, one resize and crop per input size (``service.frames``), at most
   ``max_concurrent_decode`` at once, before the robot's session is touched (a bad image never
   reaches it);
2. **load** the robot's session inside its store transaction; a retry of an earlier request is
   answered from the stored answer here, and a view for a node that awaits none is refused here
   (the one place that refuses a view);
3. in an inference slot (shared fairly among keys and robots; a robot mid-turn goes first):
   **gate** the frame and **decide** (the policy, ``service.policy``: look-around for gated
   bundles, the DQN for the older kinds), **classify the requested view** when the policy asks for
   the frame in hand, **fuse** it into the belief, and decide again until the node is labelled or
   the robot must turn;
4. **answer** (``NodeResponse``'s JSON, kept as the stored answer a retry repeats) and **save**
   the session: the state record and the node it labelled, one appended record.

Each stage's milliseconds are in the answer's ``timings_ms`` (``Stopwatch``) and the metrics.
The map is trimmed by the store (``service.session``); the node step never trims it.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import secrets
import time
from typing import Any, Iterator, NamedTuple

import numpy as np

from scenepolicy.actions import ACTIONS, ROTATE_0
from scenepolicy.labelling import label_and_score
from scenepolicy.service import session
from scenepolicy.service.dqn_policy import DqnPolicy
from scenepolicy.service.fairshare import DecodeSlots, FairSlots
from scenepolicy.service.frames import Frame
from scenepolicy.service.limits import decode_slots
from scenepolicy.service.lookaround import LookAroundPolicy
from scenepolicy.service.policy import Next
from scenepolicy.service.runtime import default_concurrency
from scenepolicy.service.schemas import ApiError, Pose

UNKNOWN_LABEL = "unknown"  # the label below a robot's unknown_below (scenepolicy.bundle.schema reserves it)
from scenepolicy.service.state import AnswerEntry, Edge, NodeDraft, NodeRecord, PrevNode, SessionState, StoredAnswer
from scenepolicy.service.store import ANONYMOUS

log = logging.getLogger("scenepolicy.service")

STAGES = ("queued", "decode", "gate", "classifier", "policy", "store")


class Stopwatch:
    """Milliseconds per stage of one request: the answer's ``timings_ms``, every stage of ``STAGES``
    (0.0 where it did not run) and ``total``. ``queued`` is the time spent waiting for a decode or
    inference slot, ``store`` the session's read: the answer is fixed before the session's write
    (``written_ms``, which the metrics count as store time too)."""

    def __init__(self):
        self.ms = dict.fromkeys(STAGES, 0.0)
        self.written_ms = 0.0
        self.started = time.perf_counter()

    def add(self, name: str, seconds: float) -> None:
        self.ms[name] += seconds * 1000

    @contextlib.contextmanager
    def stage(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, time.perf_counter() - t0)

    def timings(self) -> dict[str, float]:
        out = {k: round(v, 3) for k, v in self.ms.items()}
        out["total"] = round((time.perf_counter() - self.started) * 1000, 3)
        return out


class Step(NamedTuple):
    answer: dict[str, Any]  # NodeResponse's JSON; the stored answer itself
    events: list[str]  # what happened, for the metrics: decisions, "abandoned", "classifier_run"


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def fingerprint(data: bytes, pose: Pose | None, new_path: bool) -> str:
    """What a retry must repeat to be answered from the stored answer: the image bytes, and the
    pose and new_path when given (a changed pose or new_path is another request: node_exists)."""
    h = hashlib.sha256(data)
    if pose is not None or new_path:  # hashed after the image, as if appended (no copy of the image)
        h.update(b"\0" + json.dumps({"pose": None if pose is None else pose.model_dump(), "new_path": bool(new_path)},
                                     sort_keys=True).encode())
    return h.hexdigest()


def damaged(robot_id: str, damage: str) -> str:
    return (f"the store lost part of the session of robot {robot_id} ({damage}): Redis evicted keys or they were "
            "deleted; the map is incomplete and is not served")


class NodeStep:
    def __init__(self, runtime, store, settings, metrics):
        self.rt, self.store, self.settings, self.metrics = runtime, store, settings, metrics
        self.policy = LookAroundPolicy(runtime) if runtime.kind == "gated" else DqnPolicy(runtime)
        self.inference_slots = settings.max_concurrent_inference or default_concurrency(settings.threads)
        # shared fairly by API key, then robot: one client's queue of large frames never delays another's small one
        self.inference = FairSlots(self.inference_slots)
        self.decoding = DecodeSlots(settings.max_concurrent_decode or decode_slots())  # and a lane for small frames

    # ---- the two requests --------------------------------------------------------------------------
    def node(self, robot_id: str, data: bytes, node_id: str | None = None, pose: Pose | None = None,
             new_path: bool = False, abandon_pending: bool = False, session_id: str | None = None,
             owner: str = ANONYMOUS, prices: tuple[float | None, float | None] = (None, None),
             unknown_below: float | None = None) -> tuple[dict, bool]:
        """A new node's initial image: (answer, replayed)."""
        who, clock = (owner, robot_id), Stopwatch()
        frame = self._decode(data, who, clock, mid_turn=False)
        sha = fingerprint(data, pose, new_path)
        t_read = time.perf_counter()
        with self.store.transaction(robot_id) as txn:
            state, created = self._load(txn, robot_id, new_path=new_path, create=True, session_id=session_id, owner=owner)
            clock.add("store", time.perf_counter() - t_read)
            sid = secrets.token_hex(8) if created or not txn.session_id else txn.session_id
            stored = self._stored_answer_of_node(state, node_id, sha)
            if stored is not None:
                return self._done(self._stamp(dict(stored), sid, False), True, [], clock)
            if any(v is not None for v in prices) and self.rt.kind == "gated":  # the robot's sticky setting
                run, turn = state.price or self.rt.default_price
                state.price = (prices[0] if prices[0] is not None else run, prices[1] if prices[1] is not None else turn)
            if unknown_below is not None:  # the robot's sticky threshold (0: off)
                state.unknown_below = unknown_below
            with self.inference.slot(who) as waited:
                clock.add("queued", waited)
                answer, events = self.arrive(state, frame, sha, node_id, pose, new_path, abandon_pending, time.time(), clock)
            self._save(txn, state, self._stamp(answer, sid, created), owner, clock)
        log.info("robot %s node %s: %s", robot_id, answer["node_id"], answer["decision"])
        return self._done(answer, False, events, clock)

    def view(self, robot_id: str, node_id: str, data: bytes, session_id: str | None = None,
             owner: str = ANONYMOUS) -> tuple[dict, bool]:
        """The post-rotation view of the robot's pending node: (answer, replayed). The robot is mid-turn:
        its decode and inference go before new nodes'."""
        who, clock = (owner, robot_id), Stopwatch()
        frame = self._decode(data, who, clock, mid_turn=True)
        sha = sha256(data)
        t_read = time.perf_counter()
        with self.store.transaction(robot_id) as txn:
            state, _ = self._load(txn, robot_id, session_id=session_id)
            clock.add("store", time.perf_counter() - t_read)
            sid = txn.session_id or secrets.token_hex(8)
            stored = self._stored_answer_of_view(state, node_id, sha)
            if stored is not None:
                return self._done(self._stamp(dict(stored), sid, False), True, [], clock)
            with self.inference.slot(who, mid_turn=True) as waited:
                clock.add("queued", waited)
                answer, events = self.see(state, frame, sha, time.time(), clock)
            self._save(txn, state, self._stamp(answer, sid, False), txn.owner or ANONYMOUS, clock)
        log.info("robot %s node %s: view labelled %s", robot_id, node_id, answer.get("label"))
        return self._done(answer, False, events, clock)

    # ---- 1. decode ---------------------------------------------------------------------------------
    def _decode(self, data: bytes, who: tuple[str, str], clock: Stopwatch, mid_turn: bool) -> Frame:
        with self.decoding.slot(who, mid_turn=mid_turn) as waited:
            clock.add("queued", waited)
            with clock.stage("decode"):
                return Frame.decode(self.rt, data, self.settings.max_width, self.settings.max_height, self.settings.max_jpeg_scans)

    # ---- 2. the robot's session, retries and refusals -----------------------------------------------
    def _load(self, txn, robot_id: str, new_path: bool = False, create: bool = False, session_id: str | None = None,
              owner: str = ANONYMOUS) -> tuple[SessionState, bool]:
        """(the robot's session, whether it is new). A request that names the session it continues
        (``session_id``) gets ``session_lost`` when the store no longer has that session (memory
        store restarted, Redis restarted without persistence): never a silent restart. A session
        whose keys fell out of step (Redis evicted some) is ``session_lost`` with the cause; with
        ``new_path`` what is left of it is dropped and a new session starts."""
        if txn.damage is not None:
            if not new_path:
                raise ApiError("session_lost", damaged(robot_id, txn.damage) + ". Send the next node with new_path=true "
                               "(without session_id) to start a new session")
            txn.discard()
        if txn.blob is not None:
            if session_id and txn.session_id and session_id != txn.session_id and not new_path:
                raise ApiError("session_lost", f"robot {robot_id} now has another session than {session_id}; "
                               "its map was lost. Send the next node with new_path=true (without session_id) to go on")
            return session.load(txn), False
        if txn.expired and not new_path:
            raise ApiError("session_expired", f"the session of robot {robot_id} expired after {self.settings.ttl_s:.0f} s idle; "
                           "send the next node with new_path=true to start a new session, or DELETE the robot")
        if session_id and not new_path:
            if session_id == txn.ended_session:
                raise ApiError("session_lost", f"the session {session_id} of robot {robot_id} was ended by a DELETE; its map "
                               "is gone. Send the next node with new_path=true (without session_id) to start a new session")
            raise ApiError("session_lost", f"the session {session_id} of robot {robot_id} is not in the store (the store "
                           "lost its data); its map is gone. Send the next node with new_path=true to start a new session")
        if not create:
            raise ApiError("unknown_robot", f"no session for robot {robot_id}")
        self.store.check_capacity(robot_id, owner)
        return session.new_session(txn, robot_id, time.time()), True

    @staticmethod
    def _stored_answer_of_node(state: SessionState, node_id: str | None, sha: str) -> dict | None:
        """A retry of an initial image: the node's final answer once its view is done, else the stored
        answer of the image; ``node_exists`` for a node id reused with another image."""
        if node_id is None:
            return None
        stored = state.answers.get(node_id, {})
        if stored.get("initial", {}).get("sha") == sha:
            return stored["view"]["response"] if "view" in stored else stored["initial"]["response"]
        if node_id in state.node_ids():
            raise ApiError("node_exists", f"node {node_id} of robot {state.robot_id} was already sent with another image")
        return None

    @staticmethod
    def _stored_answer_of_view(state: SessionState, node_id: str, sha: str) -> dict | None:
        """A retry of the last view (of a node done, or of a gated node that now awaits its next view):
        its stored answer. A view for a node that awaits none is refused here, and only here."""
        p = state.pending
        awaited = p is not None and p.node_id == node_id
        stored = state.answers.get(node_id, {}).get("view")
        if stored is not None and stored["sha"] == sha and (not awaited or p.gated):
            return stored["response"]
        if awaited:
            return None
        if node_id in state.node_ids():
            raise ApiError("node_already_labelled", f"node {node_id} is already labelled; it awaits no view")
        detail = f"robot {state.robot_id} has no node {node_id}"
        if p is not None:
            detail += f" awaiting a view (node {p.node_id} does)"
        raise ApiError("unknown_node", detail)

    # ---- 3. gate, decide, classify, fuse -----------------------------------------------------------
    # ``arrive`` and ``see`` act on a session held by the caller, without store or slots: what the
    # requests above run in their slot, and what the serving benchmark's compute limit runs alone
    def arrive(self, state: SessionState, frame: Frame, sha: str, node_id: str | None, pose: Pose | None,
                new_path: bool, abandon_pending: bool, now: float, clock: Stopwatch) -> Step:
        events: list[str] = []
        abandoned = self._settle_pending(state, abandon_pending, now, clock, events)
        first = state.prev is None or new_path
        node = self._new_node(state, node_id, pose, new_path, first, now)
        look = self.policy.arrive(state, node, frame, first, clock)
        answer = self._decide(state, node, look, frame, sha, "arrival", now, clock, events)
        answer["abandoned"] = abandoned
        events.append(answer["decision"])
        return Step(self._close(state, node.node_id, "initial", sha, answer, now, clock), events)

    def see(self, state: SessionState, frame: Frame, sha: str, now: float, clock: Stopwatch) -> Step:
        p = state.pending
        look = self.policy.resume(p)
        self.policy.fuse(look, self._classify(frame, clock), ACTIONS.index(p.action))
        events = ["classifier_run"]
        answer = self._decide(state, p.node, look, None, sha, "view", now, clock, events)
        return Step(self._close(state, p.node_id, "view", sha, answer, now, clock), events)

    def _decide(self, state: SessionState, node: NodeDraft, look, in_hand: Frame | None, sha: str, how: str,
                now: float, clock: Stopwatch, events: list[str]) -> dict:
        """Decide until the node is labelled or the robot must turn; returns the answer."""
        while True:
            choice = self.policy.decide(state, look, in_hand is not None, clock)
            if choice.next is Next.CLASSIFY:  # the frame in hand is the wanted view
                self.policy.fuse(look, self._classify(in_hand, clock), choice.action)
                events.append("classifier_run")
                in_hand = None
                continue
            if choice.next is Next.TURN:
                state.pending, fields = self.policy.wait(look, node, choice, in_hand, sha, now)
                return self._answer(state, node, **fields)
            labelled = self.policy.label(look, node, how)
            done = self._record(state, labelled, look, now)
            state.pending = None
            return self._answer(state, done, **labelled.answer, label=done.label, score=done.score, probs=done.probs,
                                q=choice.q, **({"unknown": True} if done.unknown else {}))

    def _classify(self, frame: Frame, clock: Stopwatch) -> np.ndarray:
        if frame.crop is not None:
            with clock.stage("decode"):
                frame.tensor()
        with clock.stage("classifier"):
            return self.rt.classify(frame.features())

    def _settle_pending(self, state: SessionState, abandon_pending: bool, now: float, clock: Stopwatch,
                        events: list[str]) -> dict | None:
        """A node still awaiting its view: ``view_pending``, or (``abandon_pending``) labelled from
        the views seen so far. Returns the answer's ``abandoned`` field."""
        p = state.pending
        if p is None:
            return None
        if not abandon_pending:
            raise ApiError("view_pending", {
                "message": f"node {p.node_id} awaits its view after a {p.angle_deg:+d} deg turn; "
                           f"POST it to /v1/node/{p.node_id}/view or pass abandon_pending=true",
                "pending": {"node_id": p.node_id, "angle_deg": p.angle_deg, "action": p.action, "since": p.seen_at},
            })
        look, frame = self.policy.abandoned(p)
        if frame is not None:
            self.policy.fuse(look, self._classify(frame, clock), ROTATE_0)
        done = self._record(state, self.policy.label(look, p.node, "abandoned"), look, now)
        state.pending = None
        events += ["abandoned", "classifier_run"]
        return {"node_id": done.node_id, "label": done.label, "score": done.score}

    @staticmethod
    def _new_node(state: SessionState, node_id: str | None, pose: Pose | None, new_path: bool, first: bool,
                  now: float) -> NodeDraft:
        """The node's place: its path (``new_path`` starts the next one), id and index."""
        if new_path and state.node_count > 0:
            state.path += 1
        if node_id is None:
            n = state.node_count + 1
            ids = state.node_ids()
            while f"n{n}" in ids:
                n += 1
            node_id = f"n{n}"
        state.node_count += 1
        return NodeDraft(node_id=node_id, index=state.node_count, path=state.path, pose=pose, seen_at=now,
                         prev_node_id=None if first else state.prev.node_id)

    def _record(self, state: SessionState, labelled, look, now: float) -> NodeRecord:
        """A labelled node into the map, and made the memory the next node is compared with."""
        node, belief = labelled.node, labelled.belief
        k, score = label_and_score(belief)
        fields = node.model_dump(exclude={"prev_node_id"}, exclude_unset=True)
        threshold = state.unknown_below if state.unknown_below is not None else self.settings.unknown_below
        unknown = {"unknown": True} if threshold and score < threshold else {}  # set only when true: records stay as they were
        done = NodeRecord.model_validate({**fields, **labelled.outcome, "label": UNKNOWN_LABEL if unknown else self.rt.labels[k],
                                          "score": score, **unknown,
                                          "probs": {lab: float(p) for lab, p in zip(self.rt.labels, belief)},
                                          "labelled_at": now})
        state.nodes.append(done)
        if node.prev_node_id is not None:
            state.edges.append(Edge(source=node.prev_node_id, target=done.node_id, path=done.path))
        before = state.prev  # an inherited node ends in its own request: this is still the node it inherits from
        state.prev = PrevNode(node_id=done.node_id, memory=labelled.memory, belief=[float(x) for x in belief],
                              label=done.label, score=score)
        self.policy.remember(state.prev, look, node, before)
        return done

    # ---- 4. answer and save ------------------------------------------------------------------------
    def _answer(self, state: SessionState, node: NodeDraft | NodeRecord, **kw) -> dict:
        base = {
            "robot_id": state.robot_id, "node_id": node.node_id, "index": node.index, "path": node.path,
            "label": None, "score": None, "recognized": False, "probs": None, "classifier_runs": 0, "abandoned": None,
            "bundle": self.rt.describe(),
        }
        base.update(kw)
        return base

    def _close(self, state: SessionState, node_id: str, kind: str, sha: str, answer: dict, now: float,
               clock: Stopwatch) -> dict:
        answer["timings_ms"] = clock.timings()
        entry: AnswerEntry = state.answers.pop(node_id, {})
        entry[kind] = StoredAnswer(sha=sha, response=answer)  # `answer` itself: the session fields are stamped on it
        state.answers[node_id] = entry
        while len(state.answers) > self.settings.max_stored_answers:
            state.answers.popitem(last=False)
        state.updated_at = now
        return answer

    @staticmethod
    def _stamp(answer: dict, sid: str | None, created: bool) -> dict:
        """The session fields of an answer, set in place (on the stored answer too, so a replay repeats them)."""
        answer.setdefault("session_id", sid)
        answer.setdefault("new_session", created)
        return answer

    def _save(self, txn, state: SessionState, answer: dict, owner: str, clock: Stopwatch) -> None:
        t0 = time.perf_counter()
        cut = len(state.nodes) - self.settings.max_map_nodes
        if cut > 0:
            state.dropped += cut
        blob, records, ids = session.pack(state)
        txn.save(blob, records, ids, session_id=answer["session_id"], owner=owner)
        clock.written_ms = (time.perf_counter() - t0) * 1000

    def _done(self, answer: dict, replayed: bool, events: list[str], clock: Stopwatch) -> tuple[dict, bool]:
        if replayed:
            self.metrics.replays.inc()
            return answer, True
        for e in events:
            if e == "classifier_run":
                self.metrics.classifier_runs.inc()
            else:
                self.metrics.decisions.labels(e).inc()
        t = answer["timings_ms"]
        self.metrics.observe_stages({**t, "store": t["store"] + clock.written_ms})
        return answer, False
