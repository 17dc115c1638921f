"""Generated homes kept in a cache folder, for commands that must run from a fresh clone.

The benchmarks, ``make reproduce`` and the Gymnasium environments need homes; a clone has none until
``make models`` has run for hours. ``cached_homes`` renders a fixed set (seed, scenes, panel density,
photo folder) once into ``runs/cache/homes/`` and returns that folder on every later call. The folder's
name carries the settings and a digest of the photo folder's listing, so other photos or settings
never reuse a stale render. A render is written beside its final name and renamed into place, so an
interrupted one is never taken for a finished one.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

from scenepolicy.data.places import REPO, require_places

CACHE = Path(os.environ.get("SCENEPOLICY_CACHE", REPO / "runs" / "cache"))
ARRAY_CACHE = CACHE / "arrays"  # per-view arrays of cached homes (as `scenepolicy eval --cache`), keyed by home and models


@dataclass(frozen=True)
class HomeSet:
    """Which homes to render: ``homes`` homes drawn from ``(seed, i)``, numbered from ``first_scene``."""

    name: str
    homes: int
    seed: int
    first_scene: int
    photo_panels: float | tuple[float, float]
    photos: str = "val"  # the places5 split whose photos hang on the walls
    size: int = 224
    rooms: tuple[int, int] = (3, 8)
    points: tuple[int, int] | None = None

    def key(self, photo_dir: Path) -> str:
        listing = sorted(f"{p.parent.name}/{p.name}:{p.stat().st_size}" for p in photo_dir.glob("*/*") if p.is_file())
        text = repr((self.homes, self.seed, self.first_scene, self.photo_panels, self.size, self.rooms, self.points, listing))
        return f"{self.name}-{hashlib.sha256(text.encode()).hexdigest()[:10]}"


# The pipeline's test homes (scripts/make_gated.sh: seed 20263, scenes 8-12, places5/val photos) at one
# panel density, and its validation homes (seed 20266, scenes 36-37, a density drawn per home).
def test_homes(density: float, homes: int = 5) -> HomeSet:
    return HomeSet(f"test_d{str(density).replace('.', '')}_n{homes}", homes, 20263, 8, density)


VALIDATION_HOMES = HomeSet("val", 2, 20266, 36, (0.2, 1.0))


def cached_homes(spec: HomeSet, *, workers: int = 2, cache: Path | None = None, log=None) -> Path:
    """The folder of ``spec``'s homes (each ``Home_XXX_1``), rendered first if the cache lacks it."""
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    photo_dir = require_places(spec.photos)
    root = Path(cache or CACHE) / "homes"
    final = root / spec.key(photo_dir)
    if final.is_dir():
        return final
    from scenepolicy.sim.generate import GenConfig, generate  # only to render: a cache hit stays cheap
    from scenepolicy.sim.home import HomeConfig
    from scenepolicy.sim.render import Camera

    log(f"generating {spec.homes} home(s) (seed {spec.seed}, photo panels {spec.photo_panels}, photos {photo_dir}) "
        f"into {final}; later runs reuse them")
    rng = spec.photo_panels if isinstance(spec.photo_panels, tuple) else None
    kw = {"points": spec.points} if spec.points else {}
    home = HomeConfig(photo_panels=rng[1] if rng else spec.photo_panels, photo_panels_range=rng,
                      photos=str(photo_dir), rooms=spec.rooms, **kw)
    cfg = GenConfig(home=home, camera=Camera(width=spec.size, height=spec.size), workers=workers)
    tmp = root / f".{final.name}.{os.getpid()}.partial"
    shutil.rmtree(tmp, ignore_errors=True)
    generate(tmp, spec.homes, spec.seed, cfg, spec.first_scene)
    try:
        tmp.rename(final)
    except OSError:  # another process finished the same homes first: theirs are the same render
        shutil.rmtree(tmp, ignore_errors=True)
    return final
