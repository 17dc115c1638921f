"""The worst frames at the shipped settings inside the shipped memory limit: ``scenepolicy serve``
started in a memory cgroup whose limit is the Kubernetes manifest's (``deploy/kubernetes/
scenepolicy.yaml``, ``resources.limits.memory``), with the manifest's environment, its decode
slots derived by the server from that cgroup (``service/limits.py``). Robots send 4096x4096 RGBA
and 16-bit PNGs (the decodes with the largest peaks) from many connections at once while stalled
uploads hold the bodies' budget. The server must answer every frame (200, or 503 with Retry-After)
and never be killed for memory; its peak resident memory stays under the limit.

Needs a writable cgroup memory controller (v1 ``/sys/fs/cgroup/memory`` or v2 with ``memory`` in
``cgroup.subtree_control``): root in a container that delegates it, or CI."""

from __future__ import annotations

import os
import re
import socket
import sys
import threading
import time
import uuid
from pathlib import Path

import httpx
import pytest

import requires
from scenepolicy.clients.attack_frames import rgba_png, sixteen_bit_png

ROOT = Path(__file__).resolve().parents[1]
MANIFEST = ROOT / "deploy" / "kubernetes" / "scenepolicy.yaml"
CGROUP = Path("/sys/fs/cgroup")
UNITS = {"Ki": 1 << 10, "Mi": 1 << 20, "Gi": 1 << 30}


def manifest_memory_limit() -> int:
    text = MANIFEST.read_text()
    m = re.search(r"limits:\s*\{[^}]*memory:\s*(\d+)(Ki|Mi|Gi)", text)
    assert m, "no memory limit in the manifest"
    return int(m.group(1)) * UNITS[m.group(2)]


def manifest_env() -> dict[str, str]:
    """The manifest's SCENEPOLICY_* settings that apply on loopback (not the store, bundle, host, port, keys)."""
    out = {}
    for name, value in re.findall(r"\{name: (SCENEPOLICY_\w+|OMP_NUM_THREADS), value: \"?([^\"}]+)\"?\}", MANIFEST.read_text()):
        if name not in ("SCENEPOLICY_STORE", "SCENEPOLICY_BUNDLE", "SCENEPOLICY_KEYS_FILE", "SCENEPOLICY_HOST",
                        "SCENEPOLICY_PORT"):
            out[name] = value.strip()
    return out


class MemoryCgroup:
    """A memory cgroup of its own (v1 or v2) with ``limit`` bytes; ``enter_command`` wraps a command
    so that it runs inside."""

    def __init__(self, limit: int):
        name = f"scenepolicy-test-{uuid.uuid4().hex[:8]}"
        v1 = CGROUP / "memory"
        if (v1 / "memory.limit_in_bytes").exists():
            self.dir, self.v2 = v1 / name, False
        elif "memory" in (CGROUP / "cgroup.subtree_control").read_text().split() if (CGROUP / "cgroup.subtree_control").exists() else False:
            self.dir, self.v2 = CGROUP / name, True
        else:
            raise OSError("no memory cgroup controller")
        self.dir.mkdir()
        try:
            (self.dir / ("memory.max" if self.v2 else "memory.limit_in_bytes")).write_text(str(limit))
            if not self.v2:
                try:
                    (self.dir / "memory.memsw.limit_in_bytes").write_text(str(limit))  # no swap past it
                except OSError:
                    pass
        except OSError:
            self.dir.rmdir()
            raise

    def enter_command(self, *cmd: str) -> tuple[str, ...]:
        procs = self.dir / "cgroup.procs"
        return ("sh", "-c", f'echo $$ > {procs} && exec "$@"', "sh", *cmd)

    def oom_kills(self) -> int:
        if self.v2:
            m = re.search(r"oom_kill (\d+)", (self.dir / "memory.events").read_text())
        else:
            m = re.search(r"oom_kill (\d+)", (self.dir / "memory.oom_control").read_text())
        return int(m.group(1)) if m else 0

    def remove(self) -> None:
        for _ in range(50):
            try:
                self.dir.rmdir()
                return
            except OSError:
                time.sleep(0.1)


@pytest.fixture
def cgroup():
    try:
        cg = MemoryCgroup(manifest_memory_limit())
    except OSError as e:
        requires.missing(f"no writable memory cgroup ({e})", "run as root where the cgroup memory controller is delegated")
    yield cg
    cg.remove()


def _hwm_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return 0.0


def test_worst_frames_at_the_shipped_settings_fit_the_manifests_memory_limit(shared_bundle, serve, cgroup):
    limit = manifest_memory_limit()
    program = cgroup.enter_command(sys.executable, "-m", "scenepolicy.cli")
    env = {**manifest_env(), "SCENEPOLICY_BODY_TIMEOUT_S": "8"}
    server = serve(shared_bundle, env=env, program=program, omp_threads=None)
    pid = server.proc.pid
    assert str(pid) in (cgroup.dir / "cgroup.procs").read_text()
    frames = {"rgba": rgba_png(), "deep": sixteen_bit_png()}
    stalled = []
    for i in range(12):  # 12 x 4 MB bodies that stall: the budget (48 MiB) held by uploads
        s = socket.create_connection(("127.0.0.1", server.port), timeout=10)
        s.sendall(f"POST /v1/robots/stall-{i}/nodes HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\n"
                  f"Content-Length: {4 << 20}\r\n\r\n".encode() + b"\0" * ((4 << 20) - 1))
        stalled.append(s)
    codes: list[int] = []
    errors: list[str] = []
    lock = threading.Lock()

    def robot(i: int) -> None:
        data = frames["rgba" if i % 2 else "deep"]
        with httpx.Client(timeout=120) as c:
            for k in range(3):
                try:
                    r = c.post(f"{server.url}/v1/robots/heavy-{i}/nodes", params={"abandon_pending": "true"},
                               content=data, headers={"content-type": "image/png"})
                    with lock:
                        codes.append(r.status_code)
                    if r.status_code == 503:
                        assert r.headers.get("retry-after"), r.text
                except httpx.HTTPError as e:
                    with lock:
                        errors.append(type(e).__name__)

    threads = [threading.Thread(target=robot, args=(i,)) for i in range(16)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(300)
    for s in stalled:
        s.close()
    assert server.proc.poll() is None, "the server died: " + server.log_tail(3000)
    assert cgroup.oom_kills() == 0
    assert not errors, errors
    assert codes.count(200) >= len(codes) // 2 and set(codes) <= {200, 503}, codes
    peak = _hwm_mb(pid)
    print(f"peak RSS {peak:.0f} MiB under a {limit >> 20} MiB limit; answers {sorted(set(codes))}")
    assert peak < limit / (1 << 20)
    log = server.log_tail(500_000)
    m = re.search(r"(\d+) decodes at once", log)
    from scenepolicy.service.limits import BASE_MB, DECODE_PEAK_MB

    assert m and 1 <= int(m.group(1)) <= ((limit >> 20) - BASE_MB) // DECODE_PEAK_MB, log[-2000:]
    assert "Traceback" not in log
