"""A folder of photos with one sub-folder per class (``DIR/<label>/*.jpg``)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Sequence

import numpy as np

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


def first_per_class(items: list[tuple[Path, int]], n: int) -> list[tuple[Path, int]]:
    """The first ``n`` items of each class, in their order."""
    seen: Counter[int] = Counter()
    out = []
    for it in items:
        seen[it[1]] += 1
        if seen[it[1]] <= n:
            out.append(it)
    return out


def holdout_split(labels: Sequence[int], fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Indices (train, held out) with ``fraction`` of each class held out, drawn from ``seed``.
    Stage-1 fine-tuning and the head refit both call it on the same folder's labels, so they
    hold out the same photos."""
    rng = np.random.default_rng(seed)
    by: dict[int, list[int]] = {}
    for i, y in enumerate(labels):
        by.setdefault(int(y), []).append(i)
    tr, va = [], []
    for _, idx in sorted(by.items()):
        idx = list(rng.permutation(idx))
        k = max(1, int(round(len(idx) * fraction))) if fraction > 0 else 0
        va += idx[:k]
        tr += idx[k:]
    return sorted(tr), sorted(va)
