"""The session store on Redis Cluster: ``--store rediscluster://HOST:PORT[,HOST:PORT...]``
(``redisclusters://`` with TLS; ``user:password@`` before the first host), through redis-py's
cluster client.

What differs from one Redis (``redis_store``):

- Every key of a robot carries its hash tag, ``st:{robot}``, ``m:{robot}``, ..., so each of a
  robot's scripts runs on one slot, on the shard that holds it; robots spread over the shards.
- The epoch (lost-data detection) is one key per slot (``epoch:{tag}``, the tag chosen to hash to
  that slot): a shard that restarts empty is detected for the robots on it alone.
- A save waits (``WAIT 1``, at most ``REPLICA_WAIT_MS`` and half the socket timeout) until the
  shard's replica has it before the node is answered (a failed wait answers 503, and the retry is
  answered from the stored answer), so a primary that dies loses no acknowledged node when its replica takes over;
  the append-only file (``appendfsync everysec``) covers a process crash of a whole shard, and a
  host crash of both at once loses at most its last second. A shard whose replica does not confirm
  in time is logged and its saves answered without waiting for ``UNREPLICATED_BACKOFF_S`` (then a
  primary lost in that window can lose what it acknowledged since its replica fell behind).
- The live-session index cannot be written from a robot's script (another slot): it is
  ``LIVE_BUCKETS`` sorted sets ``live:{b<i>}`` robot -> listed-until (ms), and ``own:{<key>}`` per
  API key, written beside the save, and only when a session is new or its listing would run out
  within one TTL (so a continuing robot writes them about once per half TTL, not per node). A
  listing runs 1.5 TTL from its write, so a session stays counted up to half a TTL after it
  expired (a DELETE unlists it at once).
- The global cap is enforced per service replica from a periodic count (every
  ``COUNT_PERIOD_S``, the buckets summed, their expired members dropped and logged as evictions by
  the replica that drops them) plus the sessions this replica created since: replicas admitting
  new sessions at once can overshoot ``max_sessions`` by what the others created within one period.
  The per-key cap reads the key's set when a session starts (exact but for sessions started at the
  same moment on other replicas).
- No state of the older layout (``s:<robot>``) is read: it never existed on a cluster.
"""

from __future__ import annotations

import binascii
import logging
import threading
import time
import urllib.parse

from scenepolicy.service.store.base import ANONYMOUS, Txn
from scenepolicy.service.store.redis_store import RedisStore, RobotKeys, now_ms

log = logging.getLogger("scenepolicy.service")

CLUSTER_SCHEMES = ("rediscluster://", "redisclusters://")
SLOTS = 16384
LIVE_BUCKETS = 32
COUNT_PERIOD_S = 2.0
REPLICA_WAIT_MS = 500
UNREPLICATED_BACKOFF_S = 5.0

_slot_tags: list[str] = []
_slot_tags_guard = threading.Lock()


def is_cluster_url(url: str) -> bool:
    return url.startswith(CLUSTER_SCHEMES)


def cluster_nodes(url: str) -> tuple[list[tuple[str, int]], dict]:
    """``rediscluster://[user:password@]h1:p1,h2:p2`` -> ([(h1, p1), (h2, p2)], connection options)."""
    scheme, _, rest = url.partition("://")
    auth, _, hosts = rest.rpartition("@")
    options: dict = {"ssl": scheme == "redisclusters"}
    if auth:
        user, _, password = auth.partition(":")
        options.update(username=urllib.parse.unquote(user) or None, password=urllib.parse.unquote(password) or None)
    nodes = []
    for part in hosts.strip("/").split(","):
        host, _, port = part.strip().rpartition(":")
        if not host or not port.isdigit():
            raise ValueError(f"cluster node {part!r} is not HOST:PORT")
        nodes.append((host.strip("[]"), int(port)))
    return nodes, options


def key_slot(text: str) -> int:
    """Redis Cluster's slot of a hash tag (CRC16-XMODEM mod 16384)."""
    return binascii.crc_hqx(text.encode(), 0) % SLOTS


def slot_tag(slot: int) -> str:
    """A short hash tag that falls in ``slot`` (computed once for all slots, about 0.2 s)."""
    with _slot_tags_guard:  # requests of several threads may ask first
        if not _slot_tags:
            tags: dict[int, str] = {}
            i = 0
            while len(tags) < SLOTS:
                tags.setdefault(key_slot(str(i)), str(i))
                i += 1
            _slot_tags.extend(tags[s] for s in range(SLOTS))
    return _slot_tags[slot]


class RedisClusterStore(RedisStore):
    name = "redis-cluster"
    reads_older_layout = False

    def __init__(self, *args, **kwargs):
        self._counted, self._counted_at, self._created_here = 0, -1e9, 0
        self._unreplicated_until: dict[tuple[str, int], float] = {}
        super().__init__(*args, **kwargs)

    @staticmethod
    def _unavailable_errors(redis) -> tuple:
        e = redis.exceptions
        # ClusterError: the client gave up following MOVED/ASK during a failover (a CROSSSLOT error is
        # not one of these: it is a defect and stays a 500)
        return (e.ConnectionError, e.TimeoutError, e.BusyLoadingError, e.ClusterError, e.TryAgainError,
                e.SlotNotCoveredError, e.RedisClusterUnreachableError, e.ReadOnlyError)

    def _connect(self, url: str, socket_timeout_s: float, retries: int):
        from redis.backoff import ConstantBackoff
        from redis.cluster import ClusterNode, RedisCluster
        from redis.retry import Retry

        nodes, options = cluster_nodes(url)
        try:
            return RedisCluster(startup_nodes=[ClusterNode(h, p) for h, p in nodes], socket_timeout=socket_timeout_s,
                                socket_connect_timeout=socket_timeout_s, retry=Retry(ConstantBackoff(0.05), retries),
                                require_full_coverage=False, **options)
        except Exception as e:  # unreachable, or not a cluster: the topology is read at start
            from scenepolicy.errors import UserError

            raise UserError(f"cannot reach the Redis Cluster at {self.url_shown} ({type(e).__name__}: {e}): start it, "
                            "or check --store") from None

    def _at_start(self) -> None:
        self._check_policy_at_start()

    def eviction_policy(self) -> str | None:
        import redis

        try:
            reply = self.client.config_get("maxmemory-policy")
        except redis.ResponseError:
            return None
        return (reply or {}).get("maxmemory-policy")

    def _keys(self, robot_id: str, owner: str | None = None) -> RobotKeys:
        p, tag = self.p, f"{{{robot_id}}}"
        return RobotKeys(f"{p}lock:{tag}", f"{p}st:{tag}", f"{p}seen:{tag}", f"{p}m:{tag}", f"{p}ids:{tag}",
                         f"{p}s:{tag}", f"{self.p}epoch:{{{slot_tag(key_slot(robot_id))}}}")

    def _bucket(self, robot_id: str) -> str:
        return f"{self.p}live:{{b{key_slot(robot_id) % LIVE_BUCKETS}}}"

    def _own(self, owner: str | None) -> str:
        return f"{self.p}own:{{{owner or ANONYMOUS}}}"

    def _before_save(self, txn: Txn, owner: str, now: int, new: bool) -> str:
        ttl_ms = max(1, int(self.ttl_s * 1000))
        if not new and txn.listed_until >= now + ttl_ms:
            return ""
        listed = now + ttl_ms * 3 // 2
        pipe = self.client.pipeline(transaction=False)
        pipe.zadd(self._bucket(txn.robot_id), {txn.robot_id: listed})
        pipe.zadd(self._own(owner), {txn.robot_id: listed})
        pipe.execute()
        return str(listed)

    def _after_save(self, txn: Txn, k: RobotKeys, new: bool) -> None:
        if new:
            self._created_here += 1
        node = self.client.get_node_from_key(k.state)
        where = (node.host, node.port)
        if time.monotonic() < self._unreplicated_until.get(where, 0.0):
            return
        wait_ms = max(10, min(REPLICA_WAIT_MS, int(self.socket_timeout_s * 500)))  # well inside the socket timeout
        copies = int(self.client.execute_command("WAIT", 1, wait_ms, target_nodes=node))
        if copies < 1:  # its replica is gone or far behind: no waits for a while, rather than one per save
            self._unreplicated_until[where] = time.monotonic() + UNREPLICATED_BACKOFF_S
            log.warning("redis cluster node %s:%s: no replica confirmed a save within %d ms; for %.0f s its saves are "
                        "answered on its own append-only file alone", node.host, node.port, wait_ms,
                        UNREPLICATED_BACKOFF_S)

    def _after_delete(self, txn: Txn) -> None:
        pipe = self.client.pipeline(transaction=False)
        pipe.zrem(self._bucket(txn.robot_id), txn.robot_id)
        pipe.zrem(self._own(txn.owner), txn.robot_id)
        pipe.execute()

    def _live_count(self) -> int:
        """Live sessions: the buckets' count at most ``COUNT_PERIOD_S`` old, plus this replica's new ones since."""
        if time.monotonic() - self._counted_at < COUNT_PERIOD_S:
            return self._counted + self._created_here
        now = now_ms()
        buckets = [f"{self.p}live:{{b{i}}}" for i in range(LIVE_BUCKETS)]
        with self._guarded():
            pipe = self.client.pipeline(transaction=False)
            for b in buckets:
                pipe.zrangebyscore(b, "-inf", now)
                pipe.zcount(b, f"({now}", "+inf")
            replies = pipe.execute()
            expired = [(b, m) for b, members in zip(buckets, replies[::2]) for m in members]
            if expired:
                pipe = self.client.pipeline(transaction=False)
                for b, m in expired:
                    pipe.zrem(b, m)
                gone = [m.decode() for (_, m), removed in zip(expired, pipe.execute()) if removed]
                self._evicted(gone)  # logged by the replica whose ZREM dropped it
        self._counted, self._counted_at, self._created_here = sum(int(n) for n in replies[1::2]), time.monotonic(), 0
        return self._counted

    def check_capacity(self, robot_id: str, owner: str = ANONYMOUS) -> None:
        now = now_ms()
        with self._guarded():
            pipe = self.client.pipeline(transaction=False)
            own = self._own(owner)
            pipe.zremrangebyscore(own, "-inf", now)
            pipe.zcard(own)
            pipe.zscore(own, robot_id)
            _, mine, listed = pipe.execute()
        if listed is not None:
            return
        if self._live_count() >= self.max_sessions:
            raise self._full()
        if int(mine) >= self.max_sessions_per_key:
            raise self._full(per_key=True)

    def count(self) -> int:
        return self._live_count()

    def robot_ids(self) -> list[str]:
        """The robots listed live in the buckets (a listing outlasts its session by up to half a TTL:
        a reader finds no session for those), sorted."""
        now = now_ms()
        with self._guarded():
            pipe = self.client.pipeline(transaction=False)
            for i in range(LIVE_BUCKETS):
                pipe.zrangebyscore(f"{self.p}live:{{b{i}}}", f"({now}", "+inf")
            replies = pipe.execute()
        return sorted({m.decode() for members in replies for m in members})

    def _probe(self) -> None:
        from redis.cluster import RedisCluster

        self.client.ping(target_nodes=RedisCluster.PRIMARIES)
        self.client.set(self.p + "probe", b"1", px=10_000)
