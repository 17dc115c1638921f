"""The Redis store against a real redis-server: a save script that runs twice (the client library
re-sends it when its reply is lost: a socket timeout, Redis shutting down) leaves every node in the
map once."""

from __future__ import annotations

from scenepolicy.service.settings import Settings
from scenepolicy.service.store import make_store


def test_a_save_run_twice_appends_each_node_once(redis_server, shared_bundle):
    store = make_store(Settings(bundle=shared_bundle, store=redis_server.url, store_prefix="resent-save:"))
    try:
        records = [b'{"node": {"node_id": "a"}}', b'{"node": {"node_id": "b"}}']
        with store.transaction("robot-1") as txn:
            txn.save(b"state-1", records, ["a", "b"], session_id="s1")
            # the same script again, as redis-py's retry sends it after a lost reply
            store._save(txn, b"state-1", records, ["a", "b"], "s1", txn.owner)
        assert store._records("robot-1") == records
        with store.transaction("robot-1") as txn:  # a later node still appends
            assert txn.map_len == 2 and txn.has_node("a") and not txn.has_node("c")
            txn.save(b"state-2", [b'{"node": {"node_id": "c"}}'], ["c"])
        assert store._records("robot-1") == records + [b'{"node": {"node_id": "c"}}']
    finally:
        store.close()


def test_a_lock_taken_twice_by_one_request_is_still_its_lock(redis_server, shared_bundle):
    """The lock is taken by a script that redis-py re-sends after a lost reply; its first run may
    have taken the lock, and the re-sent run must not see the robot as busy (its own token)."""
    store = make_store(Settings(bundle=shared_bundle, store=redis_server.url, store_prefix="resent-lock:"))
    try:
        assert store._read("robot-1", "token-a") is not None
        assert store._read("robot-1", "token-a") is not None  # the same script again
        assert store._read("robot-1", "token-b") is None  # another request still waits
    finally:
        store.close()
