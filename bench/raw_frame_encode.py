"""What a raw camera frame costs the ROS 2 node before upload: a ``sensor_msgs/Image`` of
640x480 encoded to JPEG once (clients/ros2/scenepolicy_ros2/bridge.py ``raw_to_jpeg``, Pillow),
per encoding, median milliseconds per frame on this machine.

    .venv/bin/python bench/raw_frame_encode.py [--image PHOTO] [--width 640 --height 480] [--quality 90] [--runs 50]

The picture is a photo (``--image``, else the first places5 photo found, else a synthetic one)
scaled to the frame size: JPEG's cost depends on what the picture shows.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "clients" / "ros2"))
sys.path.insert(0, str(ROOT / "bench"))

from bench_main import run_main  # noqa: E402


def _picture(path: Path | None, width: int, height: int):
    from PIL import Image, ImageDraw, UnidentifiedImageError

    from scenepolicy.errors import UserError

    if path is not None and not path.is_file():
        raise UserError(f"--image {path}: no such file")
    if path is None:
        from scenepolicy.data.places import places_root

        root = places_root()
        path = next(iter(sorted(root.rglob("*.jpg"))), None) if root.is_dir() else None
    if path is not None:
        try:
            return Image.open(path).convert("RGB").resize((width, height)), str(path)
        except (UnidentifiedImageError, OSError) as e:
            raise UserError(f"--image {path}: not a picture Pillow reads ({e})") from None
    img = Image.linear_gradient("L").resize((width, height)).convert("RGB")
    draw = ImageDraw.Draw(img)
    for k in range(40):
        draw.rectangle([(k * 37) % width, (k * 53) % height, (k * 37) % width + 60, (k * 53) % height + 40],
                       fill=((k * 70) % 256, (k * 30) % 256, (k * 110) % 256))
    return img, "synthetic picture (no photo found)"


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.machine()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--image", type=Path)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--quality", type=int, default=90)
    ap.add_argument("--runs", type=int, default=50)
    args = ap.parse_args()
    if args.width < 8 or args.height < 8 or args.runs < 1 or not 1 <= args.quality <= 95:
        ap.error("--width and --height must be >= 8, --runs >= 1, --quality from 1 to 95")

    from scenepolicy_ros2.bridge import RAW_ENCODINGS, raw_to_jpeg

    img, source = _picture(args.image, args.width, args.height)
    frames = {"rgb8": img.tobytes(), "bgr8": img.tobytes("raw", "BGR"), "mono8": img.convert("L").tobytes(),
              "rgba8": img.convert("RGBA").tobytes(), "bgra8": img.convert("RGBA").tobytes("raw", "BGRA")}
    print(f"raw_frame_encode.py: {args.width}x{args.height} from {source}, JPEG quality {args.quality}, "
          f"{args.runs} runs; {_cpu()}, Python {platform.python_version()}")
    for encoding, data in frames.items():
        step = args.width * RAW_ENCODINGS[encoding][0]
        raw_to_jpeg(encoding, args.width, args.height, step, data, args.quality)          # warm up
        times, size = [], 0
        for _ in range(args.runs):
            t0 = time.perf_counter()
            out = raw_to_jpeg(encoding, args.width, args.height, step, data, args.quality)
            times.append((time.perf_counter() - t0) * 1e3)
            size = len(out)
        print(f"  {encoding:6s} {statistics.median(times):6.2f} ms per frame (p90 "
              f"{sorted(times)[int(0.9 * len(times)) - 1]:.2f} ms), {len(data) // 1024} KiB raw -> {size // 1024} KiB JPEG")
    return 0


if __name__ == "__main__":
    run_main(main, __file__)
