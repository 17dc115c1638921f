"""Image -> network input, the one preprocessing used in training, export checks and serving.

Resize so the shorter side equals the target, centre-crop (for extreme aspect ratios only the
kept region is resampled, so the work is bounded whatever the shape), then ``(pixel - mean) / std`` per
channel on 0-255 values, RGB, NCHW float32. The numbers come from the bundle manifest.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from PIL import Image

LITE_MEAN = (127.0, 127.0, 127.0)  # EfficientNet-Lite (TF conversion): (x - 127) / 128
LITE_STD = (128.0, 128.0, 128.0)
IMAGENET_MEAN = (123.675, 116.28, 103.53)  # torchvision ResNets: ImageNet mean/std on 0-255
IMAGENET_STD = (58.395, 57.12, 57.375)


@dataclass(frozen=True)
class InputSpec:
    height: int = 224
    width: int = 224
    mean: tuple[float, float, float] = LITE_MEAN
    std: tuple[float, float, float] = LITE_STD
    color_order: str = "RGB"
    layout: str = "NCHW"
    resize: str = "shorter_side_center_crop"
    extra: dict = field(default_factory=dict, compare=False)

    @classmethod
    def from_dict(cls, d: dict) -> "InputSpec":
        return cls(
            height=int(d["height"]),
            width=int(d["width"]),
            mean=tuple(float(x) for x in d["mean"]),
            std=tuple(float(x) for x in d["std"]),
            color_order=d.get("color_order", "RGB"),
            layout=d.get("layout", "NCHW"),
            resize=d.get("resize", "shorter_side_center_crop"),
        )

    def to_dict(self) -> dict:
        return {
            "height": self.height,
            "width": self.width,
            "mean": list(self.mean),
            "std": list(self.std),
            "color_order": self.color_order,
            "layout": self.layout,
            "resize": self.resize,
            "value_range": "0-255",
        }


# Past this many times the output's pixels, the resized-then-cropped intermediate is not made:
# only the source region the crop keeps is resampled (``resize(box=...)``), so a 4096x1 image
# costs what a 224x224 one does. Camera images (4:3, 16:9: at most 1.8x) keep the exact
# resize-then-crop arithmetic that training used; the box path differs from it by at most 1 in a
# few pixel values (float rounding of the box coordinates).
MAX_RESIZE_AMPLIFICATION = 4.0


def resize_crop(img: Image.Image, height: int, width: int) -> Image.Image:
    if img.mode != "RGB":  # convert() copies even an RGB image: a whole frame per input size served
        img = img.convert("RGB")
    if img.size == (width, height):
        return img
    w, h = img.size
    scale = max(width / w, height / h)
    nw, nh = max(width, round(w * scale)), max(height, round(h * scale))
    left, top = (nw - width) // 2, (nh - height) // 2
    if nw * nh > MAX_RESIZE_AMPLIFICATION * width * height:
        sx, sy = nw / w, nh / h
        box = (left / sx, top / sy, (left + width) / sx, (top + height) / sy)
        return img.resize((width, height), Image.BILINEAR, box=box)
    img = img.resize((nw, nh), Image.BILINEAR)
    return img.crop((left, top, left + width, top + height))


def to_array(img: Image.Image, spec: InputSpec = InputSpec()) -> np.ndarray:
    """One image -> float32 array of shape (3, H, W)."""
    arr = np.asarray(resize_crop(img, spec.height, spec.width), dtype=np.float32)
    arr = (arr - np.asarray(spec.mean, np.float32)) / np.asarray(spec.std, np.float32)
    return np.ascontiguousarray(arr.transpose(2, 0, 1))


def load_array(path, spec: InputSpec = InputSpec()) -> np.ndarray:
    with Image.open(path) as img:
        return to_array(img, spec)


def read_array(path, spec: InputSpec = InputSpec()) -> np.ndarray:
    """``load_array`` with a UserError naming the file when it is missing or not a readable image."""
    from PIL import UnidentifiedImageError

    from scenepolicy.errors import UserError

    try:
        return load_array(path, spec)
    except FileNotFoundError:
        raise UserError(f"{path}: image file not found") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        raise UserError(f"{path}: unreadable image ({e}); replace or delete the file") from None
