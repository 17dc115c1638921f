"""One read of a robot's keys (``redis_scripts.READ``): its state hash, tombstone, map records, the
older layout's state (a state with the whole map inside, read and converted on the next save), the
epoch, and whether the keys agree with each other."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class RobotRead:
    """What ``redis_scripts.READ`` found for one robot."""

    state: dict
    seen: bytes
    records: list
    legacy: bytes | None
    epoch: bytes | None
    map_len: int
    index_len: int

    @classmethod
    def of(cls, reply) -> "RobotRead":
        _, h, seen, records, legacy, epoch, map_len, index_len = reply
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
