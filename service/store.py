"""Per-robot session stores: in-memory (one process) and Redis (any number of workers/replicas).

Both keep per robot a state record (bounded: it never holds the map), the map as appended node
records (``service.session``), the session's id and the API key that created it, with an idle
TTL. A robot's requests are serialised by a per-robot lock (different robots run in parallel).
The number of live sessions is capped globally (``max_sessions``) and per API key
(``max_sessions_per_key``): ``session_limit`` -> 503 + Retry-After. Expired sessions are
remembered for ``tombstone_s`` so that a robot whose session expired gets ``session_expired``
instead of a silent restart; every eviction is logged.

Locks: a request waits at most ``lock_timeout_s`` (shorter than a client's timeout) for its
robot's lock, and at most ``max_lock_waiters`` requests of a process (``max_lock_waiters_per_robot``
per robot) wait at once: the others get ``robot_busy`` at once, so waiting requests never take
every worker thread. ``robot_busy`` carries ``Retry-After`` from the lock's remaining lease.

Redis layout (prefix ``scenepolicy:`` by default): ``st:<robot>`` hash (``state``, ``sid``,
``owner``, ``len``, ``seq``; PX ttl), ``m:<robot>`` list of node records and ``ids:<robot>`` sorted
set node id -> sequence (same ttl), ``seen:<robot>`` tombstone (PX ttl + tombstone), ``live`` and
``own:<key>`` sorted sets robot -> expiry (ms, Redis clock), ``lock:<robot>`` lock token with a
short lease (``lock_lease_s``, 3 s) that the holder renews every third of it from a background
thread: a crashed holder blocks its robot for at most the lease, a live one keeps it as long as it
works. ``epoch``: a random value set when the store is first used; when it disappears Redis lost
its data (a restart without persistence): logged, counted, and each robot that continues its
session gets ``session_lost`` (the client sends its session id). A save is one Lua script that
checks the caller still holds the lock, drops expired members of ``live``, enforces both caps for
a new session, appends the new node records (only those not in the map yet: the client library
re-sends a script whose reply was lost, and its first run may have completed), trims the map to ``max_map_nodes``, and writes the
state, TTLs, tombstone and live sets: one atomic step whose size does not grow with the map.
Sockets time out after ``redis_socket_timeout_s`` with ``redis_retries`` quick retries, so a
Redis outage answers 503 ``store_unavailable`` in about a second. The scripts touch several keys:
use a single Redis (or Sentinel), not Redis Cluster.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import math
import secrets
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Iterator

from scenepolicy.errors import UserError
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

    def problem(self) -> str | None:
        """Why the store cannot take sessions now (/readyz's detail); None when it can."""
        raise NotImplementedError

    def close(self) -> None:
        pass


@dataclass
class _Entry:
    expires: float
    blob: bytes
    session_id: str
    owner: str
    records: list = field(default_factory=list)
    ids: dict = field(default_factory=dict)  # node id -> how many records carry it (ids are unique in a map)


class MemoryStore(BaseStore):
    name = "memory"

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._guard = threading.Lock()
        self._data: OrderedDict[str, _Entry] = OrderedDict()  # by expiry
        self._owners: dict[str, int] = {}
        self._tombs: dict[str, float] = {}
        self._ended: dict[str, tuple[str, float]] = {}  # robot -> (session id a DELETE ended, until)
        self._locks: dict[str, list] = {}

    def _forget(self, robot: str) -> _Entry | None:  # under _guard
        e = self._data.pop(robot, None)
        if e is not None:
            self._owners[e.owner] -= 1
            if self._owners[e.owner] <= 0:
                del self._owners[e.owner]
        return e

    def _purge(self, now: float) -> None:  # under _guard
        gone = []
        while self._data:
            robot, e = next(iter(self._data.items()))
            if e.expires > now:
                break
            self._forget(robot)
            self._tombs[robot] = e.expires + self.tombstone_s
            gone.append(robot)
        if len(self._tombs) > 4 * self.max_sessions + 1000:
            self._tombs = {r: t for r, t in self._tombs.items() if t > now}
        if len(self._ended) > 4 * self.max_sessions + 1000:
            self._ended = {r: e for r, e in self._ended.items() if e[1] > now}
        self._evicted(gone)

    def _fill(self, txn: Txn) -> None:
        now = time.monotonic()
        with self._guard:
            self._purge(now)
            e = self._data.get(txn.robot_id)
            if e is not None:
                txn.blob, txn.session_id, txn.owner, txn.map_len = e.blob, e.session_id, e.owner, len(e.records)
                return
            t = self._tombs.get(txn.robot_id)
            txn.expired = t is not None and t > now
            ended = self._ended.get(txn.robot_id)
            if ended is not None and ended[1] > now:
                txn.ended_session = ended[0]

    @contextlib.contextmanager
    def transaction(self, robot_id: str) -> Iterator[Txn]:
        with self._guard:
            entry = self._locks.setdefault(robot_id, [threading.Lock(), 0])
            entry[1] += 1
        try:
            if not entry[0].acquire(blocking=False):
                with self._waiter(robot_id):
                    if not entry[0].acquire(timeout=self.lock_timeout_s):
                        raise self._busy(robot_id)
            try:
                txn = Txn(self, robot_id)
                self._fill(txn)
                yield txn
            finally:
                entry[0].release()
        finally:
            with self._guard:
                entry[1] -= 1
                if entry[1] == 0:
                    self._locks.pop(robot_id, None)

    def _save(self, txn: Txn, blob: bytes, records: list[bytes], ids: list[str], session_id: str, owner: str) -> None:
        now = time.monotonic()
        with self._guard:
            self._purge(now)
            e = self._forget(txn.robot_id)
            if e is None:
                if len(self._data) >= self.max_sessions:
                    raise self._full()
                if self._owners.get(owner, 0) >= self.max_sessions_per_key:
                    raise self._full(per_key=True)
                e = _Entry(0.0, b"", session_id, owner)
            e.expires, e.blob, e.session_id = now + self.ttl_s, blob, session_id
            e.records.extend(records)
            for i in ids:
                e.ids[i] = e.ids.get(i, 0) + 1
            cut = len(e.records) - self.max_map_nodes
            if cut > 0:
                import json
                for rec in e.records[:cut]:
                    i = json.loads(rec)["node"]["node_id"]
                    e.ids[i] -= 1
                    if e.ids[i] <= 0:
                        del e.ids[i]
                del e.records[:cut]
            self._data[txn.robot_id] = e  # all share one TTL: appending keeps expiry order
            self._owners[e.owner] = self._owners.get(e.owner, 0) + 1
            self._tombs.pop(txn.robot_id, None)

    def _delete(self, txn: Txn, ended: bool = True) -> bool:
        with self._guard:
            self._tombs.pop(txn.robot_id, None)
            if ended and txn.session_id:
                self._ended[txn.robot_id] = (txn.session_id, time.monotonic() + self.ttl_s + self.tombstone_s)
            return self._forget(txn.robot_id) is not None

    def _has_node(self, txn: Txn, node_id: str) -> bool:
        with self._guard:
            e = self._data.get(txn.robot_id)
            return e is not None and node_id in e.ids

    def _records(self, robot_id: str) -> list[bytes]:
        with self._guard:
            e = self._data.get(robot_id)
            return list(e.records) if e is not None else []

    def snapshot(self, robot_id: str) -> Snapshot:
        now = time.monotonic()
        with self._guard:
            self._purge(now)
            e = self._data.get(robot_id)
            if e is not None:
                return Snapshot(e.blob, False, e.session_id, list(e.records))
            t = self._tombs.get(robot_id)
            return Snapshot(None, t is not None and t > now)

    def peek(self, robot_id: str) -> tuple[bytes | None, bool]:
        s = self.snapshot(robot_id)
        return (None if s.blob is None else s.blob + b"".join(s.records)), s.expired

    def check_capacity(self, robot_id: str, owner: str = ANONYMOUS) -> None:
        with self._guard:
            self._purge(time.monotonic())
            if robot_id in self._data:
                return
            if len(self._data) >= self.max_sessions:
                raise self._full()
            if self._owners.get(owner, 0) >= self.max_sessions_per_key:
                raise self._full(per_key=True)

    def count(self) -> int:
        with self._guard:
            self._purge(time.monotonic())
            return len(self._data)

    def problem(self) -> str | None:
        return None


_NOW = """
local t = redis.call('TIME')
local now = tonumber(t[1]) * 1000 + math.floor(tonumber(t[2]) / 1000)
"""

_SAVE = """
-- KEYS: state, seen, live, lock, map, ids, own, legacy
-- ARGV: token, blob, ttl_ms, seen_ms, max, robot, sid, owner, max_owner, keep, n, records..., ids...
if redis.call('GET', KEYS[4]) ~= ARGV[1] then return {-1} end
""" + _NOW + """
local evicted = redis.call('ZRANGEBYSCORE', KEYS[3], '-inf', now)
if #evicted > 0 then redis.call('ZREMRANGEBYSCORE', KEYS[3], '-inf', now) end
redis.call('ZREMRANGEBYSCORE', KEYS[7], '-inf', now)
if redis.call('EXISTS', KEYS[1]) == 0 and redis.call('ZSCORE', KEYS[3], ARGV[6]) == false then
  local full = 0
  if redis.call('ZCARD', KEYS[3]) >= tonumber(ARGV[5]) then full = -2
  elseif redis.call('ZCARD', KEYS[7]) >= tonumber(ARGV[9]) then full = -3 end
  if full ~= 0 then
    table.insert(evicted, 1, full)
    return evicted
  end
  redis.call('DEL', KEYS[5], KEYS[6])
end
local n = tonumber(ARGV[11])
local seq = tonumber(redis.call('HGET', KEYS[1], 'seq') or '0')
for i = 1, n do
  -- a node already in the map is not pushed again: the client library re-sends this script when
  -- its reply is lost (socket timeout, Redis restarting), and the first run may have completed
  if redis.call('ZSCORE', KEYS[6], ARGV[11 + n + i]) == false then
    redis.call('RPUSH', KEYS[5], ARGV[11 + i])
    seq = seq + 1
    redis.call('ZADD', KEYS[6], seq, ARGV[11 + n + i])
  end
end
local len = redis.call('LLEN', KEYS[5])
local keep = tonumber(ARGV[10])
if len > keep then
  redis.call('LTRIM', KEYS[5], len - keep, -1)
  redis.call('ZREMRANGEBYRANK', KEYS[6], 0, len - keep - 1)
  len = keep
end
redis.call('HSET', KEYS[1], 'state', ARGV[2], 'sid', ARGV[7], 'owner', ARGV[8], 'len', len, 'seq', seq)
redis.call('PEXPIRE', KEYS[1], ARGV[3])
if len > 0 then
  redis.call('PEXPIRE', KEYS[5], ARGV[3])
  redis.call('PEXPIRE', KEYS[6], ARGV[3])
end
redis.call('DEL', KEYS[8])
redis.call('SET', KEYS[2], '1', 'PX', ARGV[4])
redis.call('ZADD', KEYS[3], now + tonumber(ARGV[3]), ARGV[6])
redis.call('ZADD', KEYS[7], now + tonumber(ARGV[3]), ARGV[6])
table.insert(evicted, 1, 1)
return evicted
"""

_PRUNE = """
-- KEYS: live, own; ARGV: robot (or ''); returns {count, robot_is_live, owner_count, evicted...}
""" + _NOW + """
local evicted = redis.call('ZRANGEBYSCORE', KEYS[1], '-inf', now)
if #evicted > 0 then redis.call('ZREMRANGEBYSCORE', KEYS[1], '-inf', now) end
redis.call('ZREMRANGEBYSCORE', KEYS[2], '-inf', now)
local live = 0
if ARGV[1] ~= '' and redis.call('ZSCORE', KEYS[1], ARGV[1]) ~= false then live = 1 end
table.insert(evicted, 1, redis.call('ZCARD', KEYS[2]))
table.insert(evicted, 1, live)
table.insert(evicted, 1, redis.call('ZCARD', KEYS[1]))
return evicted
"""

_UNLOCK = "if redis.call('GET', KEYS[1]) == ARGV[1] then return redis.call('DEL', KEYS[1]) end return 0"
_RENEW = "if redis.call('GET', KEYS[1]) == ARGV[1] then return redis.call('PEXPIRE', KEYS[1], ARGV[2]) end return 0"

_DELETE = """
-- KEYS: state, seen, live, lock, map, ids, own, legacy; ARGV: token, robot, ended session id (or ''), its tombstone ms
if redis.call('GET', KEYS[4]) ~= ARGV[1] then return -1 end
redis.call('DEL', KEYS[2], KEYS[5], KEYS[6])
if ARGV[3] ~= '' then redis.call('SET', KEYS[2], 'ended:' .. ARGV[3], 'PX', ARGV[4]) end
redis.call('ZREM', KEYS[3], ARGV[2])
redis.call('ZREM', KEYS[7], ARGV[2])
return redis.call('DEL', KEYS[1], KEYS[8])
"""

# One read of a robot's keys, atomic and read-only (allowed when Redis is at maxmemory, unlike MULTI):
# the state hash, the tombstone, the map records (ARGV[1] == '1'), the older layout's state, the epoch,
# and the map's and the id index's lengths, which must equal the state's `len`.
_READ = """
-- KEYS: state, seen, map, legacy, epoch, ids; ARGV: with_records
local records = {}
if ARGV[1] == '1' then records = redis.call('LRANGE', KEYS[3], 0, -1) end
local legacy = redis.call('GET', KEYS[4])
local epoch = redis.call('GET', KEYS[5])
return {redis.call('HGETALL', KEYS[1]), redis.call('GET', KEYS[2]) or '', records, legacy and {legacy} or {},
        epoch and {epoch} or {}, redis.call('LLEN', KEYS[3]), redis.call('ZCARD', KEYS[6])}
"""


@dataclass
class _Read:
    """What ``_READ`` found for one robot."""

    state: dict
    seen: bytes
    records: list
    legacy: bytes | None
    epoch: bytes | None
    map_len: int
    index_len: int

    @classmethod
    def of(cls, reply) -> "_Read":
        h, seen, records, legacy, epoch, map_len, index_len = reply
        return cls(dict(zip(h[::2], h[1::2])), seen, records, legacy[0] if legacy else None, epoch[0] if epoch else None,
                   int(map_len), int(index_len))

    @property
    def ended_session(self) -> str | None:
        return self.seen[6:].decode() if self.seen.startswith(b"ended:") else None

    def damage(self) -> str | None:
        """How the session's keys disagree (a Redis that evicts keys, or keys deleted by hand); None if they agree."""
        if self.state:
            if b"len" not in self.state:
                return None
            want = int(self.state[b"len"])
            parts = []
            if self.map_len != want:
                parts.append(f"its map has {self.map_len} of its {want} nodes")
            if self.index_len != want:
                parts.append(f"its node-id index has {self.index_len} of {want} ids")
            return "; ".join(parts) or None
        if self.map_len or self.index_len:
            return f"its state is gone while {self.map_len} of its map records remain"
        return None


class _Renewer:
    """Renews the leases of the locks this process holds, every third of the lease."""

    def __init__(self, store: "RedisStore"):
        self.store = store
        self.held: dict[str, tuple[str, threading.Event]] = {}  # token -> (lock key, lost flag)
        self.guard = threading.Lock()
        self.wake = threading.Event()
        self.thread: threading.Thread | None = None
        self.stopped = False

    def add(self, key: str, token: str) -> threading.Event:
        lost = threading.Event()
        with self.guard:
            self.held[token] = (key, lost)
            if self.thread is None or not self.thread.is_alive():
                self.thread = threading.Thread(target=self._run, name="scenepolicy-lock-renewer", daemon=True)
                self.thread.start()
        return lost

    def remove(self, token: str) -> None:
        with self.guard:
            self.held.pop(token, None)

    def _run(self) -> None:
        period = max(0.05, self.store.lease_ms / 3000)
        while not self.stopped:
            self.wake.wait(period)
            with self.guard:
                items = list(self.held.items())
            for token, (key, lost) in items:
                try:
                    if not int(self.store._renew_script(keys=[key], args=[token, self.store.lease_ms])):
                        lost.set()
                except Exception as e:  # Redis unreachable or full: the lease runs out, the save then fails
                    log.warning("could not renew the lock %s: %s", key, e)


class RedisStore(BaseStore):
    name = "redis"

    def __init__(self, url: str, *args, prefix: str = "scenepolicy:", socket_timeout_s: float = 0.5, retries: int = 1,
                 lock_lease_s: float = 3.0, allow_evicting: bool = False, **kwargs):
        super().__init__(*args, **kwargs)
        import redis
        from redis.backoff import ConstantBackoff
        from redis.retry import Retry

        self._redis_errors = (redis.ConnectionError, redis.TimeoutError, redis.BusyLoadingError)
        self._full_errors = (redis.exceptions.OutOfMemoryError,)  # at maxmemory with noeviction: writes refused
        self._store_errors = self._redis_errors + self._full_errors
        self.client = redis.Redis.from_url(
            url,
            socket_timeout=socket_timeout_s,
            socket_connect_timeout=socket_timeout_s,
            retry=Retry(ConstantBackoff(0.05), retries),
            retry_on_timeout=True,
            health_check_interval=0,
        )
        self.url_shown = url.split("@")[-1]
        self.p = prefix
        self.lease_ms = max(100, int(lock_lease_s * 1000))
        self._save_script = self.client.register_script(_SAVE)
        self._prune_script = self.client.register_script(_PRUNE)
        self._unlock_script = self.client.register_script(_UNLOCK)
        self._renew_script = self.client.register_script(_RENEW)
        self._delete_script = self.client.register_script(_DELETE)
        self._read_script = self.client.register_script(_READ)
        self._renewer = _Renewer(self)
        self._epoch: bytes | None = None
        self._epoch_guard = threading.Lock()
        self.allow_evicting = allow_evicting
        with contextlib.suppress(*self._store_errors):
            self._check_epoch(self.client.get(self.p + "epoch"))
            self._check_policy_at_start()

    def eviction_policy(self) -> str | None:
        """Redis's ``maxmemory-policy``; None where CONFIG is not allowed (a managed Redis)."""
        import redis

        try:
            return (self.client.config_get("maxmemory-policy") or {}).get("maxmemory-policy")
        except redis.ResponseError:
            return None

    def _check_policy_at_start(self) -> None:
        policy = self.eviction_policy()
        if policy is None:
            log.warning("redis at %s does not tell its maxmemory-policy (CONFIG GET refused): make sure it is "
                        "noeviction, or sessions lose keys when it is full", self.url_shown)
        elif policy != "noeviction" and not self.allow_evicting:
            raise UserError(f"redis at {self.url_shown} has maxmemory-policy {policy}, which evicts session keys (maps "
                            "lose nodes): set maxmemory-policy noeviction (CONFIG SET maxmemory-policy noeviction), or "
                            "pass --allow-evicting-redis to start anyway")
        elif policy != "noeviction":
            log.warning("redis at %s has maxmemory-policy %s (allowed by --allow-evicting-redis): evicted sessions "
                        "answer session_lost", self.url_shown, policy)

    def _keys(self, robot_id: str, owner: str | None = None) -> list[str]:
        p = self.p
        return [f"{p}st:{robot_id}", f"{p}seen:{robot_id}", f"{p}live", f"{p}lock:{robot_id}", f"{p}m:{robot_id}",
                f"{p}ids:{robot_id}", f"{p}own:{owner or ANONYMOUS}", f"{p}s:{robot_id}"]

    def _check_epoch(self, value: bytes | None) -> None:
        """``value``: the epoch key as just read. Missing: Redis lost its data (or is new)."""
        if value is not None and value == self._epoch:
            return
        with self._epoch_guard:
            if value is None:
                mine = secrets.token_hex(8).encode()
                self.client.set(self.p + "epoch", mine, nx=True)
                value = self.client.get(self.p + "epoch")
                if self._epoch is not None:
                    log.warning("redis at %s lost its data (restarted without persistence?): sessions are gone; "
                                "robots continuing a session get session_lost", self.url_shown)
                    self.on_lost()
            elif self._epoch is not None and value != self._epoch:
                log.warning("redis at %s was reset by another process (new epoch)", self.url_shown)
            self._epoch = value

    @contextlib.contextmanager
    def _guarded(self) -> Iterator[None]:
        try:
            yield
        except self._full_errors:
            log.warning("redis at %s is at its maxmemory and refuses writes", self.url_shown)
            raise ApiError("store_unavailable", "session store full: Redis is at its maxmemory and refuses writes; "
                           "retry later", headers={"Retry-After": str(self.retry_after_s)}) from None
        except self._redis_errors as e:
            log.warning("redis at %s unavailable: %s", self.url_shown, e)
            raise ApiError("store_unavailable", f"session store unavailable ({type(e).__name__})",
                           headers={"Retry-After": "1"}) from None

    def _read(self, robot_id: str, with_records: bool) -> _Read:
        k = self._keys(robot_id)
        read = _Read.of(self._read_script(keys=[k[0], k[1], k[4], k[7], self.p + "epoch", k[5]],
                                          args=["1" if with_records else "0"]))
        self._check_epoch(read.epoch)
        damage = read.damage()
        if damage is not None:
            log.warning("session of robot %s is damaged in redis at %s: %s", robot_id, self.url_shown, damage)
            self.on_lost()
        return read

    def _fill(self, txn: Txn) -> None:
        read = self._read(txn.robot_id, with_records=False)
        h = read.state
        txn.damage, txn.ended_session = read.damage(), read.ended_session
        if h:
            txn.blob, txn.session_id = h[b"state"], h.get(b"sid", b"").decode() or None
            txn.owner, txn.map_len = h.get(b"owner", ANONYMOUS.encode()).decode(), int(h.get(b"len", 0))
        elif read.legacy is not None:
            txn.blob, txn.legacy = read.legacy, True
        else:
            txn.expired = bool(read.seen) and read.ended_session is None

    def _lock_remaining_s(self, robot_id: str) -> float:
        try:
            ms = self.client.pttl(self._keys(robot_id)[3])
        except self._store_errors:
            return 1.0
        return max(1.0, ms / 1000.0) if ms and ms > 0 else 1.0

    @contextlib.contextmanager
    def transaction(self, robot_id: str) -> Iterator[Txn]:
        k = self._keys(robot_id)
        token = secrets.token_hex(16)
        with self._guarded():
            if not self.client.set(k[3], token, nx=True, px=self.lease_ms):
                with self._waiter(robot_id):
                    deadline = time.monotonic() + self.lock_timeout_s
                    delay = 0.002
                    while not self.client.set(k[3], token, nx=True, px=self.lease_ms):
                        if time.monotonic() > deadline:
                            raise self._busy(robot_id, self._lock_remaining_s(robot_id))
                        time.sleep(delay)
                        delay = min(delay * 2, 0.05)
        self._renewer.add(k[3], token)
        try:
            txn = Txn(self, robot_id, token)
            with self._guarded():
                self._fill(txn)
            yield txn
        finally:
            self._renewer.remove(token)
            try:
                self._unlock_script(keys=[k[3]], args=[token])
            except self._store_errors as e:  # the lease frees it
                log.warning("could not release the lock of robot %s: %s", robot_id, e)

    def _save(self, txn: Txn, blob: bytes, records: list[bytes], ids: list[str], session_id: str, owner: str) -> None:
        k = self._keys(txn.robot_id, owner)
        ttl_ms = max(1, int(self.ttl_s * 1000))
        seen_ms = ttl_ms + max(1, int(self.tombstone_s * 1000))
        args = [txn.token, blob, ttl_ms, seen_ms, self.max_sessions, txn.robot_id, session_id, owner,
                self.max_sessions_per_key, self.max_map_nodes, len(records), *records, *ids]
        with self._guarded():
            res = self._save_script(keys=k, args=args)
        status, evicted = int(res[0]), [e.decode() for e in res[1:]]
        self._evicted(evicted)
        if status == -1:
            raise self._busy(txn.robot_id, 1, "lost its lock during the request (the store was unreachable too long)")
        if status in (-2, -3):
            raise self._full(per_key=status == -3)

    def _delete(self, txn: Txn, ended: bool = True) -> bool:
        tomb_ms = max(1, int((self.ttl_s + self.tombstone_s) * 1000))
        args = [txn.token, txn.robot_id, (txn.session_id or "") if ended else "", tomb_ms]
        with self._guarded():
            res = int(self._delete_script(keys=self._keys(txn.robot_id, txn.owner), args=args))
        if res == -1:
            raise self._busy(txn.robot_id, 1, "lost its lock during the request")
        return res > 0

    def _has_node(self, txn: Txn, node_id: str) -> bool:
        if txn.legacy:
            return False
        with self._guarded():
            return self.client.zscore(self._keys(txn.robot_id)[5], node_id) is not None

    def _records(self, robot_id: str) -> list[bytes]:
        with self._guarded():
            return self.client.lrange(self._keys(robot_id)[4], 0, -1)

    def snapshot(self, robot_id: str) -> Snapshot:
        with self._guarded():
            read = self._read(robot_id, with_records=True)
        h, damage = read.state, read.damage()
        if h:
            return Snapshot(h[b"state"], False, h.get(b"sid", b"").decode() or None, read.records, damage=damage)
        if read.legacy is not None:
            return Snapshot(read.legacy, False, None, [], legacy=True)
        return Snapshot(None, bool(read.seen) and read.ended_session is None, damage=damage)

    def peek(self, robot_id: str) -> tuple[bytes | None, bool]:
        s = self.snapshot(robot_id)
        return (None if s.blob is None else s.blob + b"".join(s.records)), s.expired

    def _prune(self, robot_id: str = "", owner: str = ANONYMOUS) -> tuple[int, bool, int]:
        with self._guarded():
            res = self._prune_script(keys=[f"{self.p}live", f"{self.p}own:{owner}"], args=[robot_id])
        self._evicted([e.decode() for e in res[3:]])
        return int(res[0]), bool(int(res[1])), int(res[2])

    def check_capacity(self, robot_id: str, owner: str = ANONYMOUS) -> None:
        n, live, mine = self._prune(robot_id, owner)
        if live:
            return
        if n >= self.max_sessions:
            raise self._full()
        if mine >= self.max_sessions_per_key:
            raise self._full(per_key=True)

    def count(self) -> int:
        return self._prune()[0]

    def problem(self) -> str | None:
        """Why the store cannot take sessions now (None: it can): unreachable, or full (a write is
        refused at maxmemory)."""
        try:
            self.client.ping()
            self._check_epoch(self.client.get(self.p + "epoch"))
            self.client.set(self.p + "probe", b"1", px=10_000)  # refused when Redis is at maxmemory (noeviction)
        except self._full_errors:
            return "session store full: Redis is at its maxmemory and refuses writes"
        except self._redis_errors:
            return "session store unreachable"
        policy = self.eviction_policy()
        if policy not in (None, "noeviction") and not self.allow_evicting:
            return f"Redis maxmemory-policy is {policy}: it evicts session keys (set noeviction)"
        return None

    def close(self) -> None:
        self._renewer.stopped = True
        self._renewer.wake.set()
        self.client.close()


def make_store(settings, on_evict=None, on_lost=None, n_keys: int = 1) -> BaseStore:
    per_key = settings.max_sessions_per_key or max(1, settings.max_sessions // max(1, n_keys))
    common = dict(ttl_s=settings.ttl_s, max_sessions=settings.max_sessions, tombstone_s=settings.tombstone_s,
                  lock_timeout_s=settings.lock_timeout_s, retry_after_s=settings.retry_after_s, on_evict=on_evict,
                  on_lost=on_lost, max_sessions_per_key=per_key, max_map_nodes=settings.max_map_nodes,
                  max_lock_waiters=settings.max_lock_waiters, max_lock_waiters_per_robot=settings.max_lock_waiters_per_robot)
    if not settings.uses_redis:
        return MemoryStore(**common)
    return RedisStore(settings.store, prefix=settings.store_prefix, socket_timeout_s=settings.redis_socket_timeout_s,
                      retries=settings.redis_retries, lock_lease_s=settings.lock_lease_s,
                      allow_evicting=settings.allow_evicting_redis, **common)
