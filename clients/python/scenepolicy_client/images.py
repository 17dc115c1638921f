"""Turn what a caller has (bytes, a path, a file object, a PIL image, a numpy array) into the
bytes to upload. PIL and numpy are never imported unless the caller passes such an object (then
they are installed and already imported by the caller); encoding an array needs Pillow
(``pip install 'scenepolicy-client[images]'``)."""

from __future__ import annotations

import io
import os
import sys
from typing import Any, Mapping, Protocol, Union


class SupportsRead(Protocol):
    """A file object opened in binary mode."""

    def read(self) -> bytes: ...


class SupportsArrayInterface(Protocol):
    """A PIL image or a numpy array (both have ``__array_interface__``); only the type checker
    looks at this, the client itself checks for PIL and numpy."""

    @property
    def __array_interface__(self) -> Mapping[str, Any]: ...


# what ``image=`` / ``capture()`` may give: JPEG/PNG bytes, a path, a binary file, a PIL image or
# an HxWx3 RGB array
ImageLike = Union[bytes, bytearray, memoryview, str, "os.PathLike[str]", SupportsRead, SupportsArrayInterface]

JPEG_MAGIC = b"\xff\xd8\xff"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def sniff_type(data: bytes) -> str:
    """Content type from the first bytes (the service checks content, not names, too)."""
    if data.startswith(JPEG_MAGIC):
        return "image/jpeg"
    if data.startswith(PNG_MAGIC):
        return "image/png"
    return "application/octet-stream"


def _is_pil(obj: Any) -> bool:
    mod = sys.modules.get("PIL.Image")
    return mod is not None and isinstance(obj, mod.Image)


def _is_ndarray(obj: Any) -> bool:
    np = sys.modules.get("numpy")
    return np is not None and isinstance(obj, np.ndarray)


def _encode_pil(img: Any, fmt: str, quality: int) -> bytes:
    fmt = fmt.lower()
    if img.mode not in ("RGB", "L"):
        img = img.convert("RGB")
    buf = io.BytesIO()
    if fmt in ("jpeg", "jpg"):
        img.save(buf, format="JPEG", quality=quality)
    elif fmt == "png":
        img.save(buf, format="PNG")
    else:
        raise ValueError(f"image_format must be 'jpeg' or 'png', got {fmt!r}")
    return buf.getvalue()


def _pil_from_array(arr: Any) -> Any:
    try:
        from PIL import Image
    except ModuleNotFoundError:  # pragma: no cover - depends on the install
        raise ModuleNotFoundError(
            "sending a numpy array needs Pillow: pip install 'scenepolicy-client[images]'", name="PIL"
        ) from None
    np = sys.modules["numpy"]
    a = arr
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (3, 4)):
        raise ValueError(f"an image array must be HxW, HxWx3 (RGB) or HxWx4, got shape {a.shape}")
    if a.dtype != np.uint8:
        if np.issubdtype(a.dtype, np.floating) and float(a.max(initial=0.0)) <= 1.0:
            a = a * 255.0
        a = np.clip(np.rint(a), 0, 255).astype(np.uint8)
    return Image.fromarray(np.ascontiguousarray(a))


def image_bytes(image: ImageLike, image_format: str = "jpeg", quality: int = 95) -> bytes:
    """Bytes to upload for ``image``.

    bytes/bytearray/memoryview are sent as they are (JPEG or PNG files); ``str``/``os.PathLike``
    are read from disk; objects with ``.read()`` are read; a PIL image or a numpy array (HxWx3
    RGB uint8, or float in [0, 1]) is encoded as ``image_format`` (``jpeg`` with ``quality``, or
    lossless ``png``).
    """
    if isinstance(image, (bytes, bytearray, memoryview)):
        return bytes(image)
    if isinstance(image, (str, os.PathLike)):
        with open(image, "rb") as f:
            return f.read()
    if hasattr(image, "read"):
        data = image.read()
        if not isinstance(data, (bytes, bytearray)):
            raise TypeError("a file object passed as image must be opened in binary mode")
        return bytes(data)
    if _is_pil(image):
        return _encode_pil(image, image_format, quality)
    if _is_ndarray(image):
        return _encode_pil(_pil_from_array(image), image_format, quality)
    raise TypeError(
        f"cannot send {type(image).__name__} as an image: pass bytes, a path, a binary file, "
        "a PIL image or a numpy array"
    )
