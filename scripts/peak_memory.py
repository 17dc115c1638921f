"""Time and peak memory of one call, measured in this process (scripts/reliability_report.py and
tests/test_reliability.py use it)."""

from __future__ import annotations

import threading
import time
import tracemalloc
from pathlib import Path

_CLEAR_REFS = Path("/proc/self/clear_refs")
_STATUS = Path("/proc/self/status")


def _rss_kib(field: str) -> int | None:
    try:
        for line in _STATUS.read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def measure(fn, *args, **kwargs):
    """(result, seconds, peak extra MiB): the process's peak resident memory above its level at the
    start (Linux: VmHWM reset through /proc/self/clear_refs, which counts what Pillow and ONNX
    Runtime allocate too), else the tracemalloc peak (Python and numpy allocations only)."""
    reset = False
    try:
        _CLEAR_REFS.write_text("5")
        reset = _rss_kib("VmHWM") is not None
    except OSError:
        reset = False
    start = _rss_kib("VmRSS") if reset else None
    if not reset:
        tracemalloc.start()
    t0 = time.perf_counter()
    try:
        out = fn(*args, **kwargs)
    finally:
        took = time.perf_counter() - t0
        if reset:
            peak_mib = (_rss_kib("VmHWM") - start) / 1024
        else:
            peak_mib = tracemalloc.get_traced_memory()[1] / 2**20
            tracemalloc.stop()
    return out, took, peak_mib


_guard = threading.Lock()


def measure_serial(fn, *args, **kwargs):
    """``measure`` for one call at a time (the peak is process-wide)."""
    with _guard:
        return measure(fn, *args, **kwargs)
