"""A robot's session as the store keeps it: the state (previous node's memory, belief, pending node,
recent answers, counters) in one record whose size does not depend on the map, and the map as
appended node records.

``StoredSession`` is the node step's ``SessionState`` (``service.state``) with ``nodes`` replaced by
``StoredMap``: the node step appends to it and asks for its length and ids as before, but the nodes
already stored stay in the store (their ids are looked up there one at a time); only the nodes a
request adds are written, each as one ``MapRecord`` ``{"node": ..., "edge": ...}`` (the edge from
the previous node of its path, or null). Trimming past ``max_map_nodes`` happens in the store
(oldest records first), and a read drops the edges whose source was trimmed: the whole map cut to
its last ``max_map_nodes`` nodes (tests/test_reliability.py holds the two equal).
"""

from __future__ import annotations

from typing import Iterator

from scenepolicy.service.state import MapRecord, NodeRecord, SessionState


class StoredMap:
    """``state.nodes`` over a store transaction: stored length and ids via ``txn``, new nodes here."""

    def __init__(self, txn):
        self.txn = txn
        self.new: list[NodeRecord] = []

    def append(self, node: NodeRecord) -> None:
        self.new.append(node)

    def __len__(self) -> int:
        return self.txn.map_len + len(self.new)

    def __iter__(self) -> Iterator[NodeRecord]:  # reads the whole stored map: only error paths and deletes use it
        for rec in self.txn.map_records():
            yield MapRecord.model_validate_json(rec).node
        yield from self.new

    def __getitem__(self, i):
        return list(self)[i]

    def __bool__(self) -> bool:
        return len(self) > 0


class _Ids:
    def __init__(self, state: "StoredSession"):
        self.state = state

    def __contains__(self, node_id: str) -> bool:
        s = self.state
        if s.pending is not None and s.pending.node_id == node_id:
            return True
        if any(n.node_id == node_id for n in s.nodes.new):
            return True
        return s.nodes.txn.has_node(node_id)


class StoredSession(SessionState):
    def node_ids(self):
        if isinstance(self.nodes, StoredMap):
            return _Ids(self)
        return super().node_ids()


def load(txn) -> StoredSession:
    """The session of an open transaction (``txn.blob`` set)."""
    state = StoredSession.from_bytes(txn.blob)
    if txn.legacy:  # a state written with the whole map inside: its nodes are written as records on save
        m = StoredMap(txn)
        edges = {e.target: e for e in state.edges}
        m.new = list(state.nodes)
        state.nodes, state.edges = m, list(edges.values())
        return state
    state.nodes, state.edges = StoredMap(txn), []
    return state


def new_session(txn, robot_id: str, now: float) -> StoredSession:
    state = StoredSession(robot_id=robot_id, created_at=now, updated_at=now)
    state.nodes = StoredMap(txn)
    return state


def pack(state: SessionState) -> tuple[bytes, list[bytes], list[str]]:
    """(state record without the map, the new node records, their node ids)."""
    nodes, edges = state.nodes, state.edges
    new_nodes = nodes.new if isinstance(nodes, StoredMap) else list(nodes)
    state.nodes, state.edges = [], []
    try:
        blob = SessionState.to_bytes(state)
    finally:
        state.nodes, state.edges = nodes, edges
    by_target = {e.target: e for e in edges}
    records = [MapRecord(node=n, edge=by_target.get(n.node_id)).model_dump_json(exclude_unset=True).encode()
               for n in new_nodes]
    return blob, records, [n.node_id for n in new_nodes]


def full_state(blob: bytes, records: list[bytes], legacy: bool = False) -> SessionState:
    """A plain SessionState with the whole map, for reading the map."""
    state = SessionState.from_bytes(blob)
    if legacy:
        return state
    nodes, edges = [], []
    for rec in records:
        r = MapRecord.model_validate_json(rec)
        nodes.append(r.node)
        if r.edge is not None:
            edges.append(r.edge)
    ids = {n.node_id for n in nodes}
    state.nodes = nodes
    state.edges = [e for e in edges if e.source in ids and e.target in ids]
    return state
