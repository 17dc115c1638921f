"""Tiny synthetic homes and per-view arrays for the walk, DQN and gym tests: a grid of points whose
views face 30*k degrees, and features / classifier probabilities drawn around room prototypes."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scenepolicy.data.homes import Home, ScanPoint

LABELS = ("bathroom", "bedroom", "dining_room", "kitchen", "living_room")


def synthetic_home(name="Home_900_1", rows=4, cols=6, rooms=(0, 0, 1, 1, 3, 3), root: Path | None = None, view_names=None) -> Home:
    """A grid of points; view k faces 30*k degrees; forward along the axis-aligned views."""
    points = []
    idx = {}
    for r in range(rows):
        for c in range(cols):
            i = len(points)
            idx[(r, c)] = i
            views = tuple(view_names(i, k) if view_names else f"{i:06d}{k:02d}.jpg" for k in range(12))
            points.append(ScanPoint(i, str(i), views, (c * 0.5, r * 0.5), LABELS[rooms[c]]))
    forward = {}
    step = {0: (0, 1), 3: (1, 0), 6: (0, -1), 9: (-1, 0)}
    for (r, c), i in idx.items():
        for k, (dr, dc) in step.items():
            j = idx.get((r + dr, c + dc))
            if j is not None:
                forward[(i, k)] = (j, k)
    return Home(name=name, root=root or Path("/nonexistent") / name, points=points, forward=forward, labels=LABELS)


@dataclass(frozen=True)
class Arrays:
    features: np.ndarray
    probs: np.ndarray


def synthetic_arrays(home: Home, dim=16, seed=0, sharp=2.0) -> Arrays:
    """Features = room prototype + view noise; probs = a noisy classifier (about 60% right)."""
    rng = np.random.default_rng(seed)
    protos = rng.normal(size=(len(LABELS), dim))
    n = len(home.points) * 12
    truth = np.repeat([LABELS.index(p.label) for p in home.points], 12)
    feats = protos[truth] + rng.normal(scale=1.0, size=(n, dim))
    logits = sharp * np.eye(len(LABELS))[truth] + rng.normal(scale=1.2, size=(n, len(LABELS)))
    probs = np.exp(logits) / np.exp(logits).sum(1, keepdims=True)
    return Arrays(feats.astype(np.float32), probs.astype(np.float32))
