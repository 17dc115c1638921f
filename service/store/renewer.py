"""Renews the leases of the Redis locks one process holds, from one background thread, every third
of the lease: a crashed holder blocks its robot for at most the lease, a live one keeps the lock as
long as it works."""

from __future__ import annotations

import logging
import threading

log = logging.getLogger("scenepolicy.service")


class LockRenewer:
    """Renews the leases of the locks this process holds, every third of the lease."""

    def __init__(self, store: "RedisStore"):
        self.store = store
        self.held: dict[str, tuple[str, threading.Event]] = {}  # token -> (lock key, lost flag)
        self.guard = threading.Lock()
        self.wake = threading.Event()
        self.thread: threading.Thread | None = None
        self.stopped = False

    def add(self, key: str, token: str) -> threading.Event:
        lost = threading.Event()
        with self.guard:
            self.held[token] = (key, lost)
            if self.thread is None or not self.thread.is_alive():
                self.thread = threading.Thread(target=self._run, name="scenepolicy-lock-renewer", daemon=True)
                self.thread.start()
        return lost

    def remove(self, token: str) -> None:
        with self.guard:
            self.held.pop(token, None)

    def _run(self) -> None:
        period = max(0.05, self.store.lease_ms / 3000)
        while not self.stopped:
            self.wake.wait(period)
            with self.guard:
                items = list(self.held.items())
            for token, (key, lost) in items:
                try:
                    if not int(self.store._renew_script(keys=[key], args=[token, self.store.lease_ms])):
                        lost.set()
                except Exception as e:  # Redis unreachable or full: the lease runs out, the save then fails
                    log.warning("could not renew the lock %s: %s", key, e)
