"""Image bytes -> RGB PIL image, by content (JPEG or PNG magic), with limits checked before the
pixels are decoded: at most ``max_width`` x ``max_height``, decompression bombs refused, EXIF
orientation applied, grey / palette / RGBA / CMYK / 16-bit converted to 8-bit RGB. A 16-bit image
is converted a band of rows at a time (``deep_to_l``), so its cost is the decoded image itself
plus a few rows. How many decodes run at once is capped by the caller (``service.core``)."""

from __future__ import annotations

import io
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


def decode(data: bytes, max_width: int = 4096, max_height: int = 4096, draft_to: tuple[int, int] | None = None) -> Image.Image:
    """The image, RGB. ``draft_to`` (w, h): a JPEG of at least twice that size is decoded at a
    reduced scale (Pillow's draft mode: 1/2, 1/4 or 1/8 in the DCT) that still covers it, since
    only a crop of that size is kept."""
    if not data:
        raise ApiError("missing_image", "the image is empty")
    fmt = sniff(data)
    if fmt is None:
        raise ApiError("unsupported_image_type", "the bytes are neither JPEG nor PNG (type is read from the content)")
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
        rgba = img.convert("RGBA")
        bg = Image.new("RGBA", rgba.size, (255, 255, 255, 255))
        return Image.alpha_composite(bg, rgba).convert("RGB")
    return img.convert("RGB")  # L, 1, P, CMYK, YCbCr, LAB, HSV, F
