"""The scene classifier: a backbone (image -> features) and a linear head (features -> logits).

The softmax over ``labels`` is the scene score (what Algorithm 1 compares to 0.5). Checkpoint:
``{"kind": "classifier", "config": {...}, "labels": [...], "input": InputSpec.to_dict(),
"state_dict": ...}`` (docs/ARCHITECTURE.md); ``config["backbone"]`` names the architecture.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
import torch.nn as nn

from scenepolicy.actions import DEFAULT_LABELS
from scenepolicy.errors import UserError
from scenepolicy.preprocess import InputSpec
from scenepolicy.training.backbones import BACKBONES, build_backbone
from scenepolicy.training.backbones import input_spec as backbone_input_spec
from scenepolicy.training.checkpoints import read_torch_file


class FeatureBackbone(nn.Module):
    """Wraps a Lite/ResNet network so that ``forward(image) -> pooled features (N, D)``."""

    def __init__(self, net: nn.Module):
        super().__init__()
        for attr in ("_fc", "fc"):  # the ImageNet classifier is not part of the scene model
            if isinstance(getattr(net, attr, None), nn.Linear):
                setattr(net, attr, nn.Identity())
        self.net = net
        self.name = net.name
        self.feature_dim = net.feature_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net.forward_features(x)

    # the split used by cached fine-tuning (Lite only)
    def stem_forward(self, x: torch.Tensor, upto: int) -> torch.Tensor:
        return self.net.stem_forward(x, upto)

    def tail_features(self, a: torch.Tensor, start: int) -> torch.Tensor:
        return self.net.tail_features(a, start)


class GroupedHead(nn.Module):
    """Linear layer to source classes, then log-sum-exp per target group (summed probability):
    the head of an imported classifier whose labels each cover several source classes."""

    def __init__(self, in_features: int, groups: list[list[int]]):
        super().__init__()
        self.groups = [list(map(int, g)) for g in groups]
        self.linear = nn.Linear(in_features, sum(len(g) for g in self.groups))
        self.bounds, a = [], 0
        for g in self.groups:
            self.bounds.append((a, a + len(g)))
            a += len(g)
        self.out_features = len(self.groups)

    @classmethod
    def from_linear(cls, fc: nn.Linear, groups: list[list[int]]) -> "GroupedHead":
        head = cls(fc.in_features, groups)
        flat = [i for g in head.groups for i in g]
        with torch.no_grad():
            head.linear.weight.copy_(fc.weight[flat])
            head.linear.bias.copy_(fc.bias[flat])
        return head

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        z = self.linear(f)
        return torch.stack([torch.logsumexp(z[:, a:b], dim=1) for a, b in self.bounds], dim=1)


class SceneClassifier(nn.Module):
    def __init__(self, backbone: nn.Module, labels: tuple[str, ...] | list[str], input_spec: InputSpec, config: dict | None = None):
        super().__init__()
        if not isinstance(backbone, FeatureBackbone):
            backbone = FeatureBackbone(backbone)
        labels = tuple(labels)
        if len(labels) < 2 or len(set(labels)) != len(labels):
            raise UserError(f"labels must be at least two distinct names, got {list(labels)}")
        self.backbone = backbone
        self.feature_dim = backbone.feature_dim
        self.head = nn.Linear(self.feature_dim, len(labels))
        self.labels = labels
        self.input_spec = input_spec
        self.config = dict(config or {})
        self.config.setdefault("backbone", backbone.name)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Logits (N, C); ``scores`` gives the softmax."""
        return self.head(self.backbone(x))

    @torch.no_grad()
    def scores(self, x: torch.Tensor) -> torch.Tensor:
        return torch.softmax(self.forward(x), dim=1)


def build_classifier(
    backbone: str = "efficientnet_lite0",
    labels: tuple[str, ...] | list[str] = DEFAULT_LABELS,
    pretrained: bool | str | Path | None = True,
    size: int | None = None,
    config: dict | None = None,
) -> SceneClassifier:
    net = build_backbone(backbone, pretrained)
    cfg = {"backbone": backbone, **(config or {})}
    return SceneClassifier(net, labels, backbone_input_spec(backbone, size), cfg)


def save_classifier(path: str | Path, model: SceneClassifier, config: dict[str, Any] | None = None) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cfg = {**model.config, **(config or {})}
    cfg["backbone"] = model.backbone.name
    cfg["feature_dim"] = model.feature_dim
    ckpt = {
        "kind": "classifier",
        "config": cfg,
        "labels": list(model.labels),
        "input": model.input_spec.to_dict(),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(ckpt, tmp)
    tmp.replace(path)
    return path


def load_classifier(path: str | Path) -> SceneClassifier:
    path = Path(path)
    ckpt = read_torch_file(path, "classifier checkpoint", "train one with `scenepolicy train classifier`")
    if not isinstance(ckpt, dict) or ckpt.get("kind") != "classifier":
        kind = ckpt.get("kind") if isinstance(ckpt, dict) else type(ckpt).__name__
        raise UserError(f"{path}: not a classifier checkpoint (kind {kind!r}); pass a file written by `scenepolicy train classifier` or `scenepolicy import places365`")
    cfg, labels, sd = ckpt.get("config", {}), ckpt.get("labels"), ckpt.get("state_dict")
    name = cfg.get("backbone")
    if name not in BACKBONES:
        raise UserError(f"{path}: unknown backbone {name!r} in config (known: {', '.join(BACKBONES)})")
    if not labels or sd is None:
        raise UserError(f"{path}: checkpoint lacks labels or state_dict")
    groups = cfg.get("grouped_head")
    n_out = len(groups) if groups else (sd["head.weight"].shape[0] if "head.weight" in sd else None)
    if n_out != len(labels):
        raise UserError(f"{path}: {len(labels)} labels but the head has {n_out} outputs: the checkpoint is inconsistent")
    model = SceneClassifier(build_backbone(name, False), labels, InputSpec.from_dict(ckpt["input"]), cfg)
    if groups:
        model.head = GroupedHead(model.feature_dim, groups)
    try:
        model.load_state_dict(sd, strict=True)
    except RuntimeError as e:
        raise UserError(f"{path}: weights do not match backbone {name} ({str(e).splitlines()[0]})") from None
    model.eval()
    return model


def read_labels_arg(value: str | list[str] | None, default: tuple[str, ...] = DEFAULT_LABELS) -> tuple[str, ...]:
    """``--labels``: names separated by commas/spaces, or the path of a file with one label per line."""
    if value is None:
        return tuple(default)
    if isinstance(value, (list, tuple)):
        parts: list[str] = []
        for v in value:
            parts += read_labels_arg(v, default)
        labels = tuple(parts)
    else:
        p = Path(value)
        if p.is_file():
            labels = tuple(ln.strip() for ln in p.read_text().splitlines() if ln.strip() and not ln.startswith("#"))
            if not labels:
                raise UserError(f"{p}: label file is empty (write one label per line)")
        else:
            labels = tuple(x for x in value.replace(",", " ").split() if x)
    if len(labels) < 2 or len(set(labels)) != len(labels):
        raise UserError(f"--labels {value}: need at least two distinct labels, got {list(labels)}")
    return labels
