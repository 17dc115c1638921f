"""Helpers for the SDK and replay tests: a real ``scenepolicy serve`` process (uvicorn) on a free
loopback port with a tiny bundle, restartable on the same port. No tests here.

Use: ``from test_client_support import ServerProcess, free_port`` (``tests/`` is on sys.path).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ServerProcess:
    """``scenepolicy serve --bundle B --port P --store S`` (uvicorn) as a subprocess.

    ``env`` adds ``SCENEPOLICY_*`` settings (TTL, max sessions, keys file...). ``stop()`` ends
    it (SIGTERM, then SIGKILL); ``start()`` again reuses the port, so a client sees a restart.
    """

    def __init__(self, bundle: Path, log_dir: Path, *, store: str = "memory", port: int | None = None,
                 env: dict[str, str] | None = None, args: tuple[str, ...] = ()) -> None:
        self.bundle = Path(bundle)
        self.store = store
        self.port = port or free_port()
        self.env = dict(env or {})
        self.args = tuple(args)
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.proc: subprocess.Popen | None = None
        self.starts = 0

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def log_path(self) -> Path:
        return self.log_dir / f"server-{self.port}-{self.starts}.log"

    def log_tail(self, n: int = 4000) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-n:]
        except OSError:
            return "(no log)"

    def start(self, wait: bool = True, timeout: float = 60.0) -> "ServerProcess":
        assert self.proc is None or self.proc.poll() is not None, "already running"
        self.starts += 1
        env = dict(os.environ)
        env.setdefault("OMP_NUM_THREADS", "1")
        env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
        env.update(self.env)
        env.update({"SCENEPOLICY_BUNDLE": str(self.bundle), "SCENEPOLICY_STORE": self.store,
                    "SCENEPOLICY_HOST": "127.0.0.1", "SCENEPOLICY_PORT": str(self.port)})
        if (REPO / "service" / "cli.py").is_file():
            cmd = [sys.executable, "-m", "scenepolicy.cli", "serve", "--bundle", str(self.bundle),
                   "--host", "127.0.0.1", "--port", str(self.port), "--store", self.store, *self.args]
        else:  # before `scenepolicy serve` exists: the same app under uvicorn, settings from the environment
            cmd = [sys.executable, "-m", "uvicorn", "--factory", "scenepolicy.service.app:create_app",
                   "--host", "127.0.0.1", "--port", str(self.port), *self.args]
        log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
        log.close()
        if wait:
            self.wait_ready(timeout)
        return self

    def wait_ready(self, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode}:\n{self.log_tail()}")
            try:
                r = httpx.get(self.url + "/readyz", timeout=1.0)
                if r.status_code == 200 and r.json().get("ready") is True:
                    return
            except (httpx.HTTPError, ValueError):
                pass
            time.sleep(0.1)
        self.stop()
        raise RuntimeError(f"server not ready after {timeout} s:\n{self.log_tail()}")

    def stop(self, kill: bool = False) -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(signal.SIGKILL if kill else signal.SIGTERM)
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)

    def __enter__(self) -> "ServerProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
