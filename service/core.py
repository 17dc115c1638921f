"""``ServiceCore``, what the routes call: the bundle's runtime, the session store, the API keys and
the metrics, built once per process; the two frame requests go to ``service.node_step`` (where a
frame goes, top to bottom); the map, the end of a session and the readiness are answered here."""

from __future__ import annotations

import logging

from scenepolicy.service.auth import Auth, load_keys_file
from scenepolicy.service.memory import bound_large_allocations
from scenepolicy.service.metrics import Metrics
from scenepolicy.service.node_step import NodeStep, damaged
from scenepolicy.service.runtime import Runtime
from scenepolicy.service.schemas import ApiError, Pose
from scenepolicy.service.settings import Settings
from scenepolicy.service import session
from scenepolicy.service.state import SessionState
from scenepolicy.service.store import ANONYMOUS, BaseStore, make_store
from scenepolicy.service.store.base import Txn

log = logging.getLogger("scenepolicy.service")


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
        keys = load_keys_file(settings.keys_file) if settings.keys_file else None
        self.auth = Auth(settings.api_keys, keys)
        self.store = store or make_store(settings, on_evict=lambda robot: self.metrics.evictions.inc(),
                                         on_lost=self.metrics.store_lost.inc, n_keys=len(self.auth.keys))
        if not self.auth.enabled and not settings.host_is_loopback():
            log.warning("serving on %s without API keys: anyone who reaches the port can use every robot "
                        "(set --api-key or --keys-file on an edge box)", settings.host)
        self.steps = NodeStep(self.runtime, self.store, settings, self.metrics)
        n = self.steps.inference_slots
        self.metrics.watch_sessions(self.store.count)
        self.metrics.watch_slots({"decode": self.steps.decoding, "inference": self.steps.inference})
        self.metrics.ready.set(1)
        log.info("store %s (ttl %.0f s, max %d sessions); auth %s; %d inference calls at once; %d decodes at once",
                 self.store.name, settings.ttl_s, settings.max_sessions, "on" if self.auth.enabled else "off", n,
                 self.steps.decoding.n)

    # ---- the two frame requests (``service.node_step``) --------------------------------------------
    def node(self, robot_id: str, data: bytes, node_id: str | None = None, pose: Pose | None = None,
             new_path: bool = False, abandon_pending: bool = False, session_id: str | None = None,
             owner: str = ANONYMOUS, prices: tuple[float | None, float | None] = (None, None),
             unknown_below: float | None = None) -> tuple[dict, bool]:
        """A new node's initial image: (answer, replayed)."""
        return self.steps.node(robot_id, data, node_id, pose, new_path, abandon_pending, session_id, owner, prices,
                               unknown_below)

    def view(self, robot_id: str, node_id: str, data: bytes, session_id: str | None = None,
             owner: str = ANONYMOUS) -> tuple[dict, bool]:
        """The post-rotation view of the robot's pending node: (answer, replayed). A view that its
        robot's session would refuse is refused before its image is decoded."""
        self.check_view_target(robot_id, node_id, session_id)
        return self.steps.view(robot_id, node_id, data, session_id, owner)

    def check_view_target(self, robot_id: str, node_id: str, session_id: str | None = None) -> None:
        """Refuses, from the robot's state record read without its lock, a view for a robot with no
        session or for a node that awaits no view and has no stored view answer (a retry). What this
        lets through is decided again under the lock (``NodeStep._load``), so a race only costs a decode."""
        snap = self.store.state_snapshot(robot_id)
        if snap.damage is not None or snap.legacy:
            return
        if snap.blob is None:
            if snap.expired:
                raise ApiError("session_expired", f"the session of robot {robot_id} expired after {self.settings.ttl_s:.0f} s "
                               "idle; send the next node with new_path=true to start a new session, or DELETE the robot")
            if session_id:
                return  # session_lost, with its cause, under the lock
            raise ApiError("unknown_robot", f"no session for robot {robot_id}")
        if session_id and snap.session_id and session_id != snap.session_id:
            return
        state = SessionState.from_bytes(snap.blob)
        p = state.pending
        if (p is not None and p.node_id == node_id) or state.answers.get(node_id, {}).get("view") is not None:
            return
        if node_id in state.answers:
            raise ApiError("node_already_labelled", f"node {node_id} is already labelled; it awaits no view")
        txn = Txn(self.store, robot_id)
        if txn.has_node(node_id):
            raise ApiError("node_already_labelled", f"node {node_id} is already labelled; it awaits no view")
        detail = f"robot {robot_id} has no node {node_id}"
        if p is not None:
            detail += f" awaiting a view (node {p.node_id} does)"
        raise ApiError("unknown_node", detail)

    # ---- reading and ending sessions ---------------------------------------------------------------
    def map(self, robot_id: str) -> dict:
        snap = self.store.snapshot(robot_id)
        if snap.damage is not None:  # never a partial map served as complete
            raise ApiError("session_lost", damaged(robot_id, snap.damage))
        if snap.blob is None:
            if snap.expired:
                raise ApiError("session_expired", f"the session of robot {robot_id} expired after {self.settings.ttl_s:.0f} s idle")
            raise ApiError("unknown_robot", f"no session for robot {robot_id}")
        return dict(self.map_of(session.full_state(snap.blob, snap.records, snap.legacy)), session_id=snap.session_id)

    def map_of(self, state: SessionState) -> dict:
        """A session's map as ``GET /v1/robots/{id}/map`` answers it."""
        p = state.pending
        return {
            "robot_id": state.robot_id, "labels": list(self.runtime.labels), "nodes": [n.dump() for n in state.nodes],
            "edges": [e.dump() for e in state.edges],
            "pending": None if p is None else {"node_id": p.node_id, "angle_deg": p.angle_deg, "action": p.action, "since": p.seen_at},
            "dropped_nodes": state.dropped, "created_at": state.created_at, "updated_at": state.updated_at,
            "bundle": self.runtime.describe(),
        }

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
