"""The ``.npy`` files cached under ``cache/`` (per-view features and probabilities, photo features):
written atomically, so an interrupted run never leaves a half file that a later run trusts, and
read back only when their row count still matches."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def load_rows(path: str | Path | None, n_rows: int | None = None) -> np.ndarray | None:
    """The cached array at ``path``, or None when there is none or its row count is not ``n_rows``."""
    if path is None or not Path(path).is_file():
        return None
    arr = np.load(path)
    return arr if n_rows is None or arr.shape[0] == n_rows else None


def save(path: str | Path, arr: np.ndarray) -> None:
    path = Path(path)
    tmp = path.with_suffix(f".{os.getpid()}.tmp.npy")  # one per process: two runs may fill the same cache
    np.save(tmp, arr)
    os.replace(tmp, path)
