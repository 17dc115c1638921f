"""Helpers for the reliability tests: a corpus of bad (and awkward but valid) inputs generated
here, each with its expected status. No tests here."""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
from PIL import Image

from scenepolicy.clients.sample_images import jpeg_bytes, png_bytes, png_header_claiming, png_zlib_bomb

@dataclass
class Case:
    name: str
    body: bytes
    content_type: str
    status: int  # expected status when sent as a node's initial image
    code: str | None  # expected error code (None: accepted)


def corpus() -> list[Case]:
    """Bad inputs of every kind the service must refuse (with their documented codes) and awkward
    valid ones it must accept, all generated here."""
    rng = np.random.default_rng(5)
    rgb = Image.fromarray((rng.random((48, 64, 3)) * 255).astype(np.uint8))
    good_png, good_jpeg = png_bytes(rgb), jpeg_bytes(rgb)
    cases = [
        Case("zero_bytes", b"", "image/png", 422, "missing_image"),
        Case("truncated_png", good_png[: len(good_png) // 2], "image/png", 422, "image_corrupt"),
        Case("truncated_jpeg", good_jpeg[: len(good_jpeg) // 3], "image/jpeg", 422, "image_corrupt"),
        Case("magic_only_png", b"\x89PNG\r\n\x1a\n", "image/png", 422, "image_corrupt"),
        Case("magic_only_jpeg", b"\xff\xd8\xff", "image/jpeg", 422, "image_corrupt"),
        Case("not_an_image", b"GIF89a" + bytes(200), "image/png", 415, "unsupported_image_type"),
        Case("text_as_jpeg", b"hello world" * 10, "image/jpeg", 415, "unsupported_image_type"),
        Case("bmp", _bmp(rgb), "image/png", 415, "unsupported_image_type"),
        Case("header_bomb_100k", png_header_claiming(100_000, 100_000), "image/png", 413, "image_too_large"),
        Case("header_bomb_wide", png_header_claiming(2**31 - 1, 1), "image/png", 413, "image_too_large"),
        Case("header_zero_width", png_header_claiming(0, 10), "image/png", 422, "image_corrupt"),
        Case("wrong_content_type_text", good_png, "text/plain", 415, "unsupported_media_type"),
        Case("wrong_content_type_json", good_png, "application/json", 415, "unsupported_media_type"),
        Case("no_content_type", good_png, "", 415, "unsupported_media_type"),
        # awkward but valid: accepted and labelled
        Case("png_rgb", good_png, "image/png", 200, None),
        Case("jpeg_rgb", good_jpeg, "image/jpeg", 200, None),
        Case("png_as_octet_stream", good_png, "application/octet-stream", 200, None),
        Case("png_sent_as_jpeg", good_png, "image/jpeg", 200, None),
        Case("cmyk_jpeg", jpeg_bytes(rgb.convert("CMYK")), "image/jpeg", 200, None),
        Case("palette_png", png_bytes(rgb.convert("P")), "image/png", 200, None),
        Case("palette_transparent_png", png_bytes(rgb.convert("P"), transparency=0), "image/png", 200, None),
        Case("one_bit_png", png_bytes(rgb.convert("1")), "image/png", 200, None),
        Case("grey_png", png_bytes(rgb.convert("L")), "image/png", 200, None),
        Case("rgba_png", png_bytes(rgb.convert("RGBA")), "image/png", 200, None),
        Case("grey16_png", png_bytes(Image.fromarray((rng.random((48, 64)) * 65535).astype(np.uint16))), "image/png", 200, None),
        Case("animated_png", _apng(rgb), "image/png", 200, None),
        Case("exif_rotated_jpeg", _exif_rotated(rgb), "image/jpeg", 200, None),
        Case("wide_4096x1", png_bytes(Image.new("RGB", (4096, 1), (200, 10, 10))), "image/png", 200, None),
        Case("tall_1x4096", png_bytes(Image.new("RGB", (1, 4096), (10, 200, 10))), "image/png", 200, None),
        Case("tiny_1x1", png_bytes(Image.new("RGB", (1, 1), (9, 9, 9))), "image/png", 200, None),
        Case("grey16_4096", png_bytes(Image.fromarray(np.full((4096, 4096), 40000, np.uint16))), "image/png", 200, None),
        Case("zlib_bomb_4096", png_zlib_bomb(4096, 4096), "image/png", 200, None),
    ]
    return cases


def _bmp(img: Image.Image) -> bytes:
    buf = io.BytesIO()
    img.save(buf, "BMP")
    return buf.getvalue()


def _apng(img: Image.Image) -> bytes:
    buf = io.BytesIO()
    frames = [img, img.transpose(Image.FLIP_LEFT_RIGHT)]
    frames[0].save(buf, "PNG", save_all=True, append_images=frames[1:], duration=100, loop=0)
    return buf.getvalue()


def _exif_rotated(img: Image.Image) -> bytes:
    exif = Image.Exif()
    exif[0x0112] = 6
    return jpeg_bytes(img, exif=exif.tobytes())
