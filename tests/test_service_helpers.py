"""Helpers for the service tests: deterministic test images and input search over the real models."""

from __future__ import annotations

import io
import struct
import zlib

import numpy as np
from PIL import Image


def encode(arr: np.ndarray, fmt: str = "PNG", **kw) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, fmt, **kw)
    return buf.getvalue()


def candidates(n_noise: int = 20, size: int = 40) -> list[bytes]:
    """Solid colours and noise images (PNG, lossless), always the same bytes."""
    out = []
    for v in (0, 60, 128, 200, 255):
        for c in range(4):
            a = np.full((size, size, 3), v, np.uint8)
            if c < 3:
                a[..., c] = 255 - v
            out.append(encode(a))
    rng = np.random.default_rng(0)
    for _ in range(n_noise):
        out.append(encode((rng.random((size, size, 3)) * 255 * rng.random()).astype(np.uint8)))
    return out


def png_bomb(width: int, height: int) -> bytes:
    """A valid-looking PNG header claiming width x height, with a tiny IDAT (never decodable in full)."""
    def chunk(t: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + t + data + struct.pack(">I", zlib.crc32(t + data) & 0xFFFFFFFF)
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\x00" * 1024)) + chunk(b"IEND", b"")


def find_walk(core, want: str, images: list[bytes], robot: str = "scratch-search"):
    """(first image, its view, second image) whose *second* node gets decision ``want``, found by
    running the real service core on a scratch robot (deleted after each try)."""
    view = images[-1]
    for a in images:
        for b in images:
            try:
                ans, _ = core.node(robot, a, node_id="a")
                if ans["status"] == "awaiting_view":
                    core.view(robot, "a", view)
                ans2, _ = core.node(robot, b, node_id="b")
                if ans2["decision"] == want:
                    return a, view, b
            finally:
                core.delete(robot)
    raise AssertionError(f"no pair of candidate images gives a second-node decision {want!r}")
