"""Procedural textures and the texture atlas the ray caster samples.

Every texture is a ``T x T`` RGB uint8 tile. Surfaces either tile a texture in world units
(walls, floors: a plank is always the same size in metres, whatever the room) or stretch one
over a face (a wardrobe front, a stove top), which is what makes objects recognisable.
All randomness comes from the ``numpy.random.Generator`` passed in, so a seed fixes the pixels.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass, field

import numpy as np
from PIL import Image

T = 128  # texels per side of every atlas tile


def _clip(a: np.ndarray) -> np.ndarray:
    return np.clip(a, 0, 255).astype(np.uint8)


def smooth_noise(rng: np.random.Generator, cells: int, size: int = T) -> np.ndarray:
    """Value noise in [-1, 1]: a ``cells x cells`` random grid upsampled bicubically, tileable."""
    g = rng.uniform(-1.0, 1.0, (cells, cells)).astype(np.float32)
    g = np.tile(g, (3, 3))  # wrap so the tile edges match
    img = Image.fromarray(g, mode="F").resize((size * 3, size * 3), Image.BICUBIC)
    a = np.asarray(img, dtype=np.float32)[size : 2 * size, size : 2 * size]
    return np.clip(a, -1.0, 1.0)


def rgb(c: tuple[float, float, float]) -> np.ndarray:
    return np.asarray(c, dtype=np.float32).reshape(1, 1, 3)


def hsv(h: float, s: float, v: float) -> tuple[float, float, float]:
    r, g, b = colorsys.hsv_to_rgb(h % 1.0, min(max(s, 0.0), 1.0), min(max(v, 0.0), 1.0))
    return (r * 255.0, g * 255.0, b * 255.0)


def jitter(rng: np.random.Generator, c: tuple[float, float, float], amount: float = 12.0) -> tuple[float, float, float]:
    d = rng.uniform(-amount, amount, 3)
    return tuple(float(min(max(c[i] + d[i], 0.0), 255.0)) for i in range(3))  # type: ignore[return-value]


def flat(rng: np.random.Generator, c, grain: float = 0.05, cells: int = 8) -> np.ndarray:
    """A plain colour with a little low-frequency variation (paint, plastic)."""
    n = smooth_noise(rng, cells)[..., None]
    return _clip(rgb(c) * (1.0 + grain * n))


def wallpaper(rng: np.random.Generator, c1, c2) -> np.ndarray:
    """Vertical stripes (one tile = one repeat)."""
    x = np.arange(T)
    n_stripes = int(rng.integers(2, 6))
    stripe = ((x * n_stripes * 2) // T) % 2
    base = np.where(stripe[None, :, None] == 0, rgb(c1), rgb(c2))
    base = np.broadcast_to(base, (T, T, 3))
    return _clip(base * (1.0 + 0.04 * smooth_noise(rng, 8)[..., None]))


def wood(rng: np.random.Generator, c, planks: int = 4, seams: bool = True) -> np.ndarray:
    """Planks running along u, each with its own tint and stretched grain."""
    out = np.empty((T, T, 3), np.float32)
    h = T // planks
    grain = smooth_noise(rng, 32)
    grain = np.asarray(Image.fromarray(grain, mode="F").resize((T, T // 8)).resize((T, T)), np.float32)
    for i in range(planks):
        tint = 1.0 + rng.uniform(-0.12, 0.12)
        out[i * h : (i + 1) * h] = rgb(c) * tint
    out *= 1.0 + 0.10 * grain[..., None]
    if seams:
        out[::h] *= 0.55
        off = rng.integers(0, T, planks)
        for i in range(planks):
            out[i * h : (i + 1) * h, off[i] : off[i] + 1] *= 0.6
    return _clip(out)


def tiles(rng: np.random.Generator, c, grout, n: int = 4) -> np.ndarray:
    out = np.empty((T, T, 3), np.float32)
    s = T // n
    for i in range(n):
        for j in range(n):
            out[i * s : (i + 1) * s, j * s : (j + 1) * s] = rgb(c) * (1.0 + rng.uniform(-0.05, 0.05))
    out *= 1.0 + 0.03 * smooth_noise(rng, 16)[..., None]
    g = max(2, s // 12)
    for k in range(n):
        out[k * s : k * s + g] = rgb(grout)
        out[:, k * s : k * s + g] = rgb(grout)
    return _clip(out)


def carpet(rng: np.random.Generator, c) -> np.ndarray:
    n = rng.normal(0.0, 1.0, (T, T)).astype(np.float32)
    return _clip(rgb(c) * (1.0 + 0.07 * n[..., None] + 0.06 * smooth_noise(rng, 6)[..., None]))


def fabric(rng: np.random.Generator, c) -> np.ndarray:
    y, x = np.mgrid[0:T, 0:T]
    weave = ((x // 2 + y // 2) % 2).astype(np.float32) * 0.05
    return _clip(rgb(c) * (0.97 + weave[..., None] + 0.05 * smooth_noise(rng, 10)[..., None]))


def metal(rng: np.random.Generator, c) -> np.ndarray:
    brushed = np.asarray(Image.fromarray(smooth_noise(rng, 64), mode="F").resize((T, 4)).resize((T, T)), np.float32)
    y = np.linspace(1.08, 0.92, T, dtype=np.float32)[:, None]
    return _clip(rgb(c) * (y[..., None] + 0.04 * brushed[..., None]))


def draw_rect(a: np.ndarray, u0: float, v0: float, u1: float, v1: float, c, mul: bool = False) -> None:
    """Paint (or darken with ``mul``) a rectangle given in [0, 1] tile coordinates (u right, v down)."""
    r0, r1 = int(v0 * T), max(int(v0 * T) + 1, int(v1 * T))
    c0, c1 = int(u0 * T), max(int(u0 * T) + 1, int(u1 * T))
    if mul:
        a[r0:r1, c0:c1] = _clip(a[r0:r1, c0:c1] * np.asarray(c, np.float32))
    else:
        a[r0:r1, c0:c1] = np.asarray(c, np.uint8)


def draw_disk(a: np.ndarray, cu: float, cv: float, r: float, c, ring: float = 0.0) -> None:
    y, x = (np.mgrid[0:T, 0:T] + 0.5) / T
    d = np.hypot(x - cu, y - cv)
    m = d <= r if ring <= 0 else (d <= r) & (d >= r - ring)
    a[m] = np.asarray(c, np.uint8)


def frame_image(photo: Image.Image, border_rgb=(40, 32, 26)) -> np.ndarray:
    """A photo resized to a tile with a dark frame around it (a picture on the wall)."""
    img = photo.convert("RGB").resize((T, T), Image.BILINEAR)
    a = np.array(img, dtype=np.uint8)
    b = max(3, T // 22)
    a[:b], a[-b:], a[:, :b], a[:, -b:] = border_rgb, border_rgb, border_rgb, border_rgb
    return a


@dataclass
class Atlas:
    """All tiles of one home, addressed by index; ``key`` lookups reuse identical tiles."""

    tiles: list[np.ndarray] = field(default_factory=list)
    keys: dict[str, int] = field(default_factory=dict)

    def add(self, tile: np.ndarray, key: str | None = None) -> int:
        if key is not None and key in self.keys:
            return self.keys[key]
        assert tile.shape == (T, T, 3) and tile.dtype == np.uint8, tile.shape
        self.tiles.append(np.ascontiguousarray(tile))
        idx = len(self.tiles) - 1
        if key is not None:
            self.keys[key] = idx
        return idx

    def array(self) -> np.ndarray:
        """Flat (N*T*T, 3) uint8 array for one-gather sampling: index (tex*T + row)*T + col."""
        return np.stack(self.tiles).reshape(-1, 3)
