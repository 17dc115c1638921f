"""Process memory settings for the service.

glibc raises its mmap threshold each time a large block is freed, after which blocks of the size
of a decoded image (tens of MB) come from per-thread arenas and stay in the process after being
freed: 16 threads decoding 4096x4096 images one or two at a time then leave ~1.2 GB resident.
Fixing the threshold at 128 KiB (``mallopt(M_MMAP_THRESHOLD)``, which also turns the dynamic
adjustment off) maps every large block on its own and returns it on free, so resident memory
follows the images being decoded now. No-op where glibc is absent."""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

log = logging.getLogger("scenepolicy.service")

M_MMAP_THRESHOLD = -3
THRESHOLD = 128 * 1024
_done = False


def bound_large_allocations() -> bool:
    global _done
    if _done:
        return True
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    _done = bool(mallopt(M_MMAP_THRESHOLD, THRESHOLD))
    if not _done:
        log.warning("mallopt(M_MMAP_THRESHOLD) failed: freed image memory may stay resident")
    return _done
