"""Policy networks: 6 Q-values (``scenepolicy.actions.ACTIONS`` order) for a pair of images.

- ``TwoInputPolicy`` (policy kind ``two_input``, the paper's network): two ResNet-18 feature
  extractors without fc (512-d each, torchvision state_dict names), concat 1024-d
  [+ ``prev_probs``], one linear layer to 6. ``forward(image_prev, image_cur[, prev_probs])``.
- ``SiamesePolicy`` (policy kind ``shared_backbone``, the default): one backbone applied to both
  images (the classifier's EfficientNet-Lite0, frozen by default, so serving caches the previous
  image's features and runs one backbone pass per frame) + ``PolicyHead``, a small MLP on
  [f_prev, f_cur] and optionally |f_prev - f_cur|, f_prev * f_cur and the previous node's label
  distribution ``prev_probs``. ``.head(f_prev, f_cur[, prev_probs]) -> q`` is what export turns
  into the ``policy_head`` graph. ``.backbone`` is None when the policy uses the classifier's
  frozen backbone, else the policy's own fine-tuned copy (exported as ``policy_backbone``).

``save_policy`` / ``load_policy`` write / read the checkpoint dict of docs/ARCHITECTURE.md.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Sequence

import torch
from torch import nn

from scenepolicy.actions import INHERIT, N_ACTIONS
from scenepolicy.errors import UserError
from scenepolicy.labelling import LabellingRule
from scenepolicy.training.checkpoints import read_torch_file

HEAD_PARTS = ("prev", "cur", "absdiff", "prod", "prev_probs")
MASKED_Q = -1.0e4  # constant Q of an action a head cannot take (VSM: inherit)


@dataclass
class HeadConfig:
    feature_dim: int = 1280
    n_labels: int = 5
    parts: tuple[str, ...] = ("prev", "cur")
    hidden: int = 0  # 0 = one linear layer (the paper's head), else one hidden ReLU layer
    proj: int = 0  # > 0: a shared linear projection of f_prev and f_cur to this size before the parts
    dropout: float = 0.0
    n_outputs: int = N_ACTIONS  # 5 for VSM (rotations only); inherit is then padded with MASKED_Q
    normalize: bool = True  # LayerNorm-free standardisation of features by stored mean/std

    def __post_init__(self) -> None:
        self.parts = tuple(self.parts)
        bad = [p for p in self.parts if p not in HEAD_PARTS]
        if bad or not self.parts:
            raise ValueError(f"head parts {bad or '()'} unknown: choose from {HEAD_PARTS}")
        if self.n_outputs not in (INHERIT, N_ACTIONS):
            raise ValueError("n_outputs must be 5 (rotations only) or 6")

    @property
    def uses_prev_probs(self) -> bool:
        return "prev_probs" in self.parts

    @property
    def in_dim(self) -> int:
        f = self.proj if self.proj > 0 else self.feature_dim
        return sum(self.n_labels if p == "prev_probs" else f for p in self.parts)


class PolicyHead(nn.Module):
    """q = MLP(concat(parts)); features are standardised with buffers ``mean``/``std`` (set from
    training features by ``set_feature_stats``; identity until then)."""

    def __init__(self, cfg: HeadConfig):
        super().__init__()
        self.cfg = cfg
        self.register_buffer("mean", torch.zeros(cfg.feature_dim))
        self.register_buffer("std", torch.ones(cfg.feature_dim))
        d = cfg.in_dim
        self.proj = nn.Linear(cfg.feature_dim, cfg.proj) if cfg.proj > 0 else None
        if cfg.hidden > 0:
            self.net = nn.Sequential(
                nn.Linear(d, cfg.hidden), nn.ReLU(), nn.Dropout(cfg.dropout), nn.Linear(cfg.hidden, cfg.n_outputs)
            )
        else:
            self.net = nn.Sequential(nn.Dropout(cfg.dropout), nn.Linear(d, cfg.n_outputs))

    @property
    def uses_prev_probs(self) -> bool:
        return self.cfg.uses_prev_probs

    def set_feature_stats(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        self.mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.std.copy_(torch.as_tensor(std, dtype=torch.float32).clamp_min(1e-6))

    def forward(self, f_prev: torch.Tensor, f_cur: torch.Tensor, prev_probs: torch.Tensor | None = None) -> torch.Tensor:
        if self.cfg.normalize:
            f_prev = (f_prev - self.mean) / self.std
            f_cur = (f_cur - self.mean) / self.std
        if self.proj is not None:
            f_prev, f_cur = self.proj(f_prev), self.proj(f_cur)
        xs = []
        for p in self.cfg.parts:
            if p == "prev":
                xs.append(f_prev)
            elif p == "cur":
                xs.append(f_cur)
            elif p == "absdiff":
                xs.append((f_prev - f_cur).abs())
            elif p == "prod":
                xs.append(f_prev * f_cur)
            else:
                if prev_probs is None:
                    raise ValueError("this policy head needs prev_probs (the previous node's label distribution)")
                xs.append(prev_probs)
        q = self.net(torch.cat(xs, dim=1))
        if self.cfg.n_outputs == INHERIT:
            q = torch.cat([q, torch.full_like(q[:, :1], MASKED_Q)], dim=1)
        return q


class SiamesePolicy(nn.Module):
    policy_kind = "shared_backbone"

    def __init__(self, head_cfg: HeadConfig, backbone: nn.Module | None = None):
        super().__init__()
        self.head = PolicyHead(head_cfg)
        self.backbone = backbone
        self.labelling = LabellingRule()
        self.variant = "siamese"
        self.labels: tuple[str, ...] = ()

    @property
    def uses_prev_probs(self) -> bool:
        return self.head.uses_prev_probs

    def features(self, image: torch.Tensor) -> torch.Tensor:
        if self.backbone is None:
            raise ValueError("this policy uses the classifier's backbone: pass features to .head instead")
        fn = getattr(self.backbone, "forward_features", self.backbone)
        return fn(image)

    def forward(self, image_prev: torch.Tensor, image_cur: torch.Tensor, prev_probs: torch.Tensor | None = None) -> torch.Tensor:
        both = self.features(torch.cat([image_prev, image_cur], dim=0))
        n = image_prev.shape[0]
        return self.head(both[:n], both[n:], prev_probs)


# --- ResNet-18 trunk: training/backbones/resnet.py without its fc ---------------------------


def resnet18_features(weights: str | Path | None = None) -> nn.Module:
    """ResNet-18 trunk, (N, 3, H, W) -> (N, 512), torchvision key names; ``weights``: a
    torchvision ``resnet18-*.pth``. None trains from scratch (no ImageNet ResNet-18 ships offline)."""
    from scenepolicy.training.backbones.resnet import resnet

    model = resnet("resnet18", weights)
    model.fc = nn.Identity()  # forward() = fc(forward_features(x)) = the pooled 512-d features
    return model


class TwoInputPolicy(nn.Module):
    policy_kind = "two_input"

    def __init__(self, n_labels: int = 5, use_prev_probs: bool = False, weights: str | Path | None = None):
        super().__init__()
        self.extractor_prev = resnet18_features(weights)
        self.extractor_cur = resnet18_features(weights)
        self.n_labels = n_labels
        self._uses_prev_probs = use_prev_probs
        self.fc = nn.Linear(1024 + (n_labels if use_prev_probs else 0), N_ACTIONS)
        self.labelling = LabellingRule()
        self.variant = "paper"
        self.labels: tuple[str, ...] = ()

    @property
    def uses_prev_probs(self) -> bool:
        return self._uses_prev_probs

    def forward(self, image_prev: torch.Tensor, image_cur: torch.Tensor, prev_probs: torch.Tensor | None = None) -> torch.Tensor:
        x = [self.extractor_prev(image_prev), self.extractor_cur(image_cur)]
        if self._uses_prev_probs:
            if prev_probs is None:
                raise ValueError("this policy needs prev_probs")
            x.append(prev_probs)
        return self.fc(torch.cat(x, dim=1))


# --- checkpoints ---------------------------------------------------------------------------------


def save_policy(
    path: str | Path,
    model: nn.Module,
    *,
    variant: str,
    config: dict,
    labels: Sequence[str],
    labelling: LabellingRule,
    classifier: str | dict | None,
    metrics: dict | None = None,
) -> Path:
    """Write the policy checkpoint dict (docs/ARCHITECTURE.md "Checkpoints")."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(model, SiamesePolicy):
        arch: dict[str, Any] = {"class": "SiamesePolicy", "head": asdict(model.head.cfg), "own_backbone": model.backbone is not None}
        if model.backbone is not None:
            arch["backbone_name"] = getattr(model.backbone, "name", None)
    elif isinstance(model, TwoInputPolicy):
        arch = {"class": "TwoInputPolicy", "n_labels": model.n_labels, "use_prev_probs": model.uses_prev_probs}
    else:
        raise TypeError(f"cannot save {type(model).__name__} as a policy")
    ckpt = {
        "kind": "policy",
        "variant": variant,
        "policy_kind": model.policy_kind,
        "config": config,
        "labels": list(labels),
        "uses_prev_probs": bool(model.uses_prev_probs),
        "labelling": labelling.to_dict(),
        "architecture": arch,
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "classifier": classifier,
        "metrics": metrics or {},
    }
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(ckpt, tmp)
    tmp.replace(path)
    return path


def _build_backbone(name: str | None) -> nn.Module:
    """An untrained copy of the classifier's backbone architecture (weights come from the checkpoint)."""
    from scenepolicy.training.backbones import build_backbone
    from scenepolicy.training.classifier import FeatureBackbone

    return FeatureBackbone(build_backbone(name or "efficientnet_lite0", False))


def load_policy(path: str | Path) -> nn.Module:
    """Read a policy checkpoint; returns the module with ``.policy_kind``, ``.uses_prev_probs``,
    ``.labelling``, ``.variant``, ``.labels``, ``.config``, ``.classifier_ref``, ``.metrics``."""
    path = Path(path)
    ckpt = read_torch_file(path, "policy checkpoint", "train one with `scenepolicy train policy`")
    if not isinstance(ckpt, dict) or ckpt.get("kind") != "policy":
        raise UserError(f"{path}: not a policy checkpoint (kind={ckpt.get('kind') if isinstance(ckpt, dict) else type(ckpt).__name__!r})")
    arch = ckpt.get("architecture") or {}
    if arch.get("class") == "SiamesePolicy":
        backbone = _build_backbone(arch.get("backbone_name")) if arch.get("own_backbone") else None
        model: nn.Module = SiamesePolicy(HeadConfig(**arch["head"]), backbone)
    elif arch.get("class") == "TwoInputPolicy":
        model = TwoInputPolicy(arch["n_labels"], arch["use_prev_probs"])
    else:
        raise UserError(f"{path}: unknown policy architecture {arch.get('class')!r}")
    try:
        model.load_state_dict(ckpt["state_dict"])
    except RuntimeError as e:
        raise UserError(f"{path}: weights do not match the stored architecture ({str(e)[:200]})") from None
    model.labelling = LabellingRule.from_dict(ckpt.get("labelling"))
    model.variant = ckpt.get("variant", "")
    model.labels = tuple(ckpt.get("labels", ()))
    model.config = ckpt.get("config", {})
    model.classifier_ref = ckpt.get("classifier")
    model.metrics = ckpt.get("metrics", {})
    model.eval()
    return model


def head_q_fn(head: nn.Module):
    """numpy policy_fn for ``training.paper.walk``: works on single rows (D,) or batches (N, D)."""

    @torch.no_grad()
    def fn(f_prev, f_cur, prev_probs):
        single = f_cur.ndim == 1
        a = torch.as_tensor(f_prev, dtype=torch.float32).reshape(-1, f_cur.shape[-1])
        b = torch.as_tensor(f_cur, dtype=torch.float32).reshape(-1, f_cur.shape[-1])
        c = torch.as_tensor(prev_probs, dtype=torch.float32).reshape(b.shape[0], -1)
        q = head(a, b, c).numpy()
        return q[0] if single else q

    return fn

