"""The look of furniture: per-home object materials and the texture recipes of object types.

``ObjectMaterials`` draws a home's wood, porcelain, steel, cabinet-front and stone colours once
and caches every texture it makes in the home's atlas under a key, so objects of a home share
their finishes. Each recipe below returns a function that paints one ``T x T`` tile (a wardrobe's
doors, a stove's burners, a bed's duvet...); the builders in sim/furniture.py pass them in.
"""

from __future__ import annotations

import numpy as np

from scenepolicy.sim import textures as tx

TOP_ROT = {0: 0, 1: 2, 2: 1, 3: -1}  # np.rot90 turns that put a top texture's row 0 at the wall


class ObjectMaterials:
    """Texture factory of one home: object materials jittered once per home and cached."""

    def __init__(self, rng: np.random.Generator, atlas: tx.Atlas):
        self.rng, self.atlas = rng, atlas
        self.wood = tx.hsv(rng.uniform(0.05, 0.11), rng.uniform(0.4, 0.7), rng.uniform(0.3, 0.7))
        self.wood2 = tx.hsv(rng.uniform(0.04, 0.12), rng.uniform(0.3, 0.7), rng.uniform(0.2, 0.6))
        self.porcelain = tx.jitter(rng, (238, 238, 234), 6)
        self.steel = tx.jitter(rng, (175, 178, 182), 10)
        fronts = [(235, 232, 225), (70, 90, 120), (150, 60, 50), (120, 135, 110), (60, 60, 62)]  # cabinet fronts
        self.front = tx.jitter(rng, fronts[int(rng.integers(5))], 10)
        stones = [(90, 88, 85), (200, 195, 185), (40, 40, 45), (150, 120, 90)]  # worktops
        self.stone = tx.jitter(rng, stones[int(rng.integers(4))], 10)

    def tex(self, key: str, make) -> int:
        """Atlas index of the texture ``key``, painted by ``make()`` the first time it is asked for."""
        if key in self.atlas.keys:
            return self.atlas.keys[key]
        return self.atlas.add(make(), key)

    def flat(self, key: str, colour, grain: float = 0.05) -> int:
        """A plain texture of ``colour`` with a little grain."""
        return self.tex("flat:" + key, lambda: tx.flat(self.rng, colour, grain))

    def rotated(self, key: str, side: int, make) -> int:
        """A top texture turned so that its row 0 lies along the wall ``side`` the object stands at."""
        return self.tex(f"{key}@{side}", lambda: np.ascontiguousarray(np.rot90(make(), TOP_ROT[side])))


def front_doors(rng, c, n: int, handle=(45, 45, 48), drawers: bool = False):
    def make():
        a = tx.flat(rng, c, 0.04)
        for i in range(1, n):
            tx.draw_rect(a, i / n - 0.006, 0.0, i / n + 0.006, 1.0, (0.55, 0.55, 0.55), mul=True)
        tx.draw_rect(a, 0, 0, 1, 0.015, (0.6, 0.6, 0.6), mul=True)
        for i in range(n):
            cu = (i + (0.85 if i % 2 == 0 else 0.15)) / n if not drawers else (i + 0.5) / n
            if drawers:
                for k in range(3):
                    tx.draw_rect(a, i / n + 0.01, k / 3 + 0.005, (i + 1) / n - 0.01, k / 3 + 0.012, (0.6, 0.6, 0.6), mul=True)
                    tx.draw_rect(a, cu - 0.08 / n * 2, k / 3 + 0.14, cu + 0.08 / n * 2, k / 3 + 0.17, handle)
            else:
                tx.draw_rect(a, cu - 0.012, 0.35, cu + 0.012, 0.6, handle)
        return a

    return make


def stove_top(rng):
    def make():
        a = tx.flat(rng, (28, 28, 30), 0.03)
        for cu, cv, r in ((0.28, 0.3, 0.16), (0.72, 0.3, 0.12), (0.28, 0.72, 0.12), (0.72, 0.72, 0.16)):
            tx.draw_disk(a, cu, cv, r, (120, 120, 125), ring=0.03)
            tx.draw_disk(a, cu, cv, r * 0.45, (80, 80, 85), ring=0.02)
        return a

    return make


def oven_front(rng, steel):
    def make():
        a = tx.metal(rng, steel)
        tx.draw_rect(a, 0.12, 0.3, 0.88, 0.85, (25, 25, 28))
        tx.draw_rect(a, 0.18, 0.36, 0.82, 0.79, (45, 40, 38))
        tx.draw_rect(a, 0.15, 0.2, 0.85, 0.24, (60, 60, 62))
        for k in range(4):
            tx.draw_disk(a, 0.2 + 0.2 * k, 0.08, 0.035, (30, 30, 30))
        return a

    return make


def sink_top(rng, stone, steel):
    def make():
        a = tx.flat(rng, stone, 0.06)
        tx.draw_rect(a, 0.15, 0.22, 0.85, 0.85, tuple(int(c * 0.75) for c in steel))
        tx.draw_rect(a, 0.2, 0.27, 0.8, 0.8, steel)
        tx.draw_disk(a, 0.5, 0.6, 0.04, (40, 40, 40))
        tx.draw_rect(a, 0.47, 0.02, 0.53, 0.22, (200, 200, 205))
        return a

    return make


def fridge_front(rng, c):
    def make():
        a = tx.metal(rng, c) if sum(c) < 600 else tx.flat(rng, c, 0.03)
        tx.draw_rect(a, 0, 0.33, 1, 0.345, (0.5, 0.5, 0.5), mul=True)
        tx.draw_rect(a, 0.08, 0.05, 0.12, 0.3, (70, 70, 75))
        tx.draw_rect(a, 0.08, 0.4, 0.12, 0.75, (70, 70, 75))
        return a

    return make


def screen(rng):
    def make():
        a = tx.flat(rng, (12, 12, 16), 0.02)
        y, x = np.mgrid[0:tx.T, 0:tx.T] / tx.T
        glare = np.clip(1.0 - np.abs((x + y) - 0.8) * 3, 0, 1) * 22
        a = np.clip(a + glare[..., None], 0, 255).astype(np.uint8)
        b = 4
        a[:b], a[-b:], a[:, :b], a[:, -b:] = (35, 35, 38), (35, 35, 38), (35, 35, 38), (35, 35, 38)
        return a

    return make


def bed_top(rng, duvet, sheet):
    def make():
        a = tx.fabric(rng, duvet)
        tx.draw_rect(a, 0, 0, 1, 0.3, sheet)  # folded sheet at the head end
        tx.draw_rect(a, 0, 0.3, 1, 0.33, (0.8, 0.8, 0.8), mul=True)
        tx.draw_rect(a, 0.0, 0.0, 0.03, 1.0, (0.8, 0.8, 0.8), mul=True)
        tx.draw_rect(a, 0.97, 0.0, 1.0, 1.0, (0.8, 0.8, 0.8), mul=True)
        return a

    return make


def tub_top(rng, porcelain):
    def make():
        a = tx.flat(rng, porcelain, 0.03)
        tx.draw_rect(a, 0.08, 0.1, 0.92, 0.92, (0.82, 0.85, 0.9), mul=True)
        tx.draw_rect(a, 0.12, 0.14, 0.88, 0.88, (170, 195, 210))
        tx.draw_disk(a, 0.5, 0.22, 0.03, (60, 60, 60))
        return a

    return make


def basin_top(rng, porcelain):
    def make():
        a = tx.flat(rng, porcelain, 0.03)
        tx.draw_disk(a, 0.5, 0.58, 0.34, (200, 205, 210))
        tx.draw_disk(a, 0.5, 0.58, 0.05, (60, 60, 60))
        tx.draw_rect(a, 0.45, 0.04, 0.55, 0.22, (190, 190, 198))
        return a

    return make


def seat_top(rng, porcelain):
    def make():
        a = tx.flat(rng, porcelain, 0.03)
        tx.draw_disk(a, 0.5, 0.5, 0.33, (150, 160, 170))
        tx.draw_disk(a, 0.5, 0.5, 0.46, (215, 215, 212), ring=0.05)
        return a

    return make


def mirror(rng):
    def make():
        y = np.linspace(0, 1, tx.T, dtype=np.float32)
        g = np.clip((np.add.outer(y, y) * 0.5) * 80 + 120, 0, 255)
        a = np.stack([g * 0.9, g * 0.97, g * 1.05], -1).clip(0, 255).astype(np.uint8)
        b = 5
        a[:b], a[-b:], a[:, :b], a[:, -b:] = (200, 200, 205), (200, 200, 205), (200, 200, 205), (200, 200, 205)
        return a

    return make


def glass(rng):
    def make():
        a = tx.flat(rng, (190, 215, 222), 0.05)
        b = 5
        a[:b], a[-b:], a[:, :b], a[:, -b:] = (150, 150, 155), (150, 150, 155), (150, 150, 155), (150, 150, 155)
        tx.draw_rect(a, 0.2, 0.1, 0.24, 0.9, (225, 240, 245))
        return a

    return make


def rug(rng):
    def make():
        c1 = tx.hsv(rng.uniform(0, 1), rng.uniform(0.4, 0.8), rng.uniform(0.35, 0.7))
        c2 = tx.hsv(rng.uniform(0, 1), rng.uniform(0.2, 0.6), rng.uniform(0.6, 0.9))
        a = tx.carpet(rng, c1)
        tx.draw_rect(a, 0.1, 0.1, 0.9, 0.9, c2)
        tx.draw_rect(a, 0.16, 0.16, 0.84, 0.84, c1)
        tx.draw_disk(a, 0.5, 0.5, 0.2, c2)
        return a

    return make


def sofa_seat(rng, c):
    def make():
        a = tx.fabric(rng, c)
        for k in (1, 2):
            tx.draw_rect(a, k / 3 - 0.008, 0, k / 3 + 0.008, 1, (0.7, 0.7, 0.7), mul=True)
        return a

    return make


def shelves(rng, wood):
    def make():
        a = tx.wood(rng, wood, planks=1, seams=False)
        for k in range(1, 5):
            tx.draw_rect(a, 0.04, k / 5 - 0.17, 0.96, k / 5 - 0.01, (0.35, 0.35, 0.35), mul=True)
            for j in range(8):
                c = tx.hsv(rng.uniform(0, 1), rng.uniform(0.3, 0.7), rng.uniform(0.3, 0.8))
                u = 0.06 + j * 0.11
                tx.draw_rect(a, u, k / 5 - 0.15 + rng.uniform(0, 0.04), u + 0.08, k / 5 - 0.01, c)
        return a

    return make
