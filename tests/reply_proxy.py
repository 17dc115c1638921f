"""A TCP proxy on loopback between the service and a real redis-server that can lose Redis's
replies while every command still reaches Redis: what a network fault or a Redis pause does to a
write whose reply never comes back. Standard library only.

- ``lose_replies_to(marker)``: a connection that sends a command containing ``marker`` (a script's
  SHA1) gets no more replies; its commands still run;
- ``blackout(seconds)``: once ``marker`` is seen, no connection gets replies for that long."""

from __future__ import annotations

import socket
import threading
import time

from scenepolicy.clients.local_server import free_port


class ReplyProxy:
    def __init__(self, target_port: int):
        self.target = target_port
        self.port = free_port()
        self.marker: bytes | None = None
        self.blackout_s = 0.0
        self.dark_until = 0.0
        self.seen = 0  # commands with the marker
        self.listener = socket.create_server(("127.0.0.1", self.port))
        self.stopped = False
        threading.Thread(target=self._accept, daemon=True).start()

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def lose_replies_to(self, marker: bytes | None, blackout_s: float = 0.0) -> None:
        self.marker, self.blackout_s, self.dark_until = marker, blackout_s, 0.0

    def _accept(self) -> None:
        while not self.stopped:
            try:
                client, _ = self.listener.accept()
            except OSError:
                return
            upstream = socket.create_connection(("127.0.0.1", self.target))
            poisoned = threading.Event()
            threading.Thread(target=self._up, args=(client, upstream, poisoned), daemon=True).start()
            threading.Thread(target=self._down, args=(upstream, client, poisoned), daemon=True).start()

    def _up(self, client: socket.socket, upstream: socket.socket, poisoned: threading.Event) -> None:
        try:
            while data := client.recv(65536):
                if self.marker is not None and self.marker in data:
                    self.seen += 1
                    poisoned.set()
                    if self.blackout_s and not self.dark_until:
                        self.dark_until = time.monotonic() + self.blackout_s
                upstream.sendall(data)
        except OSError:
            pass
        finally:
            for s in (client, upstream):
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass

    def _down(self, upstream: socket.socket, client: socket.socket, poisoned: threading.Event) -> None:
        try:
            while data := upstream.recv(65536):
                if poisoned.is_set() or time.monotonic() < self.dark_until:
                    continue  # the reply is lost; Redis ran the command
                client.sendall(data)
        except OSError:
            pass

    def close(self) -> None:
        self.stopped = True
        self.listener.close()
