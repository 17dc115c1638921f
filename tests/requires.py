"""What a test needs that a machine may lack: a real component (redis-server, a tool of the dev
extra, a Python package of an extra, the committed bundle, the places5 photos).

Outside CI such a test skips and says what is missing and how to get it (``make test`` ends with
one line that counts the skips by reason: tests/conftest.py). Under ``CI=true`` it fails with the
same words instead: CI installs every component (.ci/run), so a skip there would hide a broken
setup. Call these inside a test or fixture, or at module level before the module's tests.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path
from types import ModuleType
from typing import NoReturn

import pytest

DEV_EXTRA = "pip install -e '.[dev]'"
TRAIN_EXTRA = "pip install -e '.[train]'"


def on_ci() -> bool:
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


def missing(what: str, how: str) -> NoReturn:
    """``what`` is absent: skip outside CI, fail under CI; both name ``how`` to get it."""
    if on_ci():
        pytest.fail(f"{what}, and CI is set: {how}", pytrace=False)
    pytest.skip(f"{what} ({how})", allow_module_level=True)


def module(name: str, how: str) -> ModuleType:
    """``import name``; where the package is not installed, ``missing``."""
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as e:
        missing(f"Python package {e.name} not installed", how)


def tool(path: str | None, name: str, how: str) -> str:
    """A command-line tool's path; where there is none, ``missing``."""
    if path is None:
        missing(f"{name} not installed", how)
    return path


def places(split: str | None = None) -> Path:
    """The places5 photos (``scenepolicy.data.places``); where there are none, ``missing``. CI reads the
    development machines' ../shared/data/places5; a clone elsewhere builds them with ``make places5``."""
    from scenepolicy.data.places import places_root, require_places
    from scenepolicy.errors import UserError

    try:
        return require_places(split)
    except UserError:
        root = places_root()
        missing(f"no places5 photos at {root / split if split else root}", "make places5 PLACES5_SOURCE=URL-or-path")
