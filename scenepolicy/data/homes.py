"""The in-memory model of one home, whatever its source (real AVD folder or simulator).

A home is a set of scan points; each point has 12 views 30 degrees apart, ordered clockwise
(``views[k + 1]`` is ``rotate_cw`` of ``views[k]``). A forward move from view ``(p, k)`` arrives
at view ``(p2, k2)`` of another point. Every point carries its scene label (the room the robot
stands in; views through a doorway may show another room).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path

VIEWS_PER_POINT = 12

ViewRef = tuple[int, int]  # (point index, view index 0..11)


@dataclass(frozen=True)
class ScanPoint:
    index: int
    cluster_id: str
    views: tuple[str, ...]
    position: tuple[float, float]  # ground-plane (x, z), metres
    label: str
    headings_deg: tuple[float, ...] = ()  # yaw of each view when known, else empty


@dataclass
class Home:
    name: str
    root: Path
    points: list[ScanPoint]
    forward: dict[ViewRef, ViewRef]
    view_of: dict[str, ViewRef] = field(default_factory=dict)
    labels: tuple[str, ...] = ()  # label set the home was labelled with
    notes: list[str] = field(default_factory=list)  # what the loader assumed (e.g. no poses)

    def __post_init__(self) -> None:
        if not self.view_of:
            self.view_of = {name: (p.index, k) for p in self.points for k, name in enumerate(p.views)}
        if not self.labels:
            self.labels = tuple(sorted({p.label for p in self.points}))

    def view_name(self, ref: ViewRef) -> str:
        return self.points[ref[0]].views[ref[1]]

    def image_path(self, ref_or_name: ViewRef | str) -> Path:
        name = ref_or_name if isinstance(ref_or_name, str) else self.view_name(ref_or_name)
        return self.root / "jpg_rgb" / name

    def label_of(self, ref: ViewRef) -> str:
        return self.points[ref[0]].label

    @staticmethod
    def rotated(ref: ViewRef, hops: int) -> ViewRef:
        """View after ``hops`` clockwise 30-degree steps (negative = counter-clockwise)."""
        return (ref[0], (ref[1] + hops) % VIEWS_PER_POINT)

    def all_views(self) -> list[ViewRef]:
        return [(p.index, k) for p in self.points for k in range(len(p.views))]

    def files_key(self) -> str:
        """Hash of the folder and of every view's name, size and mtime: the cache key of
        anything computed from the images (per-view features and probabilities)."""
        h = hashlib.sha256(str(Path(self.root).resolve()).encode())
        for p in self.points:
            for name in p.views:
                try:
                    st = os.stat(self.image_path(name))
                    h.update(f"{name}:{st.st_size}:{int(st.st_mtime)};".encode())
                except OSError:
                    h.update(f"{name}:missing;".encode())
        return h.hexdigest()[:16]

    def flat_index(self, ref: ViewRef) -> int:
        """Row of a view in per-home arrays (features, probabilities): point-major."""
        return ref[0] * VIEWS_PER_POINT + ref[1]
