"""Surface materials of a home: wall, floor and ceiling tiles drawn per HOME, not per room type.

A home gets a small palette (a few wall finishes, a few floors, one or two ceilings); each room
picks from it at random, independently of its scene type, so the colour of a wall says nothing
about the room and a classifier has to look at the furniture. The materials of the object
types (porcelain, steel, fabric...) live in ``sim/object_textures.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scenepolicy.sim import textures as tx


@dataclass(frozen=True)
class Surface:
    tex: int  # atlas index
    tile_u: float  # metres per texture repeat along the surface
    tile_v: float  # metres per repeat vertically (walls) or along z (floors)


@dataclass(frozen=True)
class Palette:
    walls: tuple[Surface, ...]
    floors: tuple[Surface, ...]
    ceilings: tuple[Surface, ...]
    light_dir: tuple[float, float]  # unit 2D direction the light comes from (for per-face shading)
    tint: tuple[float, float, float]  # colour temperature of the home's light
    fog: float  # metres: distance at which surfaces are darkened to ~60 %


def _wall_surface(rng: np.random.Generator, atlas: tx.Atlas) -> Surface:
    kind = rng.choice(["paint", "paint", "paint", "wallpaper", "panel"])
    base = tx.hsv(rng.uniform(0, 1), rng.uniform(0.04, 0.35), rng.uniform(0.62, 0.95))
    if kind == "paint":
        return Surface(atlas.add(tx.flat(rng, base, grain=0.05)), 2.0, 2.0)
    if kind == "wallpaper":
        other = tx.jitter(rng, tuple(c * 0.88 for c in base), 6)
        return Surface(atlas.add(tx.wallpaper(rng, base, other)), float(rng.uniform(0.5, 1.2)), 2.0)
    # wood-panelled lower half: a horizontal band texture stretched to the wall height
    t = tx.flat(rng, base, grain=0.04)
    wood = tx.wood(rng, tx.hsv(rng.uniform(0.05, 0.11), rng.uniform(0.35, 0.6), rng.uniform(0.35, 0.65)), planks=1, seams=False)
    band = int(tx.T * 0.62)
    t[band:] = wood[band:]
    t[band : band + 3] = (60, 45, 35)
    return Surface(atlas.add(t), 2.0, 2.5)


def _floor_surface(rng: np.random.Generator, atlas: tx.Atlas) -> Surface:
    kind = rng.choice(["wood", "wood", "tiles", "carpet", "laminate"])
    if kind == "wood":
        c = tx.hsv(rng.uniform(0.04, 0.11), rng.uniform(0.3, 0.65), rng.uniform(0.3, 0.75))
        return Surface(atlas.add(tx.wood(rng, c, planks=4)), float(rng.uniform(0.8, 1.4)), float(rng.uniform(0.6, 0.9)))
    if kind == "laminate":
        c = tx.hsv(rng.uniform(0.0, 1.0), rng.uniform(0.0, 0.15), rng.uniform(0.45, 0.85))
        return Surface(atlas.add(tx.wood(rng, c, planks=3)), 1.2, 0.6)
    if kind == "tiles":
        c = tx.hsv(rng.uniform(0, 1), rng.uniform(0.0, 0.25), rng.uniform(0.45, 0.9))
        size = float(rng.uniform(0.9, 1.8))
        return Surface(atlas.add(tx.tiles(rng, c, tx.jitter(rng, tuple(v * 0.7 for v in c), 5), n=4)), size, size)
    c = tx.hsv(rng.uniform(0, 1), rng.uniform(0.1, 0.45), rng.uniform(0.3, 0.7))
    return Surface(atlas.add(tx.carpet(rng, c)), 1.0, 1.0)


def make_palette(rng: np.random.Generator, atlas: tx.Atlas) -> Palette:
    walls = tuple(_wall_surface(rng, atlas) for _ in range(int(rng.integers(2, 4))))
    floors = tuple(_floor_surface(rng, atlas) for _ in range(int(rng.integers(2, 4))))
    ceilings = tuple(
        Surface(atlas.add(tx.flat(rng, tx.hsv(rng.uniform(0, 1), rng.uniform(0.0, 0.08), rng.uniform(0.8, 0.97)), 0.03)), 2.0, 2.0)
        for _ in range(int(rng.integers(1, 3)))
    )
    a = rng.uniform(0, 2 * np.pi)
    warm = rng.uniform(-0.06, 0.08)
    return Palette(
        walls=walls,
        floors=floors,
        ceilings=ceilings,
        light_dir=(float(np.cos(a)), float(np.sin(a))),
        tint=(1.0 + warm, 1.0, 1.0 - warm),
        fog=float(rng.uniform(5.0, 8.0)),
    )
