"""A folder of links to the photos a classifier held out of its training: panels for homes the
policy trains on, so that the classifier meets them as it meets unseen photos in test homes.

The held-out photos are the ones ``scenepolicy.data.imagefolder.holdout_split`` picks for the
classifier's fine-tune (``photo_holdout`` in the bundle's training record: fraction and seed of
the same folder), so no photo is copied: the folder holds symbolic links only.
"""

from __future__ import annotations

import os
from pathlib import Path

from scenepolicy.errors import UserError
from scenepolicy.sim.plan import SCENE_TYPES
from scenepolicy.data.imagefolder import holdout_split, scan_image_folder


def write_holdout_pool(photos: str | Path, out: str | Path, fraction: float, seed: int) -> dict[str, int]:
    """Link ``fraction`` of each class of ``photos`` (drawn as the classifier's hold-out with ``seed``)
    into ``out/<class>/``; returns photos per class. An existing pool is replaced."""
    if not 0.0 < fraction < 1.0:
        raise UserError(f"--holdout {fraction}: use a fraction between 0 and 1 (the classifier's is 0.1)")
    items = scan_image_folder(photos, SCENE_TYPES)
    _, held = holdout_split([y for _, y in items], fraction, seed)
    out = Path(out)
    counts: dict[str, int] = {}
    for label in SCENE_TYPES:
        d = out / label
        d.mkdir(parents=True, exist_ok=True)
        for old in d.iterdir():
            if old.is_symlink():
                old.unlink()
    for i in held:
        path, y = items[i]
        link = out / SCENE_TYPES[y] / path.name
        os.symlink(path.resolve(), link)
        counts[SCENE_TYPES[y]] = counts.get(SCENE_TYPES[y], 0) + 1
    return counts
