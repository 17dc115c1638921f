"""The homes a benchmark runs on when ``--homes`` is not given, and where their per-view arrays go.

After ``make models`` the benchmarks take the pipeline's density-1.0 test homes
(``data/gated/test_d10``) and its array cache (``runs/arrays``), as the figures in BENCHMARKS.md
were measured. A clone has neither, so they take the same seed's first test home(s) instead,
rendered once from the places5 validation photos into ``runs/cache/homes`` (``scenepolicy.sim.cached_homes``)
and reused afterwards; the classifier and gate arrays of any homes but the pipeline's are computed
from the bundle into ``runs/cache/arrays`` the first time they are needed. One stderr line says which.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, replace
from pathlib import Path

from scenepolicy.data.places import REPO
from scenepolicy.sim.cached_homes import ARRAY_CACHE, CACHE, HomeSet, cached_homes, test_homes

PIPELINE_HOMES = REPO / "data" / "gated" / "test_d10"  # written by `make models`
PIPELINE_CACHE = REPO / "runs" / "arrays"
GENERATED_CACHE = ARRAY_CACHE
GENERATED_HOMES = 1  # one home of 2,916 views: a first node_cost.py takes about two CPU-minutes, most in its arrays

# one small room of the first test home's seed (about 34 scan points, 11 s to render): the short
# forms of the benchmarks that tests/test_bench_smoke.py runs
TINY_HOMES = replace(test_homes(1.0, homes=1), name="tiny", points=(20, 40), rooms=(1, 1))


@dataclass(frozen=True)
class BenchHomes:
    folder: Path  # the homes (a folder of home folders)
    cache: Path  # the per-view array cache for them (as `scenepolicy eval --cache`)

    @property
    def name(self) -> str:
        """The folder as a report shows it: relative to the checkout where it lies inside it."""
        return shown(self.folder)


def add_home_arguments(ap: argparse.ArgumentParser, *, cache: bool = False) -> None:
    """``--homes`` (and with ``cache``, ``--cache``), both defaulting to what ``bench_homes`` picks."""
    ap.add_argument("--homes", type=Path, default=None,
                    help=f"homes whose frames and paths are used (default: data/gated/test_d10 after `make models`, "
                         f"else {GENERATED_HOMES} generated test home(s) cached under runs/cache/homes)")
    if cache:
        ap.add_argument("--cache", type=Path, default=None,
                        help="per-view array cache (as scenepolicy eval --cache; default: runs/arrays for the "
                             "pipeline's homes, runs/cache/arrays for any other)")


def bench_homes(homes: Path | None, script: str, cache: Path | None = None, *, arrays: bool = False,
                pipeline: Path = PIPELINE_HOMES, spec: HomeSet | None = None) -> BenchHomes:
    """The homes given, else the pipeline's test homes when present, else generated ones (``spec``,
    default: ``test_homes(1.0, GENERATED_HOMES)``), said in one stderr line prefixed with ``script``
    (naming the array cache too for a script that reads the per-view ``arrays``)."""
    if homes is None and Path(pipeline).is_dir():
        homes = Path(pipeline)
    if homes is None:
        spec = spec or test_homes(1.0, homes=GENERATED_HOMES)
        print(f"{script}: no {shown(pipeline)} (`make models` makes it): using {spec.homes} generated home(s) "
              f"(seed {spec.seed}, photo panels {spec.photo_panels}, places5/{spec.photos} photos) cached under "
              f"{shown(CACHE / 'homes')}" + (f", their arrays from the bundle in {shown(cache or GENERATED_CACHE)}" if arrays else ""),
              file=sys.stderr, flush=True)
        return BenchHomes(cached_homes(spec), cache or GENERATED_CACHE)
    is_pipeline = Path(homes).resolve() == Path(pipeline).resolve()
    return BenchHomes(Path(homes), cache or (PIPELINE_CACHE if is_pipeline else GENERATED_CACHE))


def shown(path: Path) -> str:
    """``path`` relative to the checkout where it lies inside it (what a user types), else as is."""
    try:
        return str(Path(path).resolve().relative_to(REPO))
    except ValueError:
        return str(path)
