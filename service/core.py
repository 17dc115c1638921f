"""``ServiceCore``, what the routes call: decode + validate the input first (a bad input never
reaches the session), then the robot's store transaction around the engine step. Blocking; the
routes run it in the thread pool. The text fields are parsed before this (``service.parsing``)."""

from __future__ import annotations

import json
import logging
import os
import secrets
import time

from PIL import Image

from scenepolicy.service.auth import Auth, load_keys_file
from scenepolicy.service.engine import Engine, NodeRequest, Stopwatch, ViewRequest, sha256
from scenepolicy.service.fairshare import FairSlots
from scenepolicy.service.images import decode
from scenepolicy.service.memory import bound_large_allocations
from scenepolicy.service.metrics import Metrics
from scenepolicy.service.runtime import Runtime, default_concurrency
from scenepolicy.service.schemas import ApiError, Pose
from scenepolicy.service.settings import Settings
from scenepolicy.service import session
from scenepolicy.service.state import SessionState
from scenepolicy.service.store import ANONYMOUS, BaseStore, make_store

log = logging.getLogger("scenepolicy.service")


def _damaged(robot_id: str, damage: str) -> str:
    return (f"the store lost part of the session of robot {robot_id} ({damage}): Redis evicted keys or they were "
            "deleted; the map is incomplete and is not served")


class ServiceCore:
    def __init__(self, settings: Settings, runtime: Runtime | None = None, store: BaseStore | None = None):
        self.settings = settings
        bound_large_allocations()
        self.metrics = Metrics()
        self.runtime = runtime or Runtime(settings.bundle, threads=settings.threads, providers=settings.providers,
                                          trt_cache_dir=settings.trt_cache_dir)
        self.runtime.log_start()
        if not self.runtime.ready:
            ms = self.runtime.warmup()
            log.info("warm-up inference done in %.1f ms; provider %s", ms, self.runtime.provider)
        # the store trims the map (service.session), so the engine never does
        self.engine = Engine(self.runtime, 2**62, settings.max_stored_answers)
        keys = load_keys_file(settings.keys_file) if settings.keys_file else None
        self.auth = Auth(settings.api_keys, keys)
        self.store = store or make_store(settings, on_evict=lambda robot: self.metrics.evictions.inc(),
                                         on_lost=self.metrics.store_lost.inc, n_keys=len(self.auth.keys))
        if not self.auth.enabled and not settings.host_is_loopback():
            log.warning("serving on %s without API keys: anyone who reaches the port can use every robot "
                        "(set --api-key or --keys-file on an edge box)", settings.host)
        n = settings.max_concurrent_inference or default_concurrency(settings.threads)
        # shared fairly by API key, then robot: one client's queue of large frames never delays another's small one
        self._inference = FairSlots(n)
        self._decoding = FairSlots(settings.max_concurrent_decode or max(1, os.cpu_count() or 1))
        self.metrics.watch_sessions(self.store.count)
        self.metrics.ready.set(1)
        log.info("store %s (ttl %.0f s, max %d sessions); auth %s; %d inference calls at once",
                 self.store.name, settings.ttl_s, settings.max_sessions, "on" if self.auth.enabled else "off", n)

    # ---- node requests -----------------------------------------------------------------------------
    def _decode(self, data: bytes, who: tuple[str, str] = (ANONYMOUS, ""), clock: Stopwatch | None = None):
        """Decode and resize/crop to the network's input, at most ``max_concurrent_decode`` at once,
        before the robot's lock and the inference slot are taken (the engine's own crop of a
        crop-sized image is a copy)."""
        clock = clock or Stopwatch()
        rt = self.runtime
        with self._decoding.slot(who) as waited:
            clock.add("queued", waited)
            t0 = time.perf_counter()
            img = decode(data, self.settings.max_width, self.settings.max_height, draft_to=(rt.spec.width, rt.spec.height))
            crop = Image.fromarray(rt.crop(img), "RGB")
            if rt.kind == "gated":  # the gate reads the frame at its own size, resized from the original as in training
                crop.info["gate_crop"] = rt.gate_crop(img)
            clock.add("decode", time.perf_counter() - t0)
        return crop, clock

    @staticmethod
    def _fingerprint(data: bytes, pose: Pose | None, new_path: bool) -> str:
        """What a retry must repeat to be answered from the stored answer: the image bytes, and the
        pose and new_path when given (a changed pose or new_path is another request: node_exists)."""
        if pose is None and not new_path:
            return sha256(data)
        extra = json.dumps({"pose": None if pose is None else pose.model_dump(), "new_path": bool(new_path)},
                           sort_keys=True).encode()
        return sha256(data + b"\0" + extra)

    def _load(self, txn, robot_id: str, new_path: bool = False, create: bool = False, session_id: str | None = None,
              owner: str = ANONYMOUS) -> tuple[SessionState, bool]:
        """(the robot's session, whether it is new). A request that names the session it continues
        (``session_id``) gets ``session_lost`` when the store no longer has that session (memory
        store restarted, Redis restarted without persistence): never a silent restart. A session
        whose keys fell out of step (Redis evicted some) is ``session_lost`` with the cause; with
        ``new_path`` what is left of it is dropped and a new session starts."""
        if txn.damage is not None:
            if not new_path:
                raise ApiError("session_lost", _damaged(robot_id, txn.damage) + ". Send the next node with new_path=true "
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

    def _save(self, txn, state, sid: str, owner: str, clock: Stopwatch) -> None:
        ts = time.perf_counter()
        cut = len(state.nodes) - self.settings.max_map_nodes
        if cut > 0:
            state.dropped += cut
        blob, records, ids = session.pack(state)
        txn.save(blob, records, ids, session_id=sid, owner=owner)
        # the answer (stored with the state, repeated to a retry) was fixed before this write: its
        # `store` stage is the session's read; the metrics' store stage has the write too
        clock.written_ms = (time.perf_counter() - ts) * 1000

    def _done(self, answer: dict, replayed: bool, events: list[str], clock: Stopwatch | None = None) -> tuple[dict, bool]:
        if replayed:
            self.metrics.replays.inc()
            return answer, True
        for e in events:
            if e == "classifier_run":
                self.metrics.classifier_runs.inc()
            else:
                self.metrics.decisions.labels(e).inc()
        self.metrics.observe_stages({**answer["timings_ms"], "store": answer["timings_ms"]["store"] + clock.written_ms})
        return answer, False

    @staticmethod
    def _stamp(answer: dict, sid: str | None, created: bool) -> dict:
        """The session fields of an answer, set in place: the engine keeps this same dict as the
        stored answer, so a replay repeats them."""
        answer.setdefault("session_id", sid)
        answer.setdefault("new_session", created)
        return answer

    def node(self, robot_id: str, data: bytes, node_id: str | None = None, pose: Pose | None = None,
             new_path: bool = False, abandon_pending: bool = False, session_id: str | None = None,
             owner: str = ANONYMOUS, prices: tuple[float | None, float | None] = (None, None)) -> tuple[dict, bool]:
        """A new node's initial image: (answer, replayed)."""
        clock = Stopwatch()
        img, _ = self._decode(data, (owner, robot_id), clock)
        sha = self._fingerprint(data, pose, new_path)
        ts = time.perf_counter()
        with self.store.transaction(robot_id) as txn:
            state, created = self._load(txn, robot_id, new_path=new_path, create=True, session_id=session_id, owner=owner)
            clock.add("store", time.perf_counter() - ts)
            sid = secrets.token_hex(8) if created or not txn.session_id else txn.session_id
            if node_id is not None:  # a retry of an initial image whose view is done: the node's final answer
                stored = state.answers.get(node_id, {})
                if stored.get("initial", {}).get("sha") == sha and "view" in stored:
                    return self._done(self._stamp(dict(stored["view"]["response"]), sid, False), True, [])
            if any(v is not None for v in prices) and self.runtime.kind == "gated":  # the robot's sticky setting
                run, turn = state.price or self.runtime.default_price
                state.price = (prices[0] if prices[0] is not None else run, prices[1] if prices[1] is not None else turn)
            req = NodeRequest(image=img, sha=sha, node_id=node_id, pose=pose, new_path=new_path,
                              abandon_pending=abandon_pending, now=time.time(), clock=clock)
            with self._inference.slot((owner, robot_id)) as waited:
                clock.add("queued", waited)
                answer, replayed, events = self.engine.start(state, req)
            if replayed:
                answer = dict(answer)
            self._stamp(answer, sid, created)
            if not replayed:
                self._save(txn, state, sid, owner, clock)
        log.info("robot %s node %s: %s%s", robot_id, answer["node_id"], answer["decision"], " (replay)" if replayed else "")
        return self._done(answer, replayed, events, clock)

    @staticmethod
    def _check_view_target(txn, state, node_id: str, sha: str) -> None:
        """The engine's refusals of a view for a node that awaits none, answered from the node-id
        index: the engine itself would read the whole stored map to tell them apart."""
        p = state.pending
        if p is not None and p.node_id == node_id:
            return
        if state.answers.get(node_id, {}).get("view", {}).get("sha") == sha:
            return  # a retry: the engine answers it from the stored answer
        if txn.legacy:
            return
        if txn.has_node(node_id):
            raise ApiError("node_already_labelled", f"node {node_id} is already labelled; it awaits no view")
        detail = f"robot {state.robot_id} has no node {node_id}"
        if p is not None:
            detail += f" awaiting a view (node {p.node_id} does)"
        raise ApiError("unknown_node", detail)

    def view(self, robot_id: str, node_id: str, data: bytes, session_id: str | None = None,
             owner: str = ANONYMOUS) -> tuple[dict, bool]:
        """The post-rotation view of the robot's pending node: (answer, replayed)."""
        clock = Stopwatch()
        img, _ = self._decode(data, (owner, robot_id), clock)
        sha = sha256(data)
        ts = time.perf_counter()
        with self.store.transaction(robot_id) as txn:
            state, _ = self._load(txn, robot_id, session_id=session_id)
            clock.add("store", time.perf_counter() - ts)
            sid = txn.session_id or secrets.token_hex(8)
            self._check_view_target(txn, state, node_id, sha)
            with self._inference.slot((owner, robot_id)) as waited:
                clock.add("queued", waited)
                req = ViewRequest(node_id=node_id, image=img, sha=sha, now=time.time(), clock=clock)
                answer, replayed, events = self.engine.view(state, req)
            if replayed:
                answer = dict(answer)
            self._stamp(answer, sid, False)
            if not replayed:
                self._save(txn, state, sid, txn.owner or ANONYMOUS, clock)
        log.info("robot %s node %s: view labelled %s%s", robot_id, node_id, answer.get("label"), " (replay)" if replayed else "")
        return self._done(answer, replayed, events, clock)

    # ---- reading and ending sessions ---------------------------------------------------------------
    def map(self, robot_id: str) -> dict:
        snap = self.store.snapshot(robot_id)
        if snap.damage is not None:  # never a partial map served as complete
            raise ApiError("session_lost", _damaged(robot_id, snap.damage))
        if snap.blob is None:
            if snap.expired:
                raise ApiError("session_expired", f"the session of robot {robot_id} expired after {self.settings.ttl_s:.0f} s idle")
            raise ApiError("unknown_robot", f"no session for robot {robot_id}")
        return dict(self.engine.map_of(session.full_state(snap.blob, snap.records, snap.legacy)), session_id=snap.session_id)

    def delete(self, robot_id: str) -> dict:
        with self.store.transaction(robot_id) as txn:
            if txn.blob is None and not txn.expired:
                raise ApiError("unknown_robot", f"no session for robot {robot_id}")
            nodes = len(session.load(txn).nodes) if txn.blob is not None else 0
            existed = txn.delete()
        log.info("session of robot %s deleted (%d nodes)", robot_id, nodes)
        return {"robot_id": robot_id, "deleted": existed, "nodes": nodes}

    def readiness(self) -> dict:
        rt = self.runtime
        store_problem = self.store.problem()
        store_ok = store_problem is None
        ready = rt.ready and store_ok
        import onnxruntime as ort
        return {
            "ready": ready, "bundle": rt.describe(), "providers": rt.active_providers, "provider": rt.provider,
            "available_providers": ort.get_available_providers(), "warmup_ms": rt.warmup_ms,
            "store": self.store.name, "store_ok": store_ok,
            "detail": None if ready else (store_problem or "warming up"),
        }

    def close(self) -> None:
        self.store.close()
