"""Backbones in plain PyTorch (no torchvision): ``build_backbone(name, pretrained)``.

Each backbone has ``forward_features(x) -> (N, feature_dim)`` and ``feature_dim``; the
``input_spec(name)`` says the preprocessing its weights expect.
"""

from __future__ import annotations

from pathlib import Path

from scenepolicy.errors import UserError
from scenepolicy.preprocess import IMAGENET_MEAN, IMAGENET_STD, InputSpec

LITE = ("efficientnet_lite0", "efficientnet_lite1", "efficientnet_lite2")
RESNETS = ("resnet18", "resnet50")
BACKBONES = LITE + RESNETS


def build_backbone(name: str, pretrained: bool | str | Path | None = True):
    """``pretrained``: True = the package weights (Lite only), a path = that file, False/None = random."""
    if name in LITE:
        from scenepolicy.training.backbones.lite0 import efficientnet_lite

        return efficientnet_lite(name, pretrained=pretrained if pretrained else False)
    if name in RESNETS:
        from scenepolicy.training.backbones.resnet import resnet

        if pretrained is True:
            pretrained = None  # no ImageNet ResNet weights ship with the project
        return resnet(name, pretrained=pretrained)
    raise UserError(f"unknown backbone {name!r}: choose from {', '.join(BACKBONES)}")


def input_spec(name: str, size: int | None = None) -> InputSpec:
    if name in LITE:
        from scenepolicy.training.backbones.lite0 import input_spec as lite_spec

        spec = lite_spec(name)
    elif name in RESNETS:
        spec = InputSpec(mean=IMAGENET_MEAN, std=IMAGENET_STD)
    else:
        raise UserError(f"unknown backbone {name!r}: choose from {', '.join(BACKBONES)}")
    if size:
        spec = InputSpec(height=size, width=size, mean=spec.mean, std=spec.std)
    return spec
