"""The decode and inference slots (service/fairshare.py): who gets a freed slot."""

from __future__ import annotations

import threading
import time

from scenepolicy.service.fairshare import FairSlots


def _served_order(slots: FairSlots, waiters: list[tuple[tuple[str, str], bool]]) -> list[int]:
    """Holds the only slot, queues ``waiters`` (owner, mid_turn) in that order, then frees it: the
    order in which they got it."""
    order: list[int] = []
    lock = threading.Lock()

    def wait(i: int, owner, mid_turn: bool) -> None:
        with slots.slot(owner, mid_turn=mid_turn):
            with lock:
                order.append(i)

    with slots.slot(("holder", "holder")) as waited:
        assert waited < 0.5  # a free slot is taken at once
        threads = []
        for i, (owner, mid_turn) in enumerate(waiters):
            t = threading.Thread(target=wait, args=(i, owner, mid_turn))
            t.start()
            threads.append(t)
            while len(slots.waiting) < i + 1:  # queued in this order
                time.sleep(0.001)
    for t in threads:
        t.join(5)
    return order


def test_a_robot_mid_turn_goes_before_new_nodes():
    key = "fleet"
    order = _served_order(FairSlots(1), [((key, "a"), False), ((key, "b"), False), ((key, "c"), True)])
    assert order[0] == 2, order


def test_the_share_among_keys_holds_before_a_turn():
    """A key that holds slot time recently waits behind another key's new node, even mid-turn."""
    slots = FairSlots(1)
    with slots.slot(("busy", "r0")):
        time.sleep(0.05)  # the key "busy" has used slot time lately
    order = _served_order(slots, [(("busy", "r1"), True), (("quiet", "q1"), False)])
    assert order == [1, 0], order


def test_the_share_among_robots_holds_among_new_nodes():
    slots = FairSlots(1)
    with slots.slot(("k", "greedy")):
        time.sleep(0.05)
    order = _served_order(slots, [(("k", "greedy"), False), (("k", "other"), False)])
    assert order == [1, 0], order


def test_the_wait_is_measured():
    slots = FairSlots(1)
    got: list[float] = []

    def later() -> None:
        with slots.slot(("k", "b")) as waited:
            got.append(waited)

    with slots.slot(("k", "a")):
        t = threading.Thread(target=later)
        t.start()
        time.sleep(0.1)
    t.join(5)
    assert got and got[0] >= 0.09, got


def test_a_waiter_whose_client_went_away_leaves_the_queue_and_takes_no_slot():
    import contextvars

    from scenepolicy.service.fairshare import ABANDON, Abandon, ClientGone

    slots = FairSlots(1)
    gone, outcome = Abandon(), []

    def wait() -> None:
        ABANDON.set(gone)
        try:
            with slots.slot(("k", "gone")):
                outcome.append("slot")
        except ClientGone:
            outcome.append("left")

    with slots.slot(("k", "holder")):
        t = threading.Thread(target=contextvars.copy_context().run, args=(wait,))
        t.start()
        while not slots.waiting:
            time.sleep(0.001)
        gone.set()
        t.join(5)
        assert outcome == ["left"] and not slots.waiting  # it left while the slot was still held
    assert (slots.granted, slots.abandoned, slots.free) == (1, 1, 1)
    token = ABANDON.set(gone)  # a request already abandoned never queues
    try:
        with slots.slot(("k", "late")):
            outcome.append("slot")
    except ClientGone:
        outcome.append("left")
    finally:
        ABANDON.reset(token)  # this thread's context is every later test's
    assert outcome == ["left", "left"] and slots.granted == 1


def test_the_fair_queue_gives_places_in_order_and_survives_cancelled_waiters():
    import asyncio

    from scenepolicy.service.fairshare import FairQueue

    async def main():
        q = FairQueue(1)
        assert await q.acquire(("k", "holder")) == 0.0
        order = []

        async def wait(name, owner, mid_turn=False):
            await q.acquire(owner, mid_turn)
            order.append(name)
            q.release(owner, 0.01)

        a = asyncio.ensure_future(wait("a", ("fleet", "a")))
        b = asyncio.ensure_future(wait("b", ("fleet", "b"), mid_turn=True))
        gone = asyncio.ensure_future(wait("gone", ("other", "gone")))
        c = asyncio.ensure_future(wait("c", ("other", "c")))
        await asyncio.sleep(0)
        gone.cancel()  # its client went away; the release below comes across it before it ran
        q.release(("k", "holder"), 0.01)
        await asyncio.gather(a, b, c)
        assert gone.cancelled()
        # keys alike at first: the robot mid-turn; then the key that used less lately (other), then fleet's new node
        assert order == ["b", "c", "a"], order
        assert (q.free, q.abandoned, len(q.waiting)) == (1, 1, 0)

    asyncio.run(main())
