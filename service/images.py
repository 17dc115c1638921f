"""Image bytes -> RGB PIL image, by content (JPEG or PNG magic), with limits checked before the
pixels are decoded: at most ``max_width`` x ``max_height``, decompression bombs refused, EXIF
orientation applied, grey / palette / RGBA / CMYK / 16-bit converted to 8-bit RGB. A 16-bit image
is converted a band of rows at a time (``deep_to_l``), so its cost is the decoded image itself
plus a few rows. How many decodes run at once is capped by the caller (``service.core``).

Before Pillow sees the bytes, ``check_structure`` walks the file's segments (JPEG markers, PNG
chunks) with a few C-level searches, no pixel decoded: dimensions over the cap are refused from
the header (413 ``image_too_large``), and a structure no camera writes is refused with 422
``image_too_complex``: more JPEG scans than ``max_jpeg_scans`` (each scan of a progressive JPEG
is a pass over the whole image: 8,000 scans of 39 bytes each are minutes of CPU), a flood of
markers or metadata (Pillow reads each marker in Python), or a flood of PNG chunks. A decode's
cost is then bounded by its pixels times its scans.

A frame far larger than the crop the models read (``draft_to``) is shrunk right after the decode
(JPEG: Pillow's draft mode in the DCT; PNG: ``Image.reduce``, a box filter, to no less than twice
the crop), before any mode conversion, so the conversions (alpha over white, 16-bit to 8-bit)
work on the small image: the peak is the decoded frame once, not four full-size copies."""

from __future__ import annotations

import io
import re
import struct
import warnings

import numpy as np
from PIL import Image, ImageOps

from scenepolicy.service.schemas import ApiError

JPEG_MAGIC = b"\xff\xd8\xff"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def sniff(data: bytes) -> str | None:
    if data.startswith(JPEG_MAGIC):
        return "JPEG"
    if data.startswith(PNG_MAGIC):
        return "PNG"
    return None


MAX_JPEG_SCANS = 32  # libjpeg's progressive mode writes 10 (colour) or 6 (grey) scans; a baseline JPEG has 1
MAX_JPEG_SEGMENTS = 512  # markers other than scans: APPn, COM, DQT, DHT, DRI, SOF...
MAX_METADATA_BYTES = 1 << 20  # APPn and COM bytes together (EXIF is at most 64 KiB, ICC profiles a few hundred KiB)
MAX_PNG_CHUNKS = 8192  # an 8 MB PNG in libpng's 8 KiB IDAT chunks has about 1,000
MAX_PNG_ANCILLARY = 256  # chunks other than IDAT/fdAT/fcTL

# the next marker of a JPEG: 0xFF (fill bytes allowed) then a byte that is neither 0x00 (a stuffed 0xFF
# of entropy-coded data) nor 0xFF; inside a scan RST0-7 belong to the scan's data too
_MARKER = re.compile(rb"\xff+([^\x00\xff])")
_MARKER_AFTER_SCAN = re.compile(rb"\xff+([^\x00\xff\xd0-\xd7])")
_STANDALONE = {0x01, *range(0xD0, 0xD8)}  # TEM, RST0-7: no length field
_SOF = {*range(0xC0, 0xD0)} - {0xC4, 0xC8, 0xCC}


def _too_complex(detail: str) -> ApiError:
    return ApiError("image_too_complex", detail)


def _too_large(w: int, h: int, max_width: int, max_height: int) -> ApiError:
    return ApiError("image_too_large", f"image is {w}x{h}; the limit is {max_width}x{max_height}")


def check_jpeg(data: bytes, max_width: int, max_height: int, max_scans: int = MAX_JPEG_SCANS) -> None:
    """Walks a JPEG's markers (``data`` starts with SOI); refuses what a decode must not start on.
    A malformed structure is left to the decoder, which answers it as ``image_corrupt``."""
    pos, n = 2, len(data)
    scans = segments = meta = 0
    while pos < n:
        m = _MARKER.search(data, pos)
        if m is None:
            return
        marker, pos = m.group(1)[0], m.end()
        if marker == 0xD9:  # EOI: the decoder stops here
            return
        if marker in _STANDALONE or marker == 0xD8:
            continue
        if pos + 2 > n:
            return
        length = struct.unpack_from(">H", data, pos)[0]
        if length < 2:
            return
        body, end = pos + 2, pos + length
        if marker == 0xDA:
            scans += 1
            if scans > max_scans:
                raise _too_complex(f"JPEG with more than {max_scans} scans (progressive JPEGs from cameras have about 10); "
                                   "each scan is a pass over the whole image")
            m = _MARKER_AFTER_SCAN.search(data, end)
            if m is None:
                return
            pos = m.start()
            continue
        segments += 1
        if segments > MAX_JPEG_SEGMENTS:
            raise _too_complex(f"JPEG with more than {MAX_JPEG_SEGMENTS} markers before its end: a marker flood")
        if 0xE0 <= marker <= 0xEF or marker == 0xFE:  # APPn, COM
            meta += length
            if meta > MAX_METADATA_BYTES:
                raise _too_complex(f"JPEG with more than {MAX_METADATA_BYTES} bytes of APPn/COM metadata")
        elif marker in _SOF and body + 5 <= n:
            h, w = struct.unpack_from(">HH", data, body + 1)
            if w > max_width or h > max_height:
                raise _too_large(w, h, max_width, max_height)
        pos = end


def check_png(data: bytes, max_width: int, max_height: int) -> None:
    """Reads a PNG's IHDR and walks its chunk headers (lengths only, no CRC or data read)."""
    if len(data) >= 24 and data[12:16] == b"IHDR":
        w, h = struct.unpack_from(">II", data, 16)
        if w > max_width or h > max_height:
            raise _too_large(w, h, max_width, max_height)
    pos, n, chunks, ancillary = 8, len(data), 0, 0
    while pos + 8 <= n:
        length, kind = struct.unpack_from(">I4s", data, pos)
        chunks += 1
        if chunks > MAX_PNG_CHUNKS:
            raise _too_complex(f"PNG with more than {MAX_PNG_CHUNKS} chunks: a chunk flood")
        if kind == b"IEND":
            return
        if kind not in (b"IDAT", b"fdAT", b"fcTL"):
            ancillary += 1
            if ancillary > MAX_PNG_ANCILLARY:
                raise _too_complex(f"PNG with more than {MAX_PNG_ANCILLARY} ancillary chunks: a chunk flood")
        pos += 12 + length


def pixels(data: bytes) -> int | None:
    """Width x height from the header (PNG's IHDR, a JPEG's first SOF), None when not found; no
    decode, and a JPEG's markers are walked only up to its SOF."""
    if data.startswith(PNG_MAGIC) and len(data) >= 24 and data[12:16] == b"IHDR":
        w, h = struct.unpack_from(">II", data, 16)
        return w * h
    if not data.startswith(JPEG_MAGIC):
        return None
    pos, n = 2, len(data)
    for _ in range(MAX_JPEG_SEGMENTS):
        m = _MARKER.search(data, pos)
        if m is None or pos + 2 > n:
            return None
        marker, pos = m.group(1)[0], m.end()
        if marker in _STANDALONE or marker == 0xD8:
            continue
        if marker in (0xD9, 0xDA) or pos + 2 > n:
            return None
        if marker in _SOF and pos + 7 <= n:
            h, w = struct.unpack_from(">HH", data, pos + 3)
            return w * h
        pos += struct.unpack_from(">H", data, pos)[0]
    return None


def check_structure(data: bytes, max_width: int = 4096, max_height: int = 4096, max_scans: int = MAX_JPEG_SCANS) -> str:
    """The image's format (``JPEG`` / ``PNG``), once its structure passed the checks above."""
    if not data:
        raise ApiError("missing_image", "the image is empty")
    fmt = sniff(data)
    if fmt is None:
        raise ApiError("unsupported_image_type", "the bytes are neither JPEG nor PNG (type is read from the content)")
    if fmt == "JPEG":
        check_jpeg(data, max_width, max_height, max_scans)
    else:
        check_png(data, max_width, max_height)
    return fmt


def _shrink(img: Image.Image, draft_to: tuple[int, int]) -> Image.Image:
    """A decoded frame at least four times the crop on both sides, reduced by a whole factor (box
    filter) to no less than twice it; the full-size frame is freed by the caller. 16-bit grey is
    taken to 8-bit first, a band of rows at a time (``deep_to_l``)."""
    w, h = img.size
    k = min(w // (2 * draft_to[0]), h // (2 * draft_to[1]))
    if k < 2:
        return img
    if img.mode in ("I;16", "I;16B", "I;16L", "I"):
        img = Image.fromarray(deep_to_l(img), "L")
    elif img.mode == "P":
        img = img.convert("RGBA" if "transparency" in img.info else "RGB")
    elif img.mode == "1":
        img = img.convert("L")
    return img.reduce(k)


def decode(data: bytes, max_width: int = 4096, max_height: int = 4096, draft_to: tuple[int, int] | None = None,
           max_scans: int = MAX_JPEG_SCANS) -> Image.Image:
    """The image, RGB. ``draft_to`` (w, h): a JPEG of at least twice that size is decoded at a
    reduced scale (Pillow's draft mode: 1/2, 1/4 or 1/8 in the DCT) that still covers it, and a
    PNG of at least four times that size is reduced after its decode, since only a crop of that
    size is kept."""
    fmt = check_structure(data, max_width, max_height, max_scans)
    max_pixels = max_width * max_height
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            img = Image.open(io.BytesIO(data), formats=[fmt])
            w, h = img.size
            if w > max_width or h > max_height or w * h > max_pixels:
                raise ApiError("image_too_large", f"image is {w}x{h}; the limit is {max_width}x{max_height}")
            if w < 1 or h < 1:
                raise ApiError("image_corrupt", f"image has no pixels ({w}x{h})")
            if draft_to is not None and fmt == "JPEG" and img.mode in ("RGB", "L") and min(w, h) >= 2 * min(draft_to):
                img.draft(img.mode, draft_to)
            img.load()
            if draft_to is not None:
                img = _shrink(img, draft_to)
            img = ImageOps.exif_transpose(img)
            return to_rgb(img)
    except ApiError:
        raise
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as e:
        raise ApiError("image_too_large", f"decompression bomb refused ({e})") from None
    except (OSError, SyntaxError, ValueError, EOFError, Image.UnidentifiedImageError) as e:
        raise ApiError("image_corrupt", f"{fmt} image cannot be decoded: {e}") from None


ROWS_PER_CHUNK = 256


def deep_to_l(img: Image.Image) -> np.ndarray:
    """A 16-bit (``I;16*``) or 32-bit (``I``) grey image -> uint8 (H, W), a band of rows at a time
    in uint16/uint32 arithmetic: the extra memory is a few rows, not an int64 copy of the image.
    16-bit images map 0-65535 to 0-255; an ``I`` image does too when a value exceeds 255."""
    w, h = img.size
    bands = [(r, min(h, r + ROWS_PER_CHUNK)) for r in range(0, h, ROWS_PER_CHUNK)]
    sixteen = img.mode.startswith("I;16")
    top = 65535
    if not sixteen:
        lo, hi = img.getextrema()
        top = 65535 if hi > 255 else 255
    out = np.empty((h, w), np.uint8)
    for r0, r1 in bands:
        a = np.asarray(img.crop((0, r0, w, r1)))
        if sixteen:
            a = a.astype(np.uint16, copy=False)
        else:
            a = np.clip(a, 0, 65535).astype(np.uint32)
        out[r0:r1] = (a.astype(np.uint32) * 255 // top).clip(0, 255).astype(np.uint8)
    return out


def to_rgb(img: Image.Image) -> Image.Image:
    if img.mode == "RGB":
        return img
    if img.mode in ("I;16", "I;16B", "I;16L", "I"):
        return Image.fromarray(deep_to_l(img), "L").convert("RGB")
    if img.mode == "P" and "transparency" in img.info:
        img = img.convert("RGBA")
    if img.mode in ("RGBA", "LA", "PA", "RGBa", "La"):
        rgba = img if img.mode == "RGBA" else img.convert("RGBA")
        out = Image.new("RGB", rgba.size, (255, 255, 255))
        out.paste(rgba, mask=rgba.getchannel("A"))  # alpha over white: one RGB image and the alpha band
        return out
    return img.convert("RGB")  # L, 1, P, CMYK, YCbCr, LAB, HSV, F
