"""Per-robot session stores: in-memory (one process), Redis (any number of workers and replicas on one
Redis or Sentinel) and Redis Cluster (shards; ``cluster_store`` says what differs there).

Each keeps per robot a state record (bounded: it never holds the map), the map as appended node
records (``service.session``), the session's id and the API key that created it, with an idle
TTL. ``base`` holds what they share (the transaction, the caps on waiting requests), one module
each holds a store, ``redis_scripts`` the Lua scripts of both Redis stores, ``redis_read`` the
reply of their one read, ``renewer`` the lock-lease renewal.
"""

from __future__ import annotations

from scenepolicy.service.store.base import ANONYMOUS, BaseStore, Snapshot, Txn, owner_of_key
from scenepolicy.service.store.cluster_store import RedisClusterStore, is_cluster_url
from scenepolicy.service.store.memory_store import MemoryStore
from scenepolicy.service.store.redis_store import RedisStore

__all__ = ["ANONYMOUS", "BaseStore", "MemoryStore", "RedisClusterStore", "RedisStore", "Snapshot", "Txn",
           "make_store", "owner_of_key"]


def make_store(settings, on_evict=None, on_lost=None, n_keys: int = 1) -> BaseStore:
    per_key = settings.max_sessions_per_key or max(1, settings.max_sessions // max(1, n_keys))
    common = dict(ttl_s=settings.ttl_s, max_sessions=settings.max_sessions, tombstone_s=settings.tombstone_s,
                  lock_timeout_s=settings.lock_timeout_s, retry_after_s=settings.retry_after_s, on_evict=on_evict,
                  on_lost=on_lost, max_sessions_per_key=per_key, max_map_nodes=settings.max_map_nodes,
                  max_lock_waiters=settings.max_lock_waiters, max_lock_waiters_per_robot=settings.max_lock_waiters_per_robot)
    if not settings.uses_redis:
        return MemoryStore(**common)
    store_class = RedisClusterStore if is_cluster_url(settings.store) else RedisStore
    return store_class(settings.store, prefix=settings.store_prefix, socket_timeout_s=settings.redis_socket_timeout_s,
                      retries=settings.redis_retries, lock_lease_s=settings.lock_lease_s,
                      allow_evicting=settings.allow_evicting_redis, **common)
