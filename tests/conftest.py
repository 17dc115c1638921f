"""Shared fixtures: a real redis-server on a free loopback port, tiny bundles, free ports."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
from pathlib import Path

import pytest

REDIS_BIN = shutil.which("redis-server") or ("/usr/bin/redis-server" if os.path.exists("/usr/bin/redis-server") else None)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class RedisServer:
    def __init__(self, workdir: Path):
        self.workdir = workdir
        self.port = free_port()
        self.proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> "RedisServer":
        self.proc = subprocess.Popen(
            [REDIS_BIN, "--port", str(self.port), "--bind", "127.0.0.1", "--dir", str(self.workdir),
             "--save", "", "--appendonly", "no", "--daemonize", "no"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        return self.wait_ready()

    def wait_ready(self, timeout: float = 10.0) -> "RedisServer":
        """Return once the server answers PING; stop it and raise after ``timeout`` seconds."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.2) as s:
                    s.sendall(b"PING\r\n")
                    if s.recv(16).startswith(b"+PONG"):
                        return self
            except OSError:
                time.sleep(0.05)
        self.stop()
        raise RuntimeError(f"redis-server did not start on port {self.port}")

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None

    def flush(self) -> None:
        import redis

        redis.Redis.from_url(self.url).flushall()


@pytest.fixture(scope="session")
def redis_server(tmp_path_factory):
    """A real redis-server on loopback; skipped only where the binary is absent and CI is not set."""
    if REDIS_BIN is None:
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail("redis-server is not installed, and CI is set: install it (apt-get install redis-server)")
        pytest.skip("redis-server not installed (apt-get install redis-server); Redis store tests skipped")
    server = RedisServer(tmp_path_factory.mktemp("redis")).start()
    yield server
    server.stop()


@pytest.fixture(scope="session")
def shared_bundle(tmp_path_factory) -> Path:
    """Tiny shared-backbone bundle whose policy picks inherit and rotations (seed 8)."""
    from tiny_bundle import make_tiny_bundle

    return make_tiny_bundle(tmp_path_factory.mktemp("bundles") / "shared", kind="shared_backbone", seed=8)


@pytest.fixture(scope="session")
def two_input_bundle(tmp_path_factory) -> Path:
    """Tiny two-input bundle whose policy picks inherit, rotate_0 and rotations (seed 8)."""
    from tiny_bundle import make_tiny_bundle

    return make_tiny_bundle(tmp_path_factory.mktemp("bundles") / "two", kind="two_input", seed=8)


@pytest.fixture(scope="session")
def gated_bundle(tmp_path_factory, shared_bundle) -> Path:
    """Tiny gated bundle with a scripted look-around head (tests/gated_fixture.py says what it does)."""
    from gated_fixture import make_tiny_gated_bundle

    return make_tiny_gated_bundle(tmp_path_factory.mktemp("bundles") / "gated", shared_bundle)


# the three-room fixture home and a real server on the tiny shared bundle (SDK, conventions and ROS 2 tests;
# a test module may define its own `home` / `server`)

@pytest.fixture(scope="module")
def home(tmp_path_factory):
    from avd_fixture import write_avd_folder
    from scenepolicy.data.avd import load_home

    root = tmp_path_factory.mktemp("homes")
    return load_home(write_avd_folder(root, n_points=9, rooms=("kitchen", "living_room", "bedroom"), image_size=16))


@pytest.fixture(scope="module")
def server(shared_bundle, tmp_path_factory):
    from test_client_support import ServerProcess

    s = ServerProcess(shared_bundle, tmp_path_factory.mktemp("logs")).start()
    yield s
    s.stop()
