"""Which label each simulated room type carries: ``type=label`` pairs, several types may share a
label and types may be left out (a left-out type is never built). Room types with furniture rules
of their own are the five of ``sim.plan.SCENE_TYPES``; any other type (``office``, ``lab``...) is
built with generic furniture (``sim.furnishing.GENERIC``). Photo panels are drawn per label
(``--photos DIR/<label>/*.jpg``)."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

from scenepolicy.errors import UserError
from scenepolicy.sim.plan import SCENE_TYPES

NAME_RE = re.compile(r"^[a-z0-9][a-z0-9_-]{0,63}$")
NAME_RULE = "1-64 characters of lower-case a-z, 0-9, '_' and '-', starting with a letter or digit"
RESERVED_LABELS = ("unknown",)  # the service's answer below a confidence threshold


@dataclass(frozen=True)
class LabelMap:
    pairs: tuple[tuple[str, str], ...]  # (room type, label), in the order given

    @property
    def types(self) -> tuple[str, ...]:
        return tuple(t for t, _ in self.pairs)

    @property
    def labels(self) -> tuple[str, ...]:
        """The label set, sorted (the order a classifier trained on class folders has)."""
        return tuple(sorted({lab for _, lab in self.pairs}))

    def label_of(self, room_type: str) -> str:
        return dict(self.pairs)[room_type]

    @property
    def is_default(self) -> bool:
        return self.pairs == DEFAULT_MAP.pairs

    def as_dict(self) -> dict[str, str]:
        return dict(self.pairs)


DEFAULT_MAP = LabelMap(tuple((t, t) for t in SCENE_TYPES))


def _check(name: str, what: str, source: str) -> str:
    if not NAME_RE.match(name):
        raise UserError(f"--label-map {source}: {what} {name!r} must be {NAME_RULE}")
    return name


def parse_label_map(text: str) -> LabelMap:
    """``bathroom=bathroom,kitchen=kitchen,office=work`` or a JSON file ``{"office": "work", ...}``."""
    src = str(text)
    path = Path(src)
    if src.endswith(".json") or path.is_file():
        try:
            raw = json.loads(path.read_text())
        except FileNotFoundError:
            raise UserError(f"--label-map {src}: file not found") from None
        except (OSError, ValueError) as e:
            raise UserError(f"--label-map {src}: not a JSON object of room type -> label ({e})") from None
        if not isinstance(raw, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in raw.items()):
            raise UserError(f"--label-map {src}: must be a JSON object of room type -> label (strings)")
        items = list(raw.items())
    else:
        items = []
        for part in (p.strip() for p in src.split(",")):
            if not part:
                continue
            if part.count("=") != 1:
                raise UserError(f"--label-map {src!r}: {part!r} is not TYPE=LABEL (e.g. bathroom=bathroom,office=work)")
            items.append(tuple(s.strip() for s in part.split("=")))
    if not items:
        raise UserError(f"--label-map {src!r}: no room types (give TYPE=LABEL pairs, comma-separated)")
    seen: set[str] = set()
    pairs = []
    for room_type, label in items:
        _check(room_type, "room type", src)
        _check(label, "label", src)
        if label in RESERVED_LABELS:
            raise UserError(f"--label-map {src}: label {label!r} is reserved (the service's answer below a threshold)")
        if room_type in seen:
            raise UserError(f"--label-map {src}: room type {room_type!r} is given twice")
        seen.add(room_type)
        pairs.append((room_type, label))
    return LabelMap(tuple(pairs))
