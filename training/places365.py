"""Import the official Places365 ResNet-50 (``resnet50_places365.pth.tar``) as a SceneClassifier.

The file is a dict with ``state_dict`` whose keys carry a ``module.`` prefix (it was saved from
``nn.DataParallel``), a torchvision ResNet-50 with a 365-way ``fc``. Its classes map to target
labels: by default bathroom 45, bedroom 52, dining_room 121, kitchen 203, living_room 215
(indices of ``categories_places365.txt``, lines like ``/b/bathroom 45``). A mapping file gives
more: one line per target, ``target: source[, source...]`` with Places365 names (``bedroom:
bedroom, bedchamber, hotel_room``) or indices. A target with one source takes that class's
logit (a linear head = the selected rows of ``fc``); a target with several takes the
log-sum-exp of their logits, i.e. the summed probability. ``all_classes=True`` keeps all 365.

Input: ImageNet mean/std (the official model's); the project's one preprocessing (shorter side
to 224, centre crop) replaces Places' resize-256/crop-224.
"""

from __future__ import annotations

import re
from pathlib import Path

import torch

from scenepolicy.errors import UserError
from scenepolicy.preprocess import IMAGENET_MEAN, IMAGENET_STD, InputSpec
from scenepolicy.training.backbones.resnet import ResNet
from scenepolicy.training.classifier import FeatureBackbone, GroupedHead, SceneClassifier
from scenepolicy.training.checkpoints import read_torch_file

N_CLASSES = 365
DEFAULT_MAPPING: dict[str, list[int]] = {
    "bathroom": [45],
    "bedroom": [52],
    "dining_room": [121],
    "kitchen": [203],
    "living_room": [215],
}


def read_categories(path: str | Path) -> list[str]:
    """``categories_places365.txt`` -> 365 names (``/b/bathroom 45`` -> ``bathroom`` at 45)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: categories file not found (categories_places365.txt)")
    names: dict[int, str] = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        m = re.fullmatch(r"\s*(\S+)\s+(\d+)\s*", line)
        if not m:
            raise UserError(f"{path}:{n}: expected '/x/name index', got {line.strip()!r}")
        cat, idx = m.group(1), int(m.group(2))
        name = "/".join(cat.strip("/").split("/")[1:]) or cat.strip("/")
        names[idx] = name
    if sorted(names) != list(range(N_CLASSES)):
        raise UserError(f"{path}: {len(names)} categories with indices {min(names, default=None)}..{max(names, default=None)}; "
                        f"the Places365 head has {N_CLASSES} (0..{N_CLASSES - 1}): use categories_places365.txt")
    return [names[i] for i in range(N_CLASSES)]


def read_mapping(path: str | Path, categories: list[str] | None) -> dict[str, list[int]]:
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: mapping file not found")
    index = {c: i for i, c in enumerate(categories or [])}
    index.update({c.replace("/", "_"): i for i, c in enumerate(categories or [])})
    out: dict[str, list[int]] = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        if ":" not in line:
            raise UserError(f"{path}:{n}: expected 'target: source[, source...]', got {line!r}")
        target, rest = (x.strip() for x in line.split(":", 1))
        srcs = [s.strip() for s in rest.replace(",", " ").split() if s.strip()]
        if not target or not srcs:
            raise UserError(f"{path}:{n}: empty target or sources in {line!r}")
        ids = []
        for s in srcs:
            if s.isdigit():
                i = int(s)
            elif s.strip("/") in index or s.strip("/").split("/", 1)[-1] in index:
                s2 = s.strip("/")
                i = index.get(s2, index.get(s2.split("/", 1)[-1]))
            else:
                hint = "pass --categories categories_places365.txt to use names" if not categories else "check the spelling against categories_places365.txt"
                raise UserError(f"{path}:{n}: unknown Places365 class {s!r} ({hint})")
            if not 0 <= i < N_CLASSES:
                raise UserError(f"{path}:{n}: class index {i} outside 0..{N_CLASSES - 1}")
            ids.append(i)
        if target in out:
            raise UserError(f"{path}:{n}: target {target!r} listed twice")
        out[target] = ids
    if len(out) < 2:
        raise UserError(f"{path}: the mapping needs at least two targets")
    return out


def load_places365_state(path: str | Path) -> dict[str, torch.Tensor]:
    path = Path(path)
    obj = read_torch_file(path, "Places365 checkpoint", "resnet50_places365.pth.tar from the Places365 project")
    sd = obj.get("state_dict", obj) if isinstance(obj, dict) else None
    if not isinstance(sd, dict) or not sd:
        raise UserError(f"{path}: expected a dict with 'state_dict' (the official Places365 layout)")
    sd = {(k[7:] if k.startswith("module.") else k): v for k, v in sd.items()}
    fc = sd.get("fc.weight")
    if fc is None or tuple(fc.shape) != (N_CLASSES, 2048):
        raise UserError(f"{path}: not a Places365 ResNet-50 (fc.weight {None if fc is None else tuple(fc.shape)}, expected (365, 2048))")
    return sd


def import_places365(
    checkpoint: str | Path,
    categories: str | Path | None = None,
    mapping: str | Path | dict[str, list[int]] | None = None,
    all_classes: bool = False,
) -> SceneClassifier:
    sd = load_places365_state(checkpoint)
    net = ResNet("resnet50", N_CLASSES)
    try:
        net.load_state_dict(sd, strict=True)
    except RuntimeError as e:
        raise UserError(f"{checkpoint}: weights do not match ResNet-50 ({str(e).splitlines()[0]})") from None
    cats = read_categories(categories) if categories else None
    fc = net.fc
    if all_classes:
        if cats is None:
            raise UserError("--all-classes needs --categories categories_places365.txt for the label names")
        groups = [[i] for i in range(N_CLASSES)]
        labels = [c.replace("/", "_") for c in cats]
    else:
        if mapping is None:
            mp = DEFAULT_MAPPING
            if cats is not None:  # check the default indices against the user's file
                for t, ids in mp.items():
                    if cats[ids[0]] != t:
                        raise UserError(f"{categories}: class {ids[0]} is {cats[ids[0]]!r}, expected {t!r}; pass --mapping")
        elif isinstance(mapping, dict):
            mp = mapping
        else:
            mp = read_mapping(mapping, cats)
        labels, groups = list(mp), [list(v) for v in mp.values()]
    spec = InputSpec(mean=IMAGENET_MEAN, std=IMAGENET_STD)
    config = {"backbone": "resnet50", "source": "places365", "places365_checkpoint": str(checkpoint),
              "mapping": {lab: g for lab, g in zip(labels, groups)} if not all_classes else "all"}
    model = SceneClassifier(FeatureBackbone(net), labels, spec, config)
    if all(len(g) == 1 for g in groups):
        idx = [g[0] for g in groups]
        with torch.no_grad():
            model.head.weight.copy_(fc.weight[idx])
            model.head.bias.copy_(fc.bias[idx])
    else:
        model.head = GroupedHead.from_linear(fc, groups)
        model.config["grouped_head"] = groups
    return model.eval()
