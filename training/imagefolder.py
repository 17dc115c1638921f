"""A folder of photos with one sub-folder per class (``DIR/<label>/*.jpg``)."""

from __future__ import annotations

from pathlib import Path

from scenepolicy.errors import UserError

IMAGE_EXT = (".jpg", ".jpeg", ".png", ".bmp", ".webp")


def scan_image_folder(root: str | Path, labels: tuple[str, ...] | list[str]) -> list[tuple[Path, int]]:
    """Sorted ``(path, label index)`` pairs; every label needs a non-empty sub-folder."""
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"{root}: image folder not found (expected one sub-folder per class: {', '.join(labels)})")
    items: list[tuple[Path, int]] = []
    for i, label in enumerate(labels):
        d = root / label
        if not d.is_dir():
            present = sorted(p.name for p in root.iterdir() if p.is_dir())
            raise UserError(
                f"{d}: class folder missing (found {present or 'no sub-folders'}; "
                f"add it or pass --labels with the classes present)"
            )
        files = sorted(p for p in d.iterdir() if p.suffix.lower() in IMAGE_EXT)
        if not files:
            raise UserError(f"{d}: no images ({'/'.join(IMAGE_EXT)}) in this class folder")
        items += [(p, i) for p in files]
    return items
