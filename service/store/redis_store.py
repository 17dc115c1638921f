"""The session store on one Redis (or Sentinel): any number of workers and replicas share it.

Layout (prefix ``scenepolicy:`` by default): ``st:<robot>`` hash (``state``, ``sid``, ``owner``,
``len``, ``seq``, ``tok``; PX ttl), ``m:<robot>`` list of node records and ``ids:<robot>`` sorted
set node id -> sequence (same ttl), ``seen:<robot>`` tombstone (PX ttl + tombstone), ``live`` and
``own:<key>`` sorted sets robot -> expiry (ms), ``lock:<robot>`` lock token with a short lease
(``lock_lease_s``, 3 s) that the holder renews (``renewer``), ``s:<robot>`` a state of the older
layout (read, and converted on its next save). ``epoch``: a random value set when the store is
first used; when it disappears Redis lost its data (a restart without persistence): logged,
counted, and each robot that continues its session gets ``session_lost`` (the client sends its
session id).

A request costs two script calls: one takes the lock and reads the session (``READ``), one saves
and releases the lock (``SAVE``, whose size does not grow with the map); a new session's first
node adds the cap check (``PRUNE``). Expired members of the live index are dropped where a cap is
checked (a new session, ``count()``), not on every save. Sockets time out after
``redis_socket_timeout_s`` with ``redis_retries`` quick retries, so a Redis outage answers 503
``store_unavailable`` in about a second. For Redis Cluster see ``cluster_store``.
"""

from __future__ import annotations

import contextlib
import logging
import secrets
import threading
import time
from dataclasses import dataclass
from typing import Iterator

from scenepolicy.errors import UserError
from scenepolicy.service.schemas import ApiError
from scenepolicy.service.store import redis_scripts
from scenepolicy.service.store.base import ANONYMOUS, BaseStore, Snapshot, Txn
from scenepolicy.service.store.redis_read import RobotRead
from scenepolicy.service.store.renewer import LockRenewer

log = logging.getLogger("scenepolicy.service")


def now_ms() -> int:
    return int(time.time() * 1000)


@dataclass(frozen=True)
class RobotKeys:
    """A robot's keys in the order the scripts name them (``redis_scripts``)."""

    lock: str
    state: str
    seen: str
    map: str
    ids: str
    legacy: str
    epoch: str
    live: str | None = None
    own: str | None = None

    def robot(self) -> list[str]:
        keys = [self.lock, self.state, self.seen, self.map, self.ids, self.legacy, self.epoch]
        return keys + [self.live, self.own] if self.live is not None else keys


class RedisStore(BaseStore):
    name = "redis"
    reads_older_layout = True  # the ``s:<robot>`` states of the older layout exist only on a single Redis

    def __init__(self, url: str, *args, prefix: str = "scenepolicy:", socket_timeout_s: float = 0.5, retries: int = 1,
                 lock_lease_s: float = 3.0, allow_evicting: bool = False, **kwargs):
        super().__init__(*args, **kwargs)
        import redis

        self._redis_errors = self._unavailable_errors(redis)
        self._full_errors = (redis.exceptions.OutOfMemoryError,)  # at maxmemory with noeviction: writes refused
        self._store_errors = self._redis_errors + self._full_errors
        self.url_shown = url.split("@")[-1]
        self.p = prefix
        self.lease_ms = max(100, int(lock_lease_s * 1000))
        self.socket_timeout_s = socket_timeout_s
        self.client = self._connect(url, socket_timeout_s, retries)
        self._save_script = self.client.register_script(redis_scripts.SAVE)
        self._prune_script = self.client.register_script(redis_scripts.PRUNE)
        self._unlock_script = self.client.register_script(redis_scripts.UNLOCK)
        self._renew_script = self.client.register_script(redis_scripts.RENEW)
        self._delete_script = self.client.register_script(redis_scripts.DELETE)
        self._read_script = self.client.register_script(redis_scripts.READ)
        self._saved_script = self.client.register_script(redis_scripts.SAVED)
        self._renewer = LockRenewer(self)
        self._epochs: dict[str, bytes] = {}  # epoch key -> the value this process saw last
        self._epoch_guard = threading.Lock()
        self.allow_evicting = allow_evicting
        with contextlib.suppress(*self._store_errors):
            self._at_start()

    # ---- what a cluster store changes -------------------------------------------------------------
    @staticmethod
    def _unavailable_errors(redis) -> tuple:
        return (redis.ConnectionError, redis.TimeoutError, redis.BusyLoadingError)

    def _connect(self, url: str, socket_timeout_s: float, retries: int):
        import redis
        from redis.backoff import ConstantBackoff
        from redis.retry import Retry

        return redis.Redis.from_url(url, socket_timeout=socket_timeout_s, socket_connect_timeout=socket_timeout_s,
                                    retry=Retry(ConstantBackoff(0.05), retries), retry_on_timeout=True,
                                    health_check_interval=0)

    def _at_start(self) -> None:
        epoch = self.p + "epoch"
        self._check_epoch(epoch, self.client.get(epoch))
        self._check_policy_at_start()

    def _keys(self, robot_id: str, owner: str | None = None) -> RobotKeys:
        p = self.p
        return RobotKeys(f"{p}lock:{robot_id}", f"{p}st:{robot_id}", f"{p}seen:{robot_id}", f"{p}m:{robot_id}",
                         f"{p}ids:{robot_id}", f"{p}s:{robot_id}", f"{p}epoch", f"{p}live", f"{p}own:{owner or ANONYMOUS}")

    def _before_save(self, txn: Txn, owner: str, now: int, new: bool) -> str:
        """Work a save needs beside its script; returns the script's ``listed until`` ('' here)."""
        return ""

    def _after_save(self, txn: Txn, k: RobotKeys, new: bool) -> None:
        pass

    def _after_delete(self, txn: Txn) -> None:
        pass

    # ---- the store ---------------------------------------------------------------------------------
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

    def _check_epoch(self, key: str, value: bytes | None) -> None:
        """``value``: the epoch key as just read. Missing: Redis (or the robot's shard) lost its data, or is new."""
        if value is not None and value == self._epochs.get(key):
            return
        with self._epoch_guard:
            seen = self._epochs.get(key)
            if value is None:
                self.client.set(key, secrets.token_hex(8).encode(), nx=True)
                value = self.client.get(key)
                if seen is not None:
                    log.warning("redis at %s lost its data (%s gone: restarted without persistence?): sessions there "
                                "are gone; robots continuing a session get session_lost", self.url_shown, key)
                    self.on_lost()
            elif seen is not None and value != seen:
                log.warning("redis at %s was reset by another process (new %s)", self.url_shown, key)
            self._epochs[key] = value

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

    def _read(self, robot_id: str, token: str = "", with_records: bool = False) -> RobotRead | None:
        """The robot's keys read (with its lock taken when ``token``); None when the lock is held by another."""
        k = self._keys(robot_id)
        reply = self._read_script(keys=k.robot()[:7], args=[token, self.lease_ms, "1" if with_records else "0",
                                                            "1" if self.reads_older_layout else "0"])
        if not int(reply[0]):
            return None
        read = RobotRead.of(reply)
        self._check_epoch(k.epoch, read.epoch)
        damage = read.damage()
        if damage is not None:
            log.warning("session of robot %s is damaged in redis at %s: %s", robot_id, self.url_shown, damage)
            self.on_lost()
        return read

    @staticmethod
    def _fill(txn: Txn, read: RobotRead) -> None:
        h = read.state
        txn.damage, txn.ended_session = read.damage(), read.ended_session
        if h:
            txn.blob, txn.session_id = h[b"state"], h.get(b"sid", b"").decode() or None
            txn.owner, txn.map_len = h.get(b"owner", ANONYMOUS.encode()).decode(), int(h.get(b"len", 0))
            txn.listed_until = int(h.get(b"listed", 0))
        elif read.legacy is not None:
            txn.blob, txn.legacy = read.legacy, True
        else:
            txn.expired = bool(read.seen) and read.ended_session is None

    def _lock_remaining_s(self, robot_id: str) -> float:
        try:
            ms = self.client.pttl(self._keys(robot_id).lock)
        except self._store_errors:
            return 1.0
        return max(1.0, ms / 1000.0) if ms and ms > 0 else 1.0

    def _lock_and_read(self, robot_id: str, token: str) -> RobotRead:
        read = self._read(robot_id, token)
        if read is not None:
            return read
        with self._waiter(robot_id):
            deadline = time.monotonic() + self.lock_timeout_s
            delay = 0.002
            while True:
                if time.monotonic() > deadline:
                    raise self._busy(robot_id, self._lock_remaining_s(robot_id))
                time.sleep(delay)
                delay = min(delay * 2, 0.05)
                read = self._read(robot_id, token)
                if read is not None:
                    return read

    @contextlib.contextmanager
    def transaction(self, robot_id: str) -> Iterator[Txn]:
        k = self._keys(robot_id)
        token = secrets.token_hex(16)
        txn = Txn(self, robot_id, token)
        try:
            with self._guarded():
                read = self._lock_and_read(robot_id, token)
        except (ApiError, *self._store_errors):
            raise  # busy (not ours), or Redis unreachable (the lease frees a lock taken before the reply was lost)
        except Exception:  # a script error after the lock was taken (a key of the wrong type...): release it
            self._release(k.lock, token, robot_id)
            raise
        try:
            self._renewer.add(k.lock, token)
            self._fill(txn, read)
            yield txn
        finally:
            self._renewer.remove(token)
            if not txn.released:
                self._release(k.lock, token, robot_id)

    def _release(self, lock: str, token: str, robot_id: str) -> None:
        try:
            self._unlock_script(keys=[lock], args=[token])
        except Exception as e:  # the lease frees it
            log.warning("could not release the lock of robot %s: %s", robot_id, e)

    def _save(self, txn: Txn, blob: bytes, records: list[bytes], ids: list[str], session_id: str, owner: str) -> None:
        k = self._keys(txn.robot_id, owner)
        ttl_ms = max(1, int(self.ttl_s * 1000))
        seen_ms = ttl_ms + max(1, int(self.tombstone_s * 1000))
        now = now_ms()
        new = txn.blob is None
        with self._guarded():
            listed = self._before_save(txn, owner, now, new)
            args = [txn.token, blob, ttl_ms, seen_ms, now, self.max_sessions, txn.robot_id, session_id, owner,
                    self.max_sessions_per_key, self.max_map_nodes, "1" if new else "0", "1" if txn.legacy else "0",
                    listed, len(records), *records, *ids]
            try:
                res = self._save_script(keys=k.robot(), args=args)
            except self._redis_errors as e:  # the script may have run: never answer a saved node 503 store_unavailable
                res = self._after_lost_reply(txn, k, e)
        status, evicted = int(res[0]), [e.decode() for e in res[1:]]
        self._evicted(evicted)
        if status == -1:
            raise self._busy(txn.robot_id, 1, "lost its lock during the request (the store was unreachable too long)")
        if status in (-2, -3):
            raise self._full(per_key=status == -3)
        txn.released = True
        with self._guarded():  # a failure here answers 503: the retry is answered from the stored answer
            self._after_save(txn, k, new)

    def _after_lost_reply(self, txn: Txn, k: RobotKeys, error: Exception) -> list:
        """A save whose reply was lost: the save's own result when it ran (asked of Redis in one
        script that also makes sure a save still on its way cannot run any more); 503
        ``store_unavailable`` when it did not; 503 ``store_outcome_unknown`` when Redis does not say."""
        try:
            saved = int(self._saved_script(keys=[k.lock, k.state], args=[txn.token]))
        except Exception as e:
            log.warning("redis at %s: a save of robot %s got no reply (%s), and whether it ran is unknown (%s)",
                        self.url_shown, txn.robot_id, type(error).__name__, type(e).__name__)
            raise ApiError("store_outcome_unknown", f"the session store did not answer whether robot {txn.robot_id}'s "
                           "node was saved; send the same request again (same node_id): a saved node is answered "
                           "from its stored answer", headers={"Retry-After": "1"}) from None
        if saved:
            log.info("redis at %s: a save of robot %s lost its reply (%s) but ran", self.url_shown, txn.robot_id,
                     type(error).__name__)
            return [1]
        raise error

    def _delete(self, txn: Txn, ended: bool = True) -> bool:
        tomb_ms = max(1, int((self.ttl_s + self.tombstone_s) * 1000))
        args = [txn.token, txn.robot_id, (txn.session_id or "") if ended else "", tomb_ms]
        with self._guarded():
            res = int(self._delete_script(keys=self._keys(txn.robot_id, txn.owner).robot(), args=args))
            if res == -1:
                raise self._busy(txn.robot_id, 1, "lost its lock during the request")
            self._after_delete(txn)
        return res > 0

    def _has_node(self, txn: Txn, node_id: str) -> bool:
        if txn.legacy:
            return False
        with self._guarded():
            return self.client.zscore(self._keys(txn.robot_id).ids, node_id) is not None

    def _records(self, robot_id: str) -> list[bytes]:
        with self._guarded():
            return self.client.lrange(self._keys(robot_id).map, 0, -1)

    def snapshot(self, robot_id: str) -> Snapshot:
        with self._guarded():
            read = self._read(robot_id, with_records=True)
        h, damage = read.state, read.damage()
        if h:
            return Snapshot(h[b"state"], False, h.get(b"sid", b"").decode() or None, read.records, damage=damage)
        if read.legacy is not None:
            return Snapshot(read.legacy, False, None, [], legacy=True)
        return Snapshot(None, bool(read.seen) and read.ended_session is None, damage=damage)

    def state_snapshot(self, robot_id: str) -> Snapshot:
        with self._guarded():
            read = self._read(robot_id)
        h = read.state
        if h:
            return Snapshot(h[b"state"], False, h.get(b"sid", b"").decode() or None, damage=read.damage())
        if read.legacy is not None:
            return Snapshot(read.legacy, False, None, [], legacy=True)
        return Snapshot(None, bool(read.seen) and read.ended_session is None, damage=read.damage())

    def peek(self, robot_id: str) -> tuple[bytes | None, bool]:
        s = self.snapshot(robot_id)
        return (None if s.blob is None else s.blob + b"".join(s.records)), s.expired

    def _prune(self, robot_id: str = "", owner: str = ANONYMOUS) -> tuple[int, bool, int]:
        k = self._keys(robot_id, owner)
        with self._guarded():
            res = self._prune_script(keys=[k.live, k.own], args=[robot_id, now_ms()])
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

    def robot_ids(self) -> list[str]:
        """The robots with a live session (the live index, expired members left out), sorted."""
        with self._guarded():
            ids = self.client.zrangebyscore(self.p + "live", f"({now_ms()}", "+inf")
        return sorted(i.decode() for i in ids)

    def _probe(self) -> None:
        """A ping, the epoch and a small write (refused when Redis is at maxmemory with noeviction)."""
        self.client.ping()
        epoch = self.p + "epoch"
        self._check_epoch(epoch, self.client.get(epoch))
        self.client.set(self.p + "probe", b"1", px=10_000)

    def problem(self) -> str | None:
        """Why the store cannot take sessions now (None: it can): unreachable, or full."""
        try:
            self._probe()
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
