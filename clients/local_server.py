"""Local processes to talk to: a real ``scenepolicy serve`` (uvicorn) on a free loopback port,
started and waited for until ``/readyz`` says ready, and a ``redis-server`` for its sessions.

The one way the test suite (tests/conftest.py's fixtures), ``make demo`` (scripts/demo.py), the
soak (scripts/soak.py), the reliability report and the load benchmark (bench/service_load.py)
start them. Standard library only: no torch, no httpx, nothing of the service imported (the
server runs in its own interpreter, ``python -m scenepolicy.cli serve``).

    with ServerProcess("models/default", log_dir="runs/logs") as server:
        print(server.url)        # http://127.0.0.1:<free port>, ready

``stop()`` ends a server (SIGTERM, or SIGKILL with ``kill=True``) and ``start()`` brings it back on
the same port, so a client sees a restart; the same holds for ``RedisServer``.
"""

from __future__ import annotations

import http.client
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

# readiness probes go straight to loopback, never through a proxy from the environment
_DIRECT = urllib.request.build_opener(urllib.request.ProxyHandler({}))


def free_port() -> int:
    """A TCP port nothing listens on at the moment (loopback)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _end(proc: subprocess.Popen | None, kill: bool = False, wait: float = 10.0) -> None:
    """SIGTERM (or SIGKILL) and wait; SIGKILL after ``wait`` seconds."""
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(signal.SIGKILL if kill else signal.SIGTERM)
    try:
        proc.wait(wait)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(wait)


class ServerProcess:
    """``scenepolicy serve --bundle B --host 127.0.0.1 --port P --store S [args]`` as a subprocess.

    ``env`` adds environment settings (``SCENEPOLICY_TTL_S``, ``SCENEPOLICY_KEYS_FILE``...) to this
    process's environment; ``omp_threads`` is the server's ``OMP_NUM_THREADS`` where neither sets
    it (None: left unset); ``args`` adds flags; ``program`` is the command that runs ``scenepolicy``
    (default this interpreter's ``python -m scenepolicy.cli``; e.g. another environment's
    ``bin/scenepolicy``). With a
    ``log_dir`` the server's output goes to ``log_dir/server-<port>-<start>.log`` (``log_tail()``
    reads it), without one to this process's stdout and stderr.
    """

    def __init__(self, bundle: str | Path, log_dir: str | Path | None = None, *, store: str = "memory",
                 port: int | None = None, env: dict[str, str] | None = None, args: tuple[str, ...] = (),
                 omp_threads: int | None = 1, ready_timeout: float = 60.0,
                 program: tuple[str, ...] = (sys.executable, "-m", "scenepolicy.cli")) -> None:
        self.bundle = Path(bundle).resolve()
        self.program = tuple(program)
        self.store = store
        self.port = port or free_port()
        self.env = dict(env or {})
        self.args = tuple(args)
        self.omp_threads = omp_threads
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.ready_timeout = ready_timeout
        self.proc: subprocess.Popen | None = None
        self.starts = 0

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def command(self) -> list[str]:
        return [*self.program, "serve", "--bundle", str(self.bundle),
                "--host", "127.0.0.1", "--port", str(self.port), "--store", self.store, *self.args]

    @property
    def log_path(self) -> Path | None:
        return self.log_dir / f"server-{self.port}-{self.starts}.log" if self.log_dir is not None else None

    def log_tail(self, n: int = 4000) -> str:
        if self.log_path is None:
            return "(the server's output went to this process's stdout and stderr)"
        try:
            return self.log_path.read_text(errors="replace")[-n:]
        except OSError:
            return "(no log)"

    def start(self, wait: bool = True, timeout: float | None = None) -> "ServerProcess":
        """Start the server; with ``wait``, return once ``/readyz`` answers ready (else stop it and
        raise RuntimeError with the log's tail)."""
        if self.proc is not None and self.proc.poll() is None:
            raise RuntimeError(f"the server on port {self.port} is already running")
        self.starts += 1
        env = {**os.environ, **self.env}
        if self.omp_threads is not None:
            env.setdefault("OMP_NUM_THREADS", str(self.omp_threads))
        if self.log_path is None:
            self.proc = subprocess.Popen(self.command, env=env)
        else:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            with open(self.log_path, "wb") as log:
                self.proc = subprocess.Popen(self.command, env=env, stdout=log, stderr=subprocess.STDOUT)
        if wait:
            self.wait_ready(self.ready_timeout if timeout is None else timeout)
        return self

    def ready(self) -> bool:
        """Whether ``/readyz`` answers 200 with ``"ready": true`` now."""
        try:
            with _DIRECT.open(self.url + "/readyz", timeout=2.0) as r:
                return r.status == 200 and json.loads(r.read()).get("ready") is True
        except (OSError, http.client.HTTPException, ValueError):  # refused, reset, timed out, 503, not JSON
            return False

    def wait_ready(self, timeout: float = 60.0) -> "ServerProcess":
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"scenepolicy serve exited with status {self.proc.returncode} before it was "
                                   f"ready:\n{self.log_tail()}")
            if self.ready():
                return self
            time.sleep(0.1)
        self.stop()
        raise RuntimeError(f"scenepolicy serve on port {self.port} not ready after {timeout:.0f} s:\n{self.log_tail()}")

    def stop(self, kill: bool = False) -> None:
        """SIGTERM (uvicorn drains and exits) or, with ``kill``, SIGKILL; waits for the exit."""
        _end(self.proc, kill)

    def __enter__(self) -> "ServerProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def redis_binary() -> str | None:
    """The redis-server executable on PATH (or /usr/bin/redis-server), None when not installed."""
    return shutil.which("redis-server") or ("/usr/bin/redis-server" if os.path.exists("/usr/bin/redis-server") else None)


class RedisServer:
    """``redis-server`` on loopback with its files in ``workdir``; with ``aof``, append-only
    persistence (fsync on every write), so a restart keeps the data. ``args`` adds options
    (``("--maxmemory", "4mb", "--maxmemory-policy", "noeviction")``)."""

    def __init__(self, workdir: str | Path, *, aof: bool = False, port: int | None = None,
                 args: tuple[str, ...] = ()) -> None:
        self.workdir = Path(workdir)
        self.aof = aof
        self.port = port or free_port()
        self.args = tuple(args)
        self.proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self, timeout: float = 10.0) -> "RedisServer":
        binary = redis_binary()
        if binary is None:
            raise RuntimeError("redis-server is not installed (apt-get install redis-server)")
        self.workdir.mkdir(parents=True, exist_ok=True)
        args = [binary, "--port", str(self.port), "--bind", "127.0.0.1", "--dir", str(self.workdir), "--save", "",
                "--appendonly", "yes" if self.aof else "no", "--daemonize", "no"]
        if self.aof:
            args += ["--appendfsync", "always"]
        args += self.args
        self.proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return self.wait_ready(timeout)

    def _command(self, line: bytes, timeout: float = 2.0) -> bytes:
        with socket.create_connection(("127.0.0.1", self.port), timeout=timeout) as s:
            s.sendall(line + b"\r\n")
            return s.recv(64)

    def wait_ready(self, timeout: float = 10.0) -> "RedisServer":
        """Return once the server answers PING; stop it and raise after ``timeout`` seconds."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                if self._command(b"PING", timeout=0.2).startswith(b"+PONG"):
                    return self
            except OSError:
                time.sleep(0.05)
        self.stop()
        raise RuntimeError(f"redis-server did not start on port {self.port}")

    def flush(self) -> None:
        """Delete every key (FLUSHALL)."""
        if not self._command(b"FLUSHALL").startswith(b"+OK"):
            raise RuntimeError(f"redis-server on port {self.port} refused FLUSHALL")

    def kill(self) -> None:
        """SIGKILL: gone without saving, as in a crash."""
        _end(self.proc, kill=True, wait=5.0)

    def stop(self) -> None:
        _end(self.proc, wait=5.0)
        self.proc = None

    def __enter__(self) -> "RedisServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
