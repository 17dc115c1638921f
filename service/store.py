"""Per-robot session stores: in-memory (one process) and Redis (any number of workers/replicas).

Both keep an opaque serialised state per robot with an idle TTL, serialise a robot's requests
with a per-robot lock (different robots run in parallel), cap the number of live sessions
(``session_limit`` -> 503 + Retry-After), remember expired sessions for ``tombstone_s`` so that
a robot whose session expired gets ``session_expired`` instead of a silent restart, and log
every eviction.

Redis layout (prefix ``scenepolicy:`` by default): ``s:<robot>`` state (PX ttl), ``seen:<robot>``
tombstone (PX ttl + tombstone), ``live`` sorted set robot -> expiry (ms, Redis clock),
``lock:<robot>`` lock token (PX lease). A save is one Lua script that checks the caller still
holds the lock, drops expired members of ``live`` (returned, logged as evictions), enforces the
session cap for a new robot, writes the state with its TTL, the tombstone and ``live``: one
atomic step. Sockets time out after ``redis_socket_timeout_s`` with ``redis_retries`` quick
retries, so a Redis outage answers 503 ``store_unavailable`` in about a second, not after many.
The scripts touch several keys: use a single Redis (or Sentinel), not Redis Cluster.
"""

from __future__ import annotations

import contextlib
import logging
import secrets
import threading
import time
from collections import OrderedDict
from typing import Iterator

from service.schemas import ApiError

log = logging.getLogger("scenepolicy.service")


class Txn:
    """A robot's state while its lock is held."""

    def __init__(self, store: "BaseStore", robot_id: str, blob: bytes | None, expired: bool, token: str = ""):
        self.store, self.robot_id, self.blob, self.expired, self.token = store, robot_id, blob, expired, token

    def save(self, blob: bytes) -> None:
        self.store._save(self, blob)
        self.blob, self.expired = blob, False

    def delete(self) -> bool:
        return self.store._delete(self)


class BaseStore:
    name = "base"

    def __init__(self, ttl_s: float, max_sessions: int, tombstone_s: float, lock_timeout_s: float, retry_after_s: int,
                 on_evict=None):
        self.ttl_s, self.max_sessions, self.tombstone_s = ttl_s, max_sessions, tombstone_s
        self.lock_timeout_s, self.retry_after_s = lock_timeout_s, retry_after_s
        self.on_evict = on_evict or (lambda robot_id: None)

    def _full(self) -> ApiError:
        return ApiError("session_limit", f"{self.max_sessions} live sessions; retry later",
                        headers={"Retry-After": str(self.retry_after_s)})

    def _evicted(self, robot_ids) -> None:
        for r in robot_ids:
            log.info("session of robot %s evicted: idle longer than %.0f s", r, self.ttl_s)
            self.on_evict(r)

    def close(self) -> None:
        pass


class MemoryStore(BaseStore):
    name = "memory"

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._guard = threading.Lock()
        self._data: OrderedDict[str, tuple[float, bytes]] = OrderedDict()  # robot -> (expires, blob), by expiry
        self._tombs: dict[str, float] = {}
        self._locks: dict[str, list] = {}

    def _purge(self, now: float) -> None:  # under _guard
        gone = []
        while self._data:
            robot, (exp, _) = next(iter(self._data.items()))
            if exp > now:
                break
            del self._data[robot]
            self._tombs[robot] = exp + self.tombstone_s
            gone.append(robot)
        if len(self._tombs) > 4 * self.max_sessions + 1000:
            self._tombs = {r: t for r, t in self._tombs.items() if t > now}
        self._evicted(gone)

    def _get(self, robot_id: str) -> tuple[bytes | None, bool]:
        now = time.monotonic()
        with self._guard:
            self._purge(now)
            if robot_id in self._data:
                return self._data[robot_id][1], False
            t = self._tombs.get(robot_id)
            return None, t is not None and t > now

    @contextlib.contextmanager
    def transaction(self, robot_id: str) -> Iterator[Txn]:
        with self._guard:
            entry = self._locks.setdefault(robot_id, [threading.Lock(), 0])
            entry[1] += 1
        try:
            if not entry[0].acquire(timeout=self.lock_timeout_s):
                raise ApiError("robot_busy", f"robot {robot_id} is busy with another request", headers={"Retry-After": "1"})
            try:
                blob, expired = self._get(robot_id)
                yield Txn(self, robot_id, blob, expired)
            finally:
                entry[0].release()
        finally:
            with self._guard:
                entry[1] -= 1
                if entry[1] == 0:
                    self._locks.pop(robot_id, None)

    def _save(self, txn: Txn, blob: bytes) -> None:
        now = time.monotonic()
        with self._guard:
            self._purge(now)
            if txn.robot_id not in self._data and len(self._data) >= self.max_sessions:
                raise self._full()
            self._data.pop(txn.robot_id, None)
            self._data[txn.robot_id] = (now + self.ttl_s, blob)  # all share one TTL: appending keeps expiry order
            self._tombs.pop(txn.robot_id, None)

    def _delete(self, txn: Txn) -> bool:
        with self._guard:
            self._tombs.pop(txn.robot_id, None)
            return self._data.pop(txn.robot_id, None) is not None

    def peek(self, robot_id: str) -> tuple[bytes | None, bool]:
        return self._get(robot_id)

    def check_capacity(self, robot_id: str) -> None:
        with self._guard:
            self._purge(time.monotonic())
            if robot_id not in self._data and len(self._data) >= self.max_sessions:
                raise self._full()

    def count(self) -> int:
        with self._guard:
            self._purge(time.monotonic())
            return len(self._data)

    def ping(self) -> bool:
        return True


_SAVE = """
-- KEYS: state, seen, live, lock; ARGV: token, blob, ttl_ms, seen_ms, max, robot
if redis.call('GET', KEYS[4]) ~= ARGV[1] then return {-1} end
local t = redis.call('TIME')
local now = tonumber(t[1]) * 1000 + math.floor(tonumber(t[2]) / 1000)
local evicted = redis.call('ZRANGEBYSCORE', KEYS[3], '-inf', now)
if #evicted > 0 then redis.call('ZREMRANGEBYSCORE', KEYS[3], '-inf', now) end
if redis.call('EXISTS', KEYS[1]) == 0 and redis.call('ZSCORE', KEYS[3], ARGV[6]) == false then
  if redis.call('ZCARD', KEYS[3]) >= tonumber(ARGV[5]) then
    table.insert(evicted, 1, -2)
    return evicted
  end
end
redis.call('SET', KEYS[1], ARGV[2], 'PX', ARGV[3])
redis.call('SET', KEYS[2], '1', 'PX', ARGV[4])
redis.call('ZADD', KEYS[3], now + tonumber(ARGV[3]), ARGV[6])
table.insert(evicted, 1, 1)
return evicted
"""

_PRUNE = """
-- KEYS: live; ARGV: robot (or ''); returns {count, robot_is_live, evicted...}
local t = redis.call('TIME')
local now = tonumber(t[1]) * 1000 + math.floor(tonumber(t[2]) / 1000)
local evicted = redis.call('ZRANGEBYSCORE', KEYS[1], '-inf', now)
if #evicted > 0 then redis.call('ZREMRANGEBYSCORE', KEYS[1], '-inf', now) end
local live = 0
if ARGV[1] ~= '' and redis.call('ZSCORE', KEYS[1], ARGV[1]) ~= false then live = 1 end
table.insert(evicted, 1, live)
table.insert(evicted, 1, redis.call('ZCARD', KEYS[1]))
return evicted
"""

_UNLOCK = "if redis.call('GET', KEYS[1]) == ARGV[1] then return redis.call('DEL', KEYS[1]) end return 0"

_DELETE = """
-- KEYS: state, seen, live, lock; ARGV: token, robot
if redis.call('GET', KEYS[4]) ~= ARGV[1] then return -1 end
redis.call('DEL', KEYS[2])
redis.call('ZREM', KEYS[3], ARGV[2])
return redis.call('DEL', KEYS[1])
"""


class RedisStore(BaseStore):
    name = "redis"

    def __init__(self, url: str, *args, prefix: str = "scenepolicy:", socket_timeout_s: float = 0.5, retries: int = 1,
                 lock_lease_s: float = 30.0, **kwargs):
        super().__init__(*args, **kwargs)
        import redis
        from redis.backoff import ConstantBackoff
        from redis.retry import Retry

        self._redis_errors = (redis.ConnectionError, redis.TimeoutError)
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
        self.lease_ms = int(lock_lease_s * 1000)
        self._save_script = self.client.register_script(_SAVE)
        self._prune_script = self.client.register_script(_PRUNE)
        self._unlock_script = self.client.register_script(_UNLOCK)
        self._delete_script = self.client.register_script(_DELETE)

    def _keys(self, robot_id: str) -> list[str]:
        return [f"{self.p}s:{robot_id}", f"{self.p}seen:{robot_id}", f"{self.p}live", f"{self.p}lock:{robot_id}"]

    @contextlib.contextmanager
    def _guarded(self) -> Iterator[None]:
        try:
            yield
        except self._redis_errors as e:
            log.warning("redis at %s unavailable: %s", self.url_shown, e)
            raise ApiError("store_unavailable", f"session store unavailable ({type(e).__name__})",
                           headers={"Retry-After": "1"}) from None

    def _read(self, robot_id: str) -> tuple[bytes | None, bool]:
        k = self._keys(robot_id)
        pipe = self.client.pipeline(transaction=False)
        pipe.get(k[0])
        pipe.exists(k[1])
        blob, seen = pipe.execute()
        return blob, (blob is None and bool(seen))

    @contextlib.contextmanager
    def transaction(self, robot_id: str) -> Iterator[Txn]:
        k = self._keys(robot_id)
        token = secrets.token_hex(16)
        with self._guarded():
            deadline = time.monotonic() + self.lock_timeout_s
            delay = 0.002
            while not self.client.set(k[3], token, nx=True, px=self.lease_ms):
                if time.monotonic() > deadline:
                    raise ApiError("robot_busy", f"robot {robot_id} is busy with another request", headers={"Retry-After": "1"})
                time.sleep(delay)
                delay = min(delay * 2, 0.05)
        try:
            with self._guarded():
                blob, expired = self._read(robot_id)
            yield Txn(self, robot_id, blob, expired, token)
        finally:
            try:
                self._unlock_script(keys=[k[3]], args=[token])
            except self._redis_errors as e:  # the lease frees it
                log.warning("could not release the lock of robot %s: %s", robot_id, e)

    def _save(self, txn: Txn, blob: bytes) -> None:
        k = self._keys(txn.robot_id)
        ttl_ms = max(1, int(self.ttl_s * 1000))
        seen_ms = ttl_ms + max(1, int(self.tombstone_s * 1000))
        with self._guarded():
            res = self._save_script(keys=k, args=[txn.token, blob, ttl_ms, seen_ms, self.max_sessions, txn.robot_id])
        status, evicted = int(res[0]), [e.decode() for e in res[1:]]
        self._evicted(evicted)
        if status == -1:
            raise ApiError("robot_busy", f"the lock of robot {txn.robot_id} expired during the request; retry",
                           headers={"Retry-After": "1"})
        if status == -2:
            raise self._full()

    def _delete(self, txn: Txn) -> bool:
        with self._guarded():
            res = int(self._delete_script(keys=self._keys(txn.robot_id), args=[txn.token, txn.robot_id]))
        if res == -1:
            raise ApiError("robot_busy", f"the lock of robot {txn.robot_id} expired during the request; retry")
        return res > 0

    def peek(self, robot_id: str) -> tuple[bytes | None, bool]:
        with self._guarded():
            return self._read(robot_id)

    def _prune(self, robot_id: str = "") -> tuple[int, bool]:
        with self._guarded():
            res = self._prune_script(keys=[f"{self.p}live"], args=[robot_id])
        self._evicted([e.decode() for e in res[2:]])
        return int(res[0]), bool(int(res[1]))

    def check_capacity(self, robot_id: str) -> None:
        n, live = self._prune(robot_id)
        if not live and n >= self.max_sessions:
            raise self._full()

    def count(self) -> int:
        return self._prune()[0]

    def ping(self) -> bool:
        try:
            return bool(self.client.ping())
        except self._redis_errors:
            return False

    def close(self) -> None:
        self.client.close()


def make_store(settings, on_evict=None) -> BaseStore:
    common = dict(ttl_s=settings.ttl_s, max_sessions=settings.max_sessions, tombstone_s=settings.tombstone_s,
                  lock_timeout_s=settings.lock_timeout_s, retry_after_s=settings.retry_after_s, on_evict=on_evict)
    if not settings.uses_redis:
        return MemoryStore(**common)
    return RedisStore(settings.store, prefix=settings.store_prefix, socket_timeout_s=settings.redis_socket_timeout_s,
                      retries=settings.redis_retries, lock_lease_s=settings.lock_lease_s, **common)
