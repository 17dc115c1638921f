"""Hostile clients for a server on loopback, bounded in count and time: idle connections (never a
byte sent), slowloris heads, and uploads that stall before their body ends. Used by
``scripts/hostile_probe.py`` (the attacks at the default caps, 20,000 idle connections),
``scripts/soak.py`` (its hostile phase) and ``tests/test_hostile_clients.py``. Standard library only.

Sockets beyond this process's open-files limit are held by child processes (``IdleFlood``), so
the count is not bounded by one process's ``ulimit -n``."""

from __future__ import annotations

import multiprocessing
import resource
import socket
import threading
import time

STALL_HEAD = ("POST /v1/robots/{robot}/nodes HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\n"
              "Content-Length: {length}\r\n\r\n")


def raise_open_files() -> int:
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard != resource.RLIM_INFINITY and hard > soft:
        resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
        soft = hard
    return soft


def rss_mb(pid: int) -> float:
    """A process's resident memory, MB (from /proc)."""
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise RuntimeError(f"process {pid}: no VmRSS in /proc")


def open_sockets(port: int, n: int, timeout: float = 5.0) -> list[socket.socket]:
    """``n`` connections to the server on loopback, nothing sent; stops early at this process's limit."""
    out = []
    for _ in range(n):
        try:
            out.append(socket.create_connection(("127.0.0.1", port), timeout=timeout))
        except OSError:  # out of descriptors or ports: hold what is open
            break
    return out


def closed_by_server(socks: list[socket.socket], wait_s: float) -> int:
    """How many of the sockets the server has closed, waiting up to ``wait_s`` in all."""
    deadline = time.monotonic() + wait_s
    closed = 0
    for s in socks:
        s.settimeout(max(0.01, deadline - time.monotonic()))
        try:
            while True:
                if not s.recv(4096):
                    closed += 1
                    break
        except (socket.timeout, TimeoutError):
            pass
        except OSError:
            closed += 1
    return closed


def close_all(socks) -> None:
    for s in socks:
        s.close()


def stalled_uploads(port: int, n: int, length: int, robot_prefix: str = "stall") -> list[socket.socket]:
    """``n`` raw-body uploads that declare ``length`` bytes and send all but the last one."""
    socks = open_sockets(port, n)
    for i, s in enumerate(socks):
        try:
            s.sendall(STALL_HEAD.format(robot=f"{robot_prefix}-{i}", length=length).encode() + b"\0" * (length - 1))
        except OSError:
            pass
    return socks


def answers(socks: list[socket.socket], wait_s: float) -> list[bytes]:
    """What each socket received until the server closed it (or ``wait_s`` in all ran out)."""
    deadline = time.monotonic() + wait_s
    out = []
    for s in socks:
        data = b""
        s.settimeout(max(0.01, deadline - time.monotonic()))
        try:
            while chunk := s.recv(65536):
                data += chunk
        except OSError:
            pass
        out.append(data)
    return out


def _hold(port: int, n: int, seconds: float, opened) -> None:
    raise_open_files()
    socks = open_sockets(port, n)
    with opened.get_lock():
        opened.value += len(socks)
    time.sleep(seconds)
    close_all(socks)


class IdleFlood:
    """``n`` idle connections held for ``seconds`` by child processes of at most ``per_process`` each."""

    def __init__(self, port: int, n: int, seconds: float, per_process: int = 8000):
        ctx = multiprocessing.get_context("fork")
        self.opened = ctx.Value("i", 0)
        counts = [per_process] * (n // per_process) + ([n % per_process] if n % per_process else [])
        self.procs = [ctx.Process(target=_hold, args=(port, k, seconds, self.opened), daemon=True) for k in counts]

    def start(self) -> "IdleFlood":
        for p in self.procs:
            p.start()
        return self

    def join(self, timeout: float | None = None) -> int:
        """Waits for the children; returns how many connections they opened."""
        for p in self.procs:
            p.join(timeout)
        return self.opened.value


class Slowloris(threading.Thread):
    """``n`` connections that send one header byte each every ``every_s`` seconds, never a whole head."""

    def __init__(self, port: int, n: int, every_s: float):
        super().__init__(daemon=True)
        self.socks = open_sockets(port, n)
        self.every_s = every_s
        self.stop = threading.Event()

    def run(self) -> None:
        line = b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Slow: " + b"a" * 4000
        for i in range(len(line)):
            if self.stop.wait(0 if i == 0 else self.every_s):
                break
            for s in self.socks:
                try:
                    s.send(line[i:i + 1])
                except OSError:
                    pass

    def end(self) -> None:
        self.stop.set()
        self.join(5)
        close_all(self.socks)


def unread_answers(port: int, n: int, path: str = "/docs/assets/swagger-ui-bundle.js") -> list[socket.socket]:
    """``n`` connections, each pipelining four GETs of a large answer with a 4 KB receive window,
    never reading (the server must drop them at its send timeout)."""
    out = []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        s.settimeout(5)
        try:
            s.connect(("127.0.0.1", port))
            s.sendall(f"GET {path} HTTP/1.1\r\nHost: x\r\n\r\n".encode() * 4)
        except OSError:
            s.close()
            continue
        out.append(s)
    return out


class Bombs(threading.Thread):
    """Sends ``body`` (a decode bomb) as a raw node again and again, one in flight: each sent, then
    hung up once answered or after 1 s; ``sent`` counts them."""

    def __init__(self, port: int, body: bytes, robot: str = "bomber", ctype: str = "image/jpeg"):
        super().__init__(daemon=True)
        self.port, self.body, self.robot, self.ctype = port, body, robot, ctype
        self.stop = threading.Event()
        self.sent = 0

    def run(self) -> None:
        head = (f"POST /v1/robots/{self.robot}/nodes HTTP/1.1\r\nHost: x\r\nContent-Type: {self.ctype}\r\n"
                f"Content-Length: {len(self.body)}\r\n\r\n").encode()
        while not self.stop.is_set():
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=10) as s:
                    s.sendall(head + self.body)
                    s.settimeout(1.0)
                    try:
                        s.recv(4096)
                    except OSError:
                        pass
                self.sent += 1
            except OSError:
                time.sleep(0.1)

    def end(self) -> int:
        self.stop.set()
        self.join(30)
        return self.sent
