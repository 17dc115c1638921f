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
        self.metrics.ready.set(1)
        log.info("store %s (ttl %.0f s, max %d sessions); auth %s; %d inference calls at once",
                 self.store.name, settings.ttl_s, settings.max_sessions, "on" if self.auth.enabled else "off", n)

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
        """The post-rotation view of the robot's pending node: (answer, replayed)."""
        return self.steps.view(robot_id, node_id, data, session_id, owner)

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
