"""Images that cost far more to decode than their bytes suggest, built here from Pillow's own
output: a progressive JPEG whose last scan is repeated (each scan is a pass over the whole image),
a flood of empty COM markers, a JPEG or PNG whose header names dimensions over the cap, and a
4096x4096 RGBA PNG (the decode with the largest peak), and a 4096x4096 PNG small to send and slow
to decode. The hostile probe, the soak and the tests send them."""

from __future__ import annotations

import io
import re
import struct
import zlib

import numpy as np
from PIL import Image

_SOS = re.compile(rb"\xff\xda")


def _scans(data: bytes) -> list[tuple[int, int]]:
    """(start, end) of each SOS segment with its entropy-coded data."""
    out, pos = [], 2
    while True:
        m = _SOS.search(data, pos)
        if m is None:
            return out
        start = m.start()
        length = struct.unpack_from(">H", data, start + 2)[0]
        end = re.compile(rb"\xff[^\x00\xd0-\xd7]").search(data, start + 2 + length).start()
        out.append((start, end))
        pos = end


def many_scan_jpeg(scans: int, size: int = 4096) -> bytes:
    """A grey ``size`` x ``size`` progressive JPEG with its last scan repeated up to ``scans`` scans
    (about 33 bytes a scan)."""
    buf = io.BytesIO()
    Image.new("L", (size, size), 0).save(buf, "JPEG", progressive=True, quality=50)
    data = buf.getvalue()
    found = _scans(data)
    start, end = found[-1]
    extra = max(0, scans - len(found))
    return data[:end] + data[start:end] * extra + data[end:]


def com_flood(total_bytes: int) -> bytes:
    """SOI, empty COM markers (4 bytes each) filling ``total_bytes``, then a small real JPEG's markers."""
    buf = io.BytesIO()
    Image.new("RGB", (8, 8), (10, 20, 30)).save(buf, "JPEG")
    small = buf.getvalue()
    n = max(0, (total_bytes - len(small)) // 4)
    return small[:2] + b"\xff\xfe\x00\x02" * n + small[2:]


def oversized_jpeg_header(w: int, h: int) -> bytes:
    """A small real JPEG whose SOF names ``w`` x ``h``."""
    buf = io.BytesIO()
    Image.new("RGB", (16, 16), (1, 2, 3)).save(buf, "JPEG")
    data = bytearray(buf.getvalue())
    i = data.index(b"\xff\xc0")
    struct.pack_into(">HH", data, i + 5, h, w)
    return bytes(data)


def oversized_png_header(w: int, h: int) -> bytes:
    """A PNG signature and IHDR naming ``w`` x ``h``, then one small IDAT and IEND."""
    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")


def rgba_png(size: int = 4096) -> bytes:
    """A ``size`` x ``size`` RGBA PNG of about 70 KB (stripes): 64 MiB once decoded."""
    a = np.zeros((size, size, 4), np.uint8)
    a[::64] = 200
    a[:, :, 3] = 255
    a[1::64, :, 3] = 0
    buf = io.BytesIO()
    Image.fromarray(a, "RGBA").save(buf, "PNG")
    return buf.getvalue()


def sixteen_bit_png(size: int = 4096) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(np.full((size, size), 40000, np.uint16)).save(buf, "PNG")
    return buf.getvalue()


def large_png() -> bytes:
    """A 4096x4096 PNG of about 50 KB: small to send, about half a second to decode here."""
    a = np.zeros((4096, 4096, 3), np.uint8)
    a[::64] = 200
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, "PNG")
    return buf.getvalue()
