"""Slots shared fairly among clients: the decode and inference slots of ``ServiceCore``.

A plain semaphore serves waiters in arrival order, so one client's queue of large uploads delays
every other robot's small frame by the whole queue. Here a freed slot goes to the waiter whose
API key, then whose robot, holds the fewest slots now and has used the least slot time lately
(seconds held, halved every ``half_life_s``); arrival order breaks ties. A robot that sends small
frames waits at most for the slots in progress, whatever another client has queued.

Within a key's share, a robot waiting mid-turn (the rotated view of a node it has started) goes
before new nodes: its answer is what the robot stands still for, and each such request follows
one of the robot's own nodes, so the share among keys still holds, and among robots too (a robot
has at most one node awaiting a view).
"""

from __future__ import annotations

import contextlib
import itertools
import math
import threading
import time
from typing import Iterator

Owner = tuple[str, str]  # (API key's owner id, robot id)


class _Usage:
    """Slots held now and recent slot seconds (decayed), per key or robot."""

    def __init__(self, half_life_s: float):
        self.rate = math.log(2) / half_life_s
        self.held: dict[str, int] = {}
        self.seconds: dict[str, tuple[float, float]] = {}  # name -> (seconds, at)

    def recent(self, name: str, now: float) -> float:
        s, at = self.seconds.get(name, (0.0, now))
        return s * math.exp(-self.rate * (now - at))

    def take(self, name: str) -> None:
        self.held[name] = self.held.get(name, 0) + 1

    def give_back(self, name: str, seconds: float, now: float) -> None:
        n = self.held[name] - 1
        if n:
            self.held[name] = n
        else:
            del self.held[name]
        self.seconds[name] = (self.recent(name, now) + seconds, now)
        if len(self.seconds) > 4096:  # forget those whose use has decayed away
            self.seconds = {k: v for k, v in self.seconds.items() if k in self.held or self.recent(k, now) > 1e-3}


class FairSlots:
    def __init__(self, n: int, half_life_s: float = 10.0):
        self.free = n
        self.guard = threading.Lock()
        self.keys, self.robots = _Usage(half_life_s), _Usage(half_life_s)
        self.waiting: list[tuple[int, Owner, bool, threading.Event]] = []
        self.order = itertools.count()

    def _rank(self, waiter: tuple[int, Owner, bool, threading.Event], now: float):
        seq, (key, robot), mid_turn, _ = waiter
        return (self.keys.held.get(key, 0), self.keys.recent(key, now), not mid_turn, self.robots.held.get(robot, 0),
                self.robots.recent(robot, now), seq)

    def _take(self, owner: Owner) -> None:  # under guard
        self.keys.take(owner[0])
        self.robots.take(owner[1])

    @contextlib.contextmanager
    def slot(self, owner: Owner, mid_turn: bool = False) -> Iterator[float]:
        """Holds one slot; yields the seconds spent waiting for it (the answer's ``queued`` stage).
        ``mid_turn``: a robot's rotated view, served before new nodes within its key's share."""
        asked = time.monotonic()
        with self.guard:
            if self.free > 0 and not self.waiting:
                self.free -= 1
                self._take(owner)
                granted = None
            else:
                granted = threading.Event()
                self.waiting.append((next(self.order), owner, mid_turn, granted))
        if granted is not None:
            granted.wait()  # the releaser took the slot for this waiter
        t0 = time.monotonic()
        try:
            yield t0 - asked
        finally:
            now = time.monotonic()
            with self.guard:
                self.keys.give_back(owner[0], now - t0, now)
                self.robots.give_back(owner[1], now - t0, now)
                if self.waiting:
                    best = min(self.waiting, key=lambda w: self._rank(w, now))
                    self.waiting.remove(best)
                    self._take(best[1])
                    best[3].set()
                else:
                    self.free += 1
