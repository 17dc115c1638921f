"""Tiny random-weight bundles for tests (service, clients, evaluation, export itself).

``make_tiny_bundle`` builds small torch models with the interfaces of the real ones (a conv
backbone image -> features, a classifier head features -> logits, a policy head or a two-input
policy network) and runs them through the real exporter (``export.bundle_builder.build_bundle``:
dynamo export, parity check against torch, int8 quantisation if asked), so the bundle is what
``scenepolicy export`` would write for such models. Parity and calibration use deterministic
synthetic frames (smooth colour fields: these models are untrained, there is nothing to learn
from real photos).

Exporting takes a few seconds, so finished bundles are cached (keyed by every argument, the
torch/onnx versions and the source of the export code) under ``$SCENEPOLICY_TINY_CACHE`` or the
system temp folder, and copied to ``out_dir``: later calls take well under a second. Pass
``cache=False`` to always export.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from scenepolicy.actions import DEFAULT_LABELS, N_ACTIONS
from scenepolicy.labelling import LabellingRule
from scenepolicy.preprocess import InputSpec

FEATURE_DIM = 16
# the files whose code shapes the bundle: a change to any of them rebuilds the cached one
_ROOT = Path(__file__).resolve().parents[1]
_SOURCES = ("export/tiny_bundle.py", "export/bundle_builder.py", "training/onnx_graphs.py", "export/parity.py", "export/build_traces.py",
            "export/quantize.py", "export/provenance.py", "scenepolicy/bundle/schema.py", "scenepolicy/bundle/loader.py",
            "scenepolicy/bundle/writer.py", "scenepolicy/onnx_session.py")


def tiny_models(kind: str = "shared_backbone", labels=DEFAULT_LABELS, size: int = 32, seed: int = 0,
                uses_prev_probs: bool = True, labelling: LabellingRule = LabellingRule("bayes", 0.9)):
    """The random-weight torch ``(classifier, policy)`` that ``make_tiny_bundle`` exports."""
    import torch
    from torch import nn

    class TinyBackbone(nn.Module):
        """image (N,3,S,S) -> features (N,16): two strided convs, BN, ReLU, global mean pool."""

        def __init__(self):
            super().__init__()
            self.body = nn.Sequential(
                nn.Conv2d(3, 8, 3, stride=2, padding=1),
                nn.BatchNorm2d(8),
                nn.ReLU(),
                nn.Conv2d(8, FEATURE_DIM, 3, stride=2, padding=1),
                nn.ReLU(),
            )

        def forward(self, image):
            return self.body(image).mean(dim=(2, 3))

    class TinyClassifier(nn.Module):
        def __init__(self):
            super().__init__()
            self.backbone = TinyBackbone()
            self.head = nn.Linear(FEATURE_DIM, len(labels))
            self.labels = tuple(labels)
            self.input_spec = InputSpec(height=size, width=size)
            self.feature_dim = FEATURE_DIM

        def forward(self, image):
            return self.head(self.backbone(image))

    n_state = 2 * FEATURE_DIM + (len(labels) if uses_prev_probs else 0)

    class TinyHead(nn.Module):
        def __init__(self):
            super().__init__()
            self.mlp = nn.Sequential(nn.Linear(n_state, 32), nn.ReLU(), nn.Linear(32, N_ACTIONS))

        def forward(self, f_prev, f_cur, prev_probs=None):
            parts = [f_prev, f_cur] + ([prev_probs] if uses_prev_probs else [])
            return self.mlp(torch.cat(parts, dim=1))

    class TinySharedPolicy(nn.Module):
        policy_kind = "shared_backbone"

        def __init__(self):
            super().__init__()
            self.head = TinyHead()
            self.backbone = None
            self.uses_prev_probs = uses_prev_probs
            self.labelling = labelling
            self.labels = tuple(labels)
            self.variant = "tiny_shared"

    class TinyTwoInputPolicy(nn.Module):
        policy_kind = "two_input"

        def __init__(self):
            super().__init__()
            self.backbone_prev = TinyBackbone()
            self.backbone_cur = TinyBackbone()
            self.head = TinyHead()
            self.uses_prev_probs = uses_prev_probs
            self.labelling = labelling
            self.labels = tuple(labels)
            self.variant = "tiny_two_input"

        def forward(self, image_prev, image_cur, prev_probs=None):
            return self.head(self.backbone_prev(image_prev), self.backbone_cur(image_cur), prev_probs)

    torch.manual_seed(seed)
    classifier = TinyClassifier()
    policy = TinySharedPolicy() if kind == "shared_backbone" else TinyTwoInputPolicy()
    # Give BatchNorm non-trivial statistics so the export really has to fold them.
    with torch.no_grad():
        for m in list(classifier.modules()) + list(policy.modules()):
            if isinstance(m, nn.BatchNorm2d):
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.5, 1.5)
    return classifier.eval(), policy.eval()


def synthetic_frames(n: int, size: int, seed: int = 0, spec: InputSpec | None = None) -> np.ndarray:
    """``n`` deterministic smooth colour images, preprocessed like real ones: (n,3,size,size)."""
    spec = spec or InputSpec(height=size, width=size)
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / max(size - 1, 1)
    frames = []
    for _ in range(n):
        img = np.empty((size, size, 3), np.float32)
        for c in range(3):
            a, b, f, p = rng.uniform(0, 1, 4)
            img[..., c] = 127.5 + 100 * np.sin(2 * np.pi * (f * 2 + 0.5) * (a * xx + b * yy) + 6.28 * p)
        img += rng.normal(0, 8, img.shape).astype(np.float32)
        img = np.clip(img, 0, 255).round()
        img = (img - np.asarray(spec.mean, np.float32)) / np.asarray(spec.std, np.float32)
        frames.append(img.transpose(2, 0, 1))
    return np.ascontiguousarray(np.stack(frames), dtype=np.float32)


def _cache_key(params: dict) -> str:
    from importlib.metadata import PackageNotFoundError, version

    h = hashlib.sha256(json.dumps(params, sort_keys=True).encode())
    for dist in ("torch", "onnx", "onnxscript", "onnxruntime"):
        try:
            h.update(f"{dist}={version(dist)}|".encode())
        except PackageNotFoundError:
            h.update(f"{dist}=none|".encode())
    for name in _SOURCES:
        h.update((_ROOT / name).read_bytes())
    return h.hexdigest()[:24]


def _cache_root() -> Path:
    root = os.environ.get("SCENEPOLICY_TINY_CACHE")
    if root:
        return Path(root)
    return Path(tempfile.gettempdir()) / f"scenepolicy-tiny-{os.getuid() if hasattr(os, 'getuid') else 'u'}"


def make_tiny_bundle(
    out_dir: str | Path,
    kind: str = "shared_backbone",
    labels=DEFAULT_LABELS,
    size: int = 32,
    seed: int = 0,
    uses_prev_probs: bool = True,
    labelling: dict | LabellingRule = {"kind": "bayes", "stay_prob": 0.9},  # noqa: B006 (never mutated)
    precision: str = "fp32",
    *,
    cache: bool = True,
    name: str = "tiny",
    version: str = "0.0.1",
) -> Path:
    """Build a tiny bundle in ``out_dir`` (created or replaced) and return its path."""
    from scenepolicy.bundle import POLICY_KINDS

    if kind not in POLICY_KINDS:
        raise ValueError(f"kind must be one of {POLICY_KINDS}, got {kind!r}")
    if precision not in ("fp32", "int8"):
        raise ValueError(f"precision must be 'fp32' or 'int8', got {precision!r}")
    if size < 8:
        raise ValueError("size must be at least 8")
    rule = labelling if isinstance(labelling, LabellingRule) else LabellingRule.from_dict(labelling)
    labels = tuple(labels)
    params = {"kind": kind, "labels": list(labels), "size": size, "seed": seed, "uses_prev_probs": uses_prev_probs,
              "labelling": rule.to_dict(), "precision": precision, "name": name, "version": version}
    out_dir = Path(out_dir)

    if cache:
        src = _cache_root() / _cache_key(params)
        if (src / "manifest.json").is_file():
            return _copy_bundle(src, out_dir)

    from scenepolicy.export.bundle_builder import build_bundle

    classifier, policy = tiny_models(kind, labels, size, seed, uses_prev_probs, rule)
    frames = synthetic_frames(24, size, seed=seed + 1)
    calib = synthetic_frames(32, size, seed=seed + 2) if precision == "int8" else None
    target = out_dir
    if cache:
        root = _cache_root()
        root.mkdir(parents=True, exist_ok=True)
        target = Path(tempfile.mkdtemp(prefix=".build-", dir=root)) / "bundle"
    build_bundle(
        classifier,
        policy,
        target,
        int8=precision == "int8",
        calib_images=calib,
        parity_images=frames,
        training_info={"data": "none (random weights: scenepolicy test bundle)", "seed": seed,
                       "config": {"tiny": True, "feature_dim": FEATURE_DIM, "size": size}},
        evaluation={},
        name=name,
        version=version,
    )
    if not cache:
        return out_dir
    final = _cache_root() / _cache_key(params)
    try:
        target.rename(final)  # atomic; another process may have won the race, which is fine
    except OSError:
        pass
    shutil.rmtree(target.parent, ignore_errors=True)
    return _copy_bundle(final, out_dir)


def _copy_bundle(src: Path, out_dir: Path) -> Path:
    if out_dir.exists():
        if any(out_dir.iterdir()) and not (out_dir / "manifest.json").is_file():
            raise ValueError(f"{out_dir}: not empty and not a bundle; refusing to overwrite")
        shutil.rmtree(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_dir.with_name(f".{out_dir.name}.copy-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(src, tmp)
    tmp.rename(out_dir)
    return out_dir
