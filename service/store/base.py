"""What every session store shares: the transaction a request holds on its robot (``Txn``), a read
without the lock (``Snapshot``), and ``BaseStore``'s caps on waiting requests and its errors.

A robot's requests are serialised by a per-robot lock (different robots run in parallel). The number
of live sessions is capped globally (``max_sessions``) and per API key (``max_sessions_per_key``):
``session_limit`` -> 503 + Retry-After. Expired sessions are remembered for ``tombstone_s`` so that a
robot whose session expired gets ``session_expired`` instead of a silent restart; every eviction is
logged.

Locks: a request waits at most ``lock_timeout_s`` (shorter than a client's timeout) for its robot's
lock, and at most ``max_lock_waiters`` requests of a process (``max_lock_waiters_per_robot`` per
robot) wait at once: the others get ``robot_busy`` at once, so waiting requests never take every
worker thread. ``robot_busy`` carries ``Retry-After`` from the lock's remaining lease.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import math
import threading
from dataclasses import dataclass, field
from typing import Iterator

from scenepolicy.service.schemas import ApiError

log = logging.getLogger("scenepolicy.service")

ANONYMOUS = "-"  # owner of sessions created without API keys


def owner_of_key(key: str | None) -> str:
    """A short stable id of an API key (never the key itself) for per-key session counts."""
    if not key:
        return ANONYMOUS
    return hashlib.sha256(key.encode()).hexdigest()[:16]


class Txn:
    """A robot's session while its lock is held."""

    def __init__(self, store: "BaseStore", robot_id: str, token: str = ""):
        self.store, self.robot_id, self.token = store, robot_id, token
        self.blob: bytes | None = None
        self.expired = False
        self.session_id: str | None = None
        self.owner: str | None = None
        self.map_len = 0
        self.legacy = False  # Redis: a state of the older layout (whole map inside the state)
        self.damage: str | None = None  # Redis: how the session's keys fell out of step (evicted keys), if they did
        self.ended_session: str | None = None  # the session id a DELETE ended, while its tombstone lasts
        self.released = False  # Redis: the save released the lock (one round trip fewer)
        self.listed_until = 0  # Redis Cluster: the expiry (ms) under which the session is listed for the caps

    def save(self, blob: bytes, records: list[bytes] = (), ids: list[str] = (), session_id: str | None = None,
             owner: str | None = None) -> None:
        self.store._save(self, blob, list(records), list(ids), session_id or self.session_id or "",
                         self.owner or owner or ANONYMOUS)
        self.blob, self.expired, self.legacy = blob, False, False
        self.session_id = session_id or self.session_id
        self.owner = self.owner or owner or ANONYMOUS
        self.map_len = min(self.map_len + len(records), self.store.max_map_nodes)

    def delete(self) -> bool:
        return self.store._delete(self)

    def discard(self) -> None:
        """Drops what is left of a damaged session, so that a new one starts in its place."""
        self.store._delete(self, ended=False)
        self.blob, self.expired, self.session_id, self.owner, self.map_len = None, False, None, None, 0
        self.legacy, self.damage = False, None

    def has_node(self, node_id: str) -> bool:
        return self.store._has_node(self, node_id)

    def map_records(self) -> list[bytes]:
        return self.store._records(self.robot_id)


@dataclass
class Snapshot:
    """A robot's session read without its lock (map reads)."""

    blob: bytes | None
    expired: bool
    session_id: str | None = None
    records: list[bytes] = field(default_factory=list)
    legacy: bool = False
    damage: str | None = None  # the session's keys are out of step: never served as a complete map


class BaseStore:
    name = "base"

    def __init__(self, ttl_s: float, max_sessions: int, tombstone_s: float, lock_timeout_s: float, retry_after_s: int,
                 on_evict=None, max_sessions_per_key: int = 0, max_map_nodes: int = 5000, max_lock_waiters: int = 24,
                 max_lock_waiters_per_robot: int = 8, on_lost=None):
        self.ttl_s, self.max_sessions, self.tombstone_s = ttl_s, max_sessions, tombstone_s
        self.max_sessions_per_key = max_sessions_per_key or max_sessions
        self.max_map_nodes = max_map_nodes
        self.lock_timeout_s, self.retry_after_s = lock_timeout_s, retry_after_s
        self.on_evict = on_evict or (lambda robot_id: None)
        self.on_lost = on_lost or (lambda: None)
        self.max_lock_waiters, self.max_lock_waiters_per_robot = max_lock_waiters, max_lock_waiters_per_robot
        self._waiters_guard = threading.Lock()
        self._waiting: dict[str, int] = {}
        self._waiting_total = 0

    def _full(self, per_key: bool = False) -> ApiError:
        if per_key:
            return ApiError("session_limit", f"this API key holds its {self.max_sessions_per_key} live sessions; "
                            "end one (DELETE) or retry later", headers={"Retry-After": str(self.retry_after_s)})
        return ApiError("session_limit", f"{self.max_sessions} live sessions; retry later",
                        headers={"Retry-After": str(self.retry_after_s)})

    def _busy(self, robot_id: str, retry_after_s: float = 1.0, why: str = "is busy with another request") -> ApiError:
        return ApiError("robot_busy", f"robot {robot_id} {why}; retry",
                        headers={"Retry-After": str(max(1, math.ceil(retry_after_s)))})

    def _evicted(self, robot_ids) -> None:
        for r in robot_ids:
            log.info("session of robot %s evicted: idle longer than %.0f s", r, self.ttl_s)
            self.on_evict(r)

    @contextlib.contextmanager
    def _waiter(self, robot_id: str) -> Iterator[None]:
        """Counts a request that waits for a busy robot's lock; refuses past the caps."""
        with self._waiters_guard:
            n = self._waiting.get(robot_id, 0)
            if n >= self.max_lock_waiters_per_robot or self._waiting_total >= self.max_lock_waiters:
                full = True
            else:
                full = False
                self._waiting[robot_id] = n + 1
                self._waiting_total += 1
        if full:
            raise self._busy(robot_id, self._lock_remaining_s(robot_id), "is busy and other requests already wait for it")
        try:
            yield
        finally:
            with self._waiters_guard:
                self._waiting_total -= 1
                if self._waiting[robot_id] <= 1:
                    del self._waiting[robot_id]
                else:
                    self._waiting[robot_id] -= 1

    def _lock_remaining_s(self, robot_id: str) -> float:
        return 1.0

    def robot_ids(self) -> list[str]:
        """The robots with a live session, sorted (the fleet listing, ``service.routes.fleet``)."""
        raise NotImplementedError

    def state_snapshot(self, robot_id: str) -> Snapshot:
        """The robot's state record read without its lock and without the map (``records`` empty):
        what a request checks before it decodes its image."""
        s = self.snapshot(robot_id)
        s.records = []
        return s

    def problem(self) -> str | None:
        """Why the store cannot take sessions now (/readyz's detail); None when it can."""
        raise NotImplementedError

    def close(self) -> None:
        pass
