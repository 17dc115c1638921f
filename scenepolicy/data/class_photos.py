"""A labelled photo folder for retargeting (``DIR/<label>/*.jpg``, the ImageFolder layout): its
labels are the sub-folders, checked before any model runs, so that bad input is refused in one
line naming the file or folder, and nothing is written."""

from __future__ import annotations

import re
from pathlib import Path

from PIL import Image, UnidentifiedImageError

from scenepolicy.data.imagefolder import IMAGE_EXT
from scenepolicy.errors import UserError

LABEL_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"  # the manifest's rule (scenepolicy.bundle.schema)
LABEL_RULE = "1-64 characters of A-Z, a-z, 0-9, '_', '.' and '-', starting with a letter or digit"
RESERVED = ("unknown",)
MIN_PER_CLASS = 20


def class_folders(root: str | Path, min_per_class: int = MIN_PER_CLASS) -> tuple[tuple[str, ...], list[tuple[Path, int]]]:
    """(labels sorted by name, sorted ``(path, label index)``) of ``root``; a UserError for one class,
    an empty or too small class folder, a label name a manifest cannot carry, or a stray file."""
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"--photos {root}: folder not found (expected one sub-folder of photos per label: DIR/<label>/*.jpg)")
    dirs = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    if len(dirs) < 2:
        raise UserError(f"--photos {root}: {len(dirs)} class folder{'s' if len(dirs) != 1 else ''} "
                        f"({', '.join(d.name for d in dirs) or 'none'}); a classifier needs at least two labels, one sub-folder each")
    items: list[tuple[Path, int]] = []
    for i, d in enumerate(dirs):
        if not re.match(LABEL_PATTERN, d.name) or d.name in RESERVED:
            why = "is reserved (the service's answer below a threshold)" if d.name in RESERVED else f"must be {LABEL_RULE}"
            raise UserError(f"{d}: label {d.name!r} {why}; rename the folder")
        files = sorted(p for p in d.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXT)
        if not files:
            raise UserError(f"{d}: empty class folder (no {'/'.join(IMAGE_EXT)} files); add photos or remove the folder")
        if len(files) < min_per_class:
            raise UserError(f"{d}: {len(files)} photos; each class needs at least {min_per_class} (add photos or remove the folder)")
        items += [(p, i) for p in files]
    return tuple(d.name for d in dirs), items


def check_readable(path: Path) -> None:
    """Decode ``path`` whole (a truncated JPEG fails only at its end); a UserError naming it otherwise."""
    try:
        with Image.open(path) as img:
            img.draft("RGB", (64, 64))  # a JPEG decodes at 1/8 scale: every byte is still read
            img.load()
            if img.width < 1 or img.height < 1:
                raise ValueError("no pixels")
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError, Image.DecompressionBombError) as e:
        raise UserError(f"{path}: unreadable or truncated image ({e}); replace or delete the file") from None
