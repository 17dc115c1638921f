"""The in-memory session store: one process's sessions in a dict ordered by expiry, a
``threading.Lock`` per busy robot, and the caps counted exactly under one guard."""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Iterator

from scenepolicy.service.store.base import ANONYMOUS, BaseStore, Snapshot, Txn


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

    def state_snapshot(self, robot_id: str) -> Snapshot:
        now = time.monotonic()
        with self._guard:
            self._purge(now)
            e = self._data.get(robot_id)
            if e is not None:
                return Snapshot(e.blob, False, e.session_id)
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

    def robot_ids(self) -> list[str]:
        """The robots with a live session, sorted."""
        with self._guard:
            self._purge(time.monotonic())
            return sorted(self._data)

    def count(self) -> int:
        with self._guard:
            self._purge(time.monotonic())
            return len(self._data)

    def problem(self) -> str | None:
        return None
