"""Images to send to the service, the same bytes on every run (the tests, the soak, the hostile
probe and the reliability report use them): solid colours and noise (``candidates``), any array
or PIL image encoded (``encode``, ``png_bytes``, ``jpeg_bytes``), and a PNG whose header claims a
size it never decodes to (``png_header_claiming``) or one that inflates a thousandfold
(``png_zlib_bomb``)."""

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


def png_bytes(img: Image.Image, **kw) -> bytes:
    buf = io.BytesIO()
    img.save(buf, "PNG", **kw)
    return buf.getvalue()


def jpeg_bytes(img: Image.Image, **kw) -> bytes:
    buf = io.BytesIO()
    img.save(buf, "JPEG", **kw)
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


def png_chunk(t: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + t + data + struct.pack(">I", zlib.crc32(t + data) & 0xFFFFFFFF)


def png_header_claiming(width: int, height: int, bit_depth: int = 8, colour: int = 2) -> bytes:
    """A valid-looking PNG header claiming width x height, with a tiny IDAT (never decodable in full)."""
    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, colour, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr) + png_chunk(b"IDAT", zlib.compress(b"\x00" * 1024)) + png_chunk(b"IEND", b"")


def png_zlib_bomb(width: int, height: int) -> bytes:
    """A genuinely decodable PNG within the pixel limit whose IDAT inflates ~1000x (all zeros)."""
    raw = b"\x00" * ((width * 3 + 1) * height)
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr) + png_chunk(b"IDAT", zlib.compress(raw, 9)) + png_chunk(b"IEND", b"")
