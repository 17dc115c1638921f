"""Image bytes -> RGB PIL image, by content (JPEG or PNG magic), with limits checked before the
pixels are decoded: at most ``max_width`` x ``max_height``, decompression bombs refused, EXIF
orientation applied, grey / palette / RGBA / CMYK / 16-bit converted to 8-bit RGB."""

from __future__ import annotations

import io
import warnings

import numpy as np
from PIL import Image, ImageOps

from service.schemas import ApiError

JPEG_MAGIC = b"\xff\xd8\xff"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def sniff(data: bytes) -> str | None:
    if data.startswith(JPEG_MAGIC):
        return "JPEG"
    if data.startswith(PNG_MAGIC):
        return "PNG"
    return None


def decode(data: bytes, max_width: int = 4096, max_height: int = 4096) -> Image.Image:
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
            img.load()
            img = ImageOps.exif_transpose(img)
            return to_rgb(img)
    except ApiError:
        raise
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as e:
        raise ApiError("image_too_large", f"decompression bomb refused ({e})") from None
    except (OSError, SyntaxError, ValueError, EOFError, Image.UnidentifiedImageError) as e:
        raise ApiError("image_corrupt", f"{fmt} image cannot be decoded: {e}") from None


def to_rgb(img: Image.Image) -> Image.Image:
    if img.mode == "RGB":
        return img
    if img.mode in ("I;16", "I;16B", "I;16L", "I"):
        arr = np.asarray(img, dtype=np.int64)
        top = 65535 if img.mode.startswith("I;16") or arr.max(initial=0) > 255 else 255
        arr = np.clip(arr * 255 // top, 0, 255).astype(np.uint8)
        return Image.fromarray(arr, "L").convert("RGB")
    if img.mode == "P" and "transparency" in img.info:
        img = img.convert("RGBA")
    if img.mode in ("RGBA", "LA", "PA", "RGBa", "La"):
        rgba = img.convert("RGBA")
        bg = Image.new("RGBA", rgba.size, (255, 255, 255, 255))
        return Image.alpha_composite(bg, rgba).convert("RGB")
    return img.convert("RGB")  # L, 1, P, CMYK, YCbCr, LAB, HSV, F
