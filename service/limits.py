"""What the process may use, as its container sees it: CPUs from the cgroup's CPU quota (cgroup v2
``cpu.max``, v1 ``cpu.cfs_quota_us`` / ``cpu.cfs_period_us``) and the CPUs it may run on, never
the node's core count; memory from the cgroup's limit (v2 ``memory.max``, v1
``memory.limit_in_bytes``). ``decode_slots`` sizes the decode slots from both: at most one decode
per CPU, and no more than the memory limit holds at the worst frame's peak (``DECODE_PEAK_MB``)
above the process's own footprint (``BASE_MB``)."""

from __future__ import annotations

import math
import os
from pathlib import Path

CGROUP = Path("/sys/fs/cgroup")
DECODE_PEAK_MB = 80  # the worst frame's decode (a 4096x4096 RGBA PNG: 64 MiB decoded plus the decoder's buffers)
BASE_MB = 200  # the serving process with its bundle loaded, the bodies in flight aside
UNLIMITED = 1 << 62


def _read(path: Path) -> str | None:
    try:
        return path.read_text().strip()
    except OSError:
        return None


def _own_cgroup(root: Path, controller: str) -> list[Path]:
    """The process's cgroup folders for a controller (v2: the unified one), innermost first."""
    out = []
    text = _read(Path("/proc/self/cgroup")) or ""
    for line in text.splitlines():
        parts = line.split(":", 2)
        if len(parts) != 3:
            continue
        _, controllers, rel = parts
        if controllers == "" or controller in controllers.split(","):
            base = root if controllers == "" else root / controllers
            if not base.exists() and controllers:
                base = root / controllers.split(",")[0]
            d = base / rel.lstrip("/")
            while True:
                out.append(d)
                if d == base or d.parent == d:
                    break
                d = d.parent
    out.append(root)
    return out


def cpu_quota(root: Path = CGROUP) -> float | None:
    """CPUs the cgroup's quota allows (e.g. 1.5), None when unlimited."""
    best = None
    for d in _own_cgroup(root, "cpu"):
        v2 = _read(d / "cpu.max")
        quota = period = None
        if v2:
            q, _, p = v2.partition(" ")
            if q != "max":
                quota, period = float(q), float(p or 100000)
        else:
            q, p = _read(d / "cpu.cfs_quota_us"), _read(d / "cpu.cfs_period_us")
            if q and p and int(q) > 0:
                quota, period = float(q), float(p)
        if quota and period:
            cpus = quota / period
            best = cpus if best is None else min(best, cpus)
    return best


def cpu_limit(root: Path = CGROUP) -> int:
    """Whole CPUs this process may use: its affinity, lowered to the cgroup quota (rounded up)."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    quota = cpu_quota(root)
    if quota is not None:
        n = min(n, max(1, math.ceil(quota)))
    return max(1, n)


def memory_limit_bytes(root: Path = CGROUP) -> int | None:
    """The cgroup's memory limit in bytes, None when unlimited."""
    best = None
    for d in _own_cgroup(root, "memory"):
        v = _read(d / "memory.max") or _read(d / "memory.limit_in_bytes")
        if v and v != "max":
            try:
                n = int(v)
            except ValueError:
                continue
            if 0 < n < UNLIMITED:
                best = n if best is None else min(best, n)
    return best


def decode_slots(root: Path = CGROUP) -> int:
    """Decodes at once by default: one per CPU, as many as the memory limit holds."""
    n = cpu_limit(root)
    mem = memory_limit_bytes(root)
    if mem is not None:
        n = min(n, max(1, (mem // (1 << 20) - BASE_MB) // DECODE_PEAK_MB))
    return max(1, n)
