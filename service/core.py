"""What the routes call: decode + validate the input first (a bad input never reaches the
session), then the robot's store transaction around the engine step. Blocking; the routes run
it in the thread pool."""

from __future__ import annotations

import logging
import math
import threading
import time

from service.auth import Auth, load_keys_file
from service.engine import Engine, SessionState, sha256
from service.images import decode
from service.metrics import Metrics
from service.runtime import Runtime, default_concurrency
from service.schemas import ID_RE, ApiError
from service.settings import Settings
from service.store import BaseStore, make_store

log = logging.getLogger("scenepolicy.service")


def check_id(value: str | None, what: str) -> str:
    if value is None or value == "":
        raise ApiError(f"invalid_{what}", f"{what} is required (1-64 characters of [A-Za-z0-9._-])")
    if not isinstance(value, str) or not ID_RE.match(value):
        raise ApiError(f"invalid_{what}", f"{what} {str(value)[:80]!r} must be 1-64 characters of [A-Za-z0-9._-]")
    return value


def parse_pose(value: str | None) -> dict | None:
    if value is None or value == "":
        return None
    parts = [p.strip() for p in str(value).split(",")]
    try:
        nums = [float(p) for p in parts]
    except ValueError:
        nums = []
    if len(nums) != 3 or not all(math.isfinite(v) for v in nums):
        raise ApiError("invalid_pose", f"pose {str(value)[:80]!r} must be 'x,y,yaw' (three finite numbers, yaw in degrees)")
    return {"x": nums[0], "y": nums[1], "yaw": nums[2]}


def parse_flag(value: str | None, name: str) -> bool:
    if value is None or value == "":
        return False
    v = str(value).strip().lower()
    if v in ("1", "true", "yes", "on"):
        return True
    if v in ("0", "false", "no", "off"):
        return False
    raise ApiError("invalid_parameter", f"{name} must be true or false, got {str(value)[:40]!r}")


class ServiceCore:
    def __init__(self, settings: Settings, runtime: Runtime | None = None, store: BaseStore | None = None):
        self.settings = settings
        self.metrics = Metrics()
        self.runtime = runtime or Runtime(settings.bundle, threads=settings.threads, providers=settings.providers,
                                          trt_cache_dir=settings.trt_cache_dir)
        self.runtime.log_start()
        if not self.runtime.ready:
            ms = self.runtime.warmup()
            log.info("warm-up inference done in %.1f ms; provider %s", ms, self.runtime.provider)
        self.engine = Engine(self.runtime, settings.max_map_nodes, settings.max_stored_answers)
        self.store = store or make_store(settings, on_evict=lambda robot: self.metrics.evictions.inc())
        keys = load_keys_file(settings.keys_file) if settings.keys_file else None
        self.auth = Auth(settings.api_keys, keys)
        if not self.auth.enabled and not settings.host_is_loopback():
            log.warning("serving on %s without API keys: anyone who reaches the port can use every robot "
                        "(set --api-key or --keys-file on an edge box)", settings.host)
        n = settings.max_concurrent_inference or default_concurrency(settings.threads)
        self._inference = threading.BoundedSemaphore(n)
        self.metrics.watch_sessions(self.store.count)
        self.metrics.ready.set(1)
        log.info("store %s (ttl %.0f s, max %d sessions); auth %s; %d inference calls at once",
                 self.store.name, settings.ttl_s, settings.max_sessions, "on" if self.auth.enabled else "off", n)

    # ---- node requests -----------------------------------------------------------------------------
    def _decode(self, data: bytes):
        t0 = time.perf_counter()
        img = decode(data, self.settings.max_width, self.settings.max_height)
        return img, (time.perf_counter() - t0) * 1000

    def _load(self, txn, robot_id: str, new_path: bool = False, create: bool = False) -> SessionState | None:
        if txn.blob is not None:
            return SessionState.from_bytes(txn.blob)
        if txn.expired and not new_path:
            raise ApiError("session_expired", f"the session of robot {robot_id} expired after {self.settings.ttl_s:.0f} s idle; "
                           "send the next node with new_path=true to start a new session, or DELETE the robot")
        if not create:
            raise ApiError("unknown_robot", f"no session for robot {robot_id}")
        self.store.check_capacity(robot_id)
        now = time.time()
        return SessionState(robot_id=robot_id, created_at=now, updated_at=now)

    def _done(self, answer: dict, replayed: bool, events: list[str], t0: float) -> tuple[dict, bool]:
        if replayed:
            self.metrics.replays.inc()
            return answer, True
        for e in events:
            if e == "classifier_run":
                self.metrics.classifier_runs.inc()
            else:
                self.metrics.decisions.labels(e).inc()
        self.metrics.observe_stages(answer["timings_ms"])
        return answer, False

    def node(self, robot_id: str, data: bytes, node_id: str | None = None, pose: dict | None = None,
             new_path: bool = False, abandon_pending: bool = False,
             prices: tuple[float | None, float | None] = (None, None)) -> tuple[dict, bool]:
        t0 = time.perf_counter()
        img, t_dec = self._decode(data)
        sha = sha256(data)
        with self.store.transaction(robot_id) as txn:
            state = self._load(txn, robot_id, new_path=new_path, create=True)
            if any(v is not None for v in prices) and self.runtime.kind == "gated":  # the robot's sticky setting
                run, turn = state.price or self.runtime.default_price
                state.price = [prices[0] if prices[0] is not None else run, prices[1] if prices[1] is not None else turn]
            with self._inference:
                answer, replayed, events = self.engine.start(state, img, sha, node_id, pose, new_path, abandon_pending,
                                                             time.time(), t_dec, t0)
            if not replayed:
                ts = time.perf_counter()
                txn.save(state.to_bytes())
                self.metrics.stage_seconds.labels("store").observe(time.perf_counter() - ts)
        return self._done(answer, replayed, events, t0)

    def view(self, robot_id: str, node_id: str, data: bytes) -> tuple[dict, bool]:
        t0 = time.perf_counter()
        img, t_dec = self._decode(data)
        sha = sha256(data)
        with self.store.transaction(robot_id) as txn:
            state = self._load(txn, robot_id)
            with self._inference:
                answer, replayed, events = self.engine.view(state, node_id, img, sha, time.time(), t_dec, t0)
            if not replayed:
                txn.save(state.to_bytes())
        return self._done(answer, replayed, events, t0)

    # ---- reading and ending sessions ---------------------------------------------------------------
    def map(self, robot_id: str) -> dict:
        blob, expired = self.store.peek(robot_id)
        if blob is None:
            if expired:
                raise ApiError("session_expired", f"the session of robot {robot_id} expired after {self.settings.ttl_s:.0f} s idle")
            raise ApiError("unknown_robot", f"no session for robot {robot_id}")
        return self.engine.map_of(SessionState.from_bytes(blob))

    def delete(self, robot_id: str) -> dict:
        with self.store.transaction(robot_id) as txn:
            if txn.blob is None and not txn.expired:
                raise ApiError("unknown_robot", f"no session for robot {robot_id}")
            nodes = len(SessionState.from_bytes(txn.blob).nodes) if txn.blob is not None else 0
            existed = txn.delete()
        log.info("session of robot %s deleted (%d nodes)", robot_id, nodes)
        return {"robot_id": robot_id, "deleted": existed, "nodes": nodes}

    def readiness(self) -> dict:
        rt = self.runtime
        store_ok = self.store.ping()
        ready = rt.ready and store_ok
        import onnxruntime as ort
        return {
            "ready": ready, "bundle": rt.describe(), "providers": rt.active_providers, "provider": rt.provider,
            "available_providers": ort.get_available_providers(), "warmup_ms": rt.warmup_ms,
            "store": self.store.name, "store_ok": store_ok,
            "detail": None if ready else ("session store unreachable" if not store_ok else "warming up"),
        }

    def close(self) -> None:
        self.store.close()
