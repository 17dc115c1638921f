"""Shared fixtures: real servers on free loopback ports (``scenepolicy serve`` and redis-server,
both started by ``scenepolicy.clients.local_server``, the one place that starts them), tiny bundles,
the three-room fixture home.

- ``serve(bundle, store=..., env=..., args=..., wait=True)``: a ``ServerProcess`` started for one
  test (ready unless ``wait=False``), stopped after it; ``stop()`` / ``start()`` restart it on its port.
- ``server``: one server on the tiny shared bundle for a test module.
- ``redis_server``: one redis-server for the session (``flush()`` between uses).
A module-scoped server on another bundle is ``with ServerProcess(bundle, log_dir, ...) as s: yield s``.

A test that needs what a machine may lack skips outside CI and fails under CI (tests/requires.py);
the run ends with one line that counts the skipped tests by reason.
"""

from __future__ import annotations

from pathlib import Path

import pytest

import requires
from skip_summary import pytest_unconfigure  # noqa: F401  (the run's last line: skips by reason)
from scenepolicy.clients.local_server import RedisServer, ServerProcess, redis_binary

REDIS_HOW = "apt-get install redis-server; .ci/run installs it"


@pytest.fixture(scope="session")
def redis_server(tmp_path_factory):
    """A real redis-server on loopback (skipped where the binary is absent, a failure under CI)."""
    need_redis_binary()
    with RedisServer(tmp_path_factory.mktemp("redis")) as server:
        yield server


@pytest.fixture
def need_redis():
    """For a test that starts its own redis-server: skipped where none is installed, a failure under CI."""
    need_redis_binary()


def need_redis_binary() -> None:
    if redis_binary() is None:
        requires.missing("redis-server not installed", REDIS_HOW)


@pytest.fixture
def serve(tmp_path_factory):
    """Start ``scenepolicy serve`` processes for one test; every one is stopped after it."""
    started: list[ServerProcess] = []

    def start(bundle: Path, *, wait: bool = True, **kwargs) -> ServerProcess:
        server = ServerProcess(bundle, tmp_path_factory.mktemp("serve-logs"), **kwargs)
        started.append(server)
        return server.start(wait=wait)

    yield start
    for server in started:
        server.stop()


@pytest.fixture(scope="session")
def shared_bundle(tmp_path_factory) -> Path:
    """Tiny shared-backbone bundle whose policy picks inherit and rotations (seed 8)."""
    from scenepolicy.export.tiny_bundle import make_tiny_bundle

    return make_tiny_bundle(tmp_path_factory.mktemp("bundles") / "shared", kind="shared_backbone", seed=8)


@pytest.fixture(scope="session")
def two_input_bundle(tmp_path_factory) -> Path:
    """Tiny two-input bundle whose policy picks inherit, rotate_0 and rotations (seed 8)."""
    from scenepolicy.export.tiny_bundle import make_tiny_bundle

    return make_tiny_bundle(tmp_path_factory.mktemp("bundles") / "two", kind="two_input", seed=8)


@pytest.fixture(scope="session")
def gated_bundle(tmp_path_factory, shared_bundle) -> Path:
    """Tiny gated bundle with a scripted look-around head (tests/gated_fixture.py says what it does)."""
    from gated_fixture import make_tiny_gated_bundle

    return make_tiny_gated_bundle(tmp_path_factory.mktemp("bundles") / "gated", shared_bundle)


# the three-room fixture home and a real server on the tiny shared bundle (SDK, conventions, ROS 2 and
# fleet-load tests; a test module may define its own `home` / `server`)

@pytest.fixture(scope="module")
def home(tmp_path_factory):
    from avd_fixture import write_avd_folder
    from scenepolicy.data.avd import load_home

    root = tmp_path_factory.mktemp("homes")
    return load_home(write_avd_folder(root, n_points=9, rooms=("kitchen", "living_room", "bedroom"), image_size=16))


@pytest.fixture(scope="module")
def server(shared_bundle, tmp_path_factory):
    with ServerProcess(shared_bundle, tmp_path_factory.mktemp("logs")) as s:
        yield s
