"""The places5 photos as their manifest describes them: which file is in which split, its sha256,
and the rule that made the split from the photos' public source.

The manifest (``places5_manifest.csv`` beside this module, a copy of the one the photos ship
with) has one row per photo: ``split,class,file,sha256``. The split is deterministic: in the
source repository each class's files sit in ``dataset/train/<class>/``; ordered by the sha256 hex
digest of that repository path, the first 1,800 are ``train/<class>/`` and the next 200
``val/<class>/``.
"""

from __future__ import annotations

import csv
import hashlib
from dataclasses import dataclass
from pathlib import Path

from scenepolicy.bundle import sha256_file
from scenepolicy.errors import UserError

MANIFEST = Path(__file__).with_name("places5_manifest.csv")
README = Path(__file__).with_name("places5_README.md")
SOURCE_FOLDER = "dataset/train"  # the class folders' parent in the source repository
TRAIN_PER_CLASS, VAL_PER_CLASS = 1800, 200
SPLITS = ("train", "val")


@dataclass(frozen=True)
class Photo:
    split: str
    label: str
    file: str
    sha256: str

    @property
    def source_path(self) -> str:
        """Where the photo is in the source repository."""
        return source_path(self.label, self.file)

    @property
    def folder_path(self) -> str:
        """Where the photo is in a places5 folder."""
        return f"{self.split}/{self.label}/{self.file}"


def source_path(label: str, file: str) -> str:
    return f"{SOURCE_FOLDER}/{label}/{file}"


def read_manifest(path: Path = MANIFEST) -> list[Photo]:
    """The manifest's rows, or a one-line error naming the file."""
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as e:
        raise UserError(f"{path}: cannot read the places5 manifest ({e.strerror})") from None
    want = {"split", "class", "file", "sha256"}
    if not rows or not want <= set(rows[0]):
        raise UserError(f"{path}: not a places5 manifest (needs the columns {', '.join(sorted(want))})")
    photos = [Photo(r["split"], r["class"], r["file"], r["sha256"]) for r in rows]
    odd = next((p for p in photos if p.split not in SPLITS), None)
    if odd:
        raise UserError(f"{path}: {odd.file} has split {odd.split!r}; only {', '.join(SPLITS)}")
    return photos


def split_by_path_hash(files_by_label: dict[str, list[str]], train: int = TRAIN_PER_CLASS,
                       val: int = VAL_PER_CLASS) -> dict[tuple[str, str], str]:
    """(label, file) -> "train" / "val" by the split rule; files past the first ``train + val`` of a
    class are left out. A class with fewer files is a one-line error."""
    split: dict[tuple[str, str], str] = {}
    for label, files in sorted(files_by_label.items()):
        if len(files) < train + val:
            raise UserError(f"{SOURCE_FOLDER}/{label}: {len(files)} files, the split needs {train} + {val}")
        ordered = sorted(files, key=lambda f: hashlib.sha256(source_path(label, f).encode()).hexdigest())
        split.update({(label, f): "train" for f in ordered[:train]})
        split.update({(label, f): "val" for f in ordered[train:train + val]})
    return split


def check_folder(root: Path, photos: list[Photo]) -> int:
    """Every photo of the manifest is in ``root`` with its sha256 (the number checked), or a one-line
    error naming the first file that is missing or differs."""
    for p in photos:
        path = root / p.folder_path
        if not path.is_file():
            raise UserError(f"{path}: missing (the manifest lists it)")
        digest = sha256_file(path)
        if digest != p.sha256:
            raise UserError(f"{path}: sha256 {digest[:12]}... is not the manifest's {p.sha256[:12]}...")
    return len(photos)
