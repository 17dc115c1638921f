"""Where the places5 photos are: one rule for the Makefile, the CLIs, the benchmarks and the tests.

In order: the ``PLACES5`` environment variable; ``../shared/data/places5`` beside the checkout when
that folder exists (the development machines keep the photos there); ``data/places5`` inside the
checkout otherwise, which is where ``make places5`` builds them from their public source.
"""

from __future__ import annotations

import os
from pathlib import Path

from scenepolicy.errors import UserError

REPO = Path(__file__).resolve().parents[2]
SHARED = REPO.parent / "shared" / "data" / "places5"
LOCAL = REPO / "data" / "places5"
HOW_TO_GET = "run `make places5 PLACES5_SOURCE=URL-or-path` (README: Photos) or set PLACES5=/path/to/places5"


def places_from_env() -> Path | None:
    """The folder ``PLACES5`` names, if it is set."""
    env = os.environ.get("PLACES5")
    return Path(env) if env else None


def places_root() -> Path:
    """The places5 folder the project reads (it may not exist yet: see ``require_places``)."""
    return places_from_env() or (SHARED if SHARED.is_dir() else LOCAL)


def require_places(split: str | None = None) -> Path:
    """``places_root()`` (or its ``train`` / ``val`` folder), or a one-line error naming ``make places5``."""
    root = places_root()
    folder = root / split if split else root
    if not folder.is_dir():
        raise UserError(f"no places5 photos at {folder}: {HOW_TO_GET}")
    return folder
