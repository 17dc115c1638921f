"""What the Gymnasium environments load when ``gym.make`` is given no folders.

``gym.make("scenepolicy/LookAround-v0")`` with no arguments must work on a fresh clone: the homes
default to one small generated home (three rooms, about 130 scan points, a photo on every wall)
rendered once into ``runs/cache/homes`` (``scenepolicy.sim.cached_homes``), the bundle to the shipped
``models/default``, and the per-view arrays the environments read (classifier features and
probabilities, gate features) to ``runs/cache/arrays``, keyed by the home's files and the models, so
every later ``gym.make`` reads them instead of running the classifier on every view.
"""

from __future__ import annotations

from pathlib import Path

from scenepolicy.data.places import REPO
from scenepolicy.sim.cached_homes import ARRAY_CACHE, HomeSet, cached_homes

GYM_HOMES = HomeSet("gym", 1, 20268, 60, 1.0, rooms=(3, 3), points=(60, 135))
SHIPPED_BUNDLE = REPO / "models" / "default"


def env_folders(homes: str | Path | None, bundle: str | Path | None, cache: str | Path | None) -> tuple[Path, Path, Path]:
    """``(homes, bundle, cache)``, each the given folder or its default; the default homes are
    rendered first when the cache lacks them (a one-line error naming ``make places5`` where the
    photos are missing)."""
    return (Path(homes) if homes is not None else cached_homes(GYM_HOMES),
            Path(bundle) if bundle is not None else SHIPPED_BUNDLE,
            Path(cache) if cache is not None else ARRAY_CACHE)
