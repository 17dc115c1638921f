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

``FairQueue`` is the same order on the event loop, in front of the worker threads: a frame request
waits there for one of ``n`` places (a coroutine, holding no thread), and only the requests with a
place run on threads (``limiter``, of the same size), where they take the decode and inference
slots above. So a client's queue of large frames holds no worker thread and never delays the side
routes (metrics, maps, health), which run on the thread pool the frames no longer use.

A request whose client went away (``Abandon``, set by the route's disconnect watch and read here
through a context variable, which the thread pool carries into the worker thread) leaves the
queue at once and never takes a slot: a decode sent and hung up costs nothing. ``granted`` and
``abandoned`` count both, for the metrics.
"""

from __future__ import annotations

import asyncio
import contextlib
import contextvars
import itertools
import math
import threading
import time
from typing import Iterator

Owner = tuple[str, str]  # (API key's owner id, robot id)


class Abandon:
    """Set once the request's client has gone: the callbacks registered by waiting slots run then."""

    def __init__(self):
        self.gone = False
        self._guard = threading.Lock()
        self._callbacks: list = []

    def set(self) -> None:
        with self._guard:
            self.gone = True
            callbacks, self._callbacks = self._callbacks, []
        for cb in callbacks:
            cb()

    def on_set(self, cb) -> None:
        with self._guard:
            if not self.gone:
                self._callbacks.append(cb)
                return
        cb()

    def forget(self, cb) -> None:
        with self._guard:
            if cb in self._callbacks:
                self._callbacks.remove(cb)


ABANDON: contextvars.ContextVar[Abandon | None] = contextvars.ContextVar("scenepolicy_abandon", default=None)


class ClientGone(Exception):
    """The request's client went away while it waited for a slot."""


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


class _Waiter:
    __slots__ = ("seq", "owner", "mid_turn", "event", "granted")

    def __init__(self, seq: int, owner: Owner, mid_turn: bool):
        self.seq, self.owner, self.mid_turn = seq, owner, mid_turn
        self.event = threading.Event()
        self.granted = False


class FairSlots:
    def __init__(self, n: int, half_life_s: float = 10.0):
        self.n = self.free = n
        self.guard = threading.Lock()
        self.keys, self.robots = _Usage(half_life_s), _Usage(half_life_s)
        self.waiting: list[_Waiter] = []
        self.order = itertools.count()
        self.granted = 0  # slots taken, in all
        self.abandoned = 0  # waiters that left the queue because their client went away

    def _rank(self, w: _Waiter, now: float):
        key, robot = w.owner
        return (self.keys.held.get(key, 0), self.keys.recent(key, now), not w.mid_turn, self.robots.held.get(robot, 0),
                self.robots.recent(robot, now), w.seq)

    def _take(self, owner: Owner) -> None:  # under guard
        self.granted += 1
        self.keys.take(owner[0])
        self.robots.take(owner[1])

    def _withdraw(self, w: _Waiter) -> None:
        with self.guard:
            if w.granted or w not in self.waiting:
                return
            self.waiting.remove(w)
            self.abandoned += 1
        w.event.set()

    @contextlib.contextmanager
    def slot(self, owner: Owner, mid_turn: bool = False) -> Iterator[float]:
        """Holds one slot; yields the seconds spent waiting for it (the answer's ``queued`` stage).
        ``mid_turn``: a robot's rotated view, served before new nodes within its key's share.
        Raises ``ClientGone`` (before taking a slot) when the request's client has gone."""
        asked = time.monotonic()
        abandon = ABANDON.get()
        with self.guard:
            if abandon is not None and abandon.gone:
                self.abandoned += 1
                raise ClientGone()
            if self.free > 0 and not self.waiting:
                self.free -= 1
                self._take(owner)
                w = None
            else:
                w = _Waiter(next(self.order), owner, mid_turn)
                self.waiting.append(w)
        if w is not None:
            withdraw = (lambda: self._withdraw(w)) if abandon is not None else None
            if withdraw is not None:
                abandon.on_set(withdraw)
            w.event.wait()  # the releaser took the slot for this waiter, or its client went away
            if withdraw is not None:
                abandon.forget(withdraw)
            if not w.granted:
                raise ClientGone()
        t0 = time.monotonic()
        try:
            yield t0 - asked
        finally:
            now = time.monotonic()
            with self.guard:
                self.keys.give_back(owner[0], now - t0, now)
                self.robots.give_back(owner[1], now - t0, now)
                if self.waiting:
                    best = min(self.waiting, key=lambda x: self._rank(x, now))
                    self.waiting.remove(best)
                    self._take(best.owner)
                    best.granted = True
                    best.event.set()
                else:
                    self.free += 1


class _Place:
    __slots__ = ("seq", "owner", "mid_turn", "future", "granted")

    def __init__(self, seq: int, owner: Owner, mid_turn: bool, future: asyncio.Future):
        self.seq, self.owner, self.mid_turn, self.future, self.granted = seq, owner, mid_turn, future, False


class FairQueue:
    """``n`` places for frame requests, given in the order of ``FairSlots`` (key, mid-turn, robot),
    on the event loop (single-threaded: no lock). ``acquire`` returns the seconds waited; a
    cancelled waiter (its client went away) leaves the queue, or gives back the place it was just
    granted. ``limiter`` runs the holders' work on threads of their own."""

    def __init__(self, n: int, half_life_s: float = 10.0):
        import anyio

        self.n = self.free = n
        self.keys, self.robots = _Usage(half_life_s), _Usage(half_life_s)
        self.waiting: list[_Place] = []
        self.order = itertools.count()
        self.granted = 0
        self.abandoned = 0
        self.limiter = anyio.CapacityLimiter(n)

    def of_robot(self, robot: str) -> int:
        """Places the robot holds and requests of it waiting here."""
        return self.robots.held.get(robot, 0) + sum(1 for w in self.waiting if w.owner[1] == robot)

    def _rank(self, w: _Place, now: float):
        key, robot = w.owner
        return (self.keys.held.get(key, 0), self.keys.recent(key, now), not w.mid_turn, self.robots.held.get(robot, 0),
                self.robots.recent(robot, now), w.seq)

    def _take(self, owner: Owner) -> None:
        self.granted += 1
        self.keys.take(owner[0])
        self.robots.take(owner[1])

    async def acquire(self, owner: Owner, mid_turn: bool = False) -> float:
        asked = time.monotonic()
        if self.free > 0 and not self.waiting:
            self.free -= 1
            self._take(owner)
            return 0.0
        w = _Place(next(self.order), owner, mid_turn, asyncio.get_running_loop().create_future())
        self.waiting.append(w)
        try:
            await w.future
        except asyncio.CancelledError:
            if w.granted:
                self.release(owner, 0.0)
            else:
                if w in self.waiting:  # release() drops a cancelled waiter it comes across
                    self.waiting.remove(w)
                self.abandoned += 1
            raise
        return time.monotonic() - asked

    def release(self, owner: Owner, seconds: float) -> None:
        now = time.monotonic()
        self.keys.give_back(owner[0], seconds, now)
        self.robots.give_back(owner[1], seconds, now)
        while self.waiting:
            best = min(self.waiting, key=lambda x: self._rank(x, now))
            self.waiting.remove(best)
            if best.future.done():  # cancelled meanwhile: its coroutine counts it
                continue
            self._take(best.owner)
            best.granted = True
            best.future.set_result(None)
            return
        self.free += 1


FRAME_PIXELS: contextvars.ContextVar[int | None] = contextvars.ContextVar("scenepolicy_frame_pixels", default=None)
SMALL_FRAME_PIXELS = 1920 * 1088  # up to a 1080p camera frame: decoded in milliseconds


class DecodeSlots:
    """``n`` decode slots, one of them (when ``n`` >= 2) kept for small frames (``FRAME_PIXELS``,
    read from the header by the route, at most ``SMALL_FRAME_PIXELS``): a small frame takes a free
    general slot when there is one, else waits for the kept one, so it never waits for another
    client's 4096x4096 decodes (hundreds of milliseconds each) to end. Larger frames use the
    general slots only. At most ``n`` decodes run at once either way."""

    def __init__(self, n: int, half_life_s: float = 10.0):
        kept = 1 if n >= 2 else 0
        self.general, self.lane = FairSlots(n - kept, half_life_s), FairSlots(kept, half_life_s) if kept else None
        self.n = n

    @property
    def granted(self) -> int:
        return self.general.granted + (self.lane.granted if self.lane else 0)

    @property
    def abandoned(self) -> int:
        return self.general.abandoned + (self.lane.abandoned if self.lane else 0)

    @property
    def waiting(self) -> list:
        return self.general.waiting + (self.lane.waiting if self.lane else [])

    def slot(self, owner: Owner, mid_turn: bool = False):
        px = FRAME_PIXELS.get()
        if self.lane is not None and px is not None and px <= SMALL_FRAME_PIXELS:
            with self.general.guard:
                general_free = self.general.free > 0 and not self.general.waiting
            return (self.general if general_free else self.lane).slot(owner, mid_turn)
        return self.general.slot(owner, mid_turn)
