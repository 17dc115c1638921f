"""The gate: a small encoder that runs on every frame, so that the classifier's backbone runs only
when the policy asks for a label.

The gate is EfficientNet-Lite0 with its ImageNet weights (the pip package's file), frozen, at a
small input (128 px by default: about a quarter of the classifier's pixels at 260 px), global
pooled to 1280-d, and a linear 5-way scene head on those features. The policy reads the gate's
scene probabilities of the previous and current frame and the cosine similarity of their
embeddings (``scenepolicy.gated_state``), never the pixels.

The head is fitted on photos the classifier trained on (its own hold-out excluded: those photos
hang in the policy's training homes) and on every view of homes the policy never walks, so the
gate meets the policy's homes as it meets unseen ones.

    scenepolicy train gate --photos data/places5/train --sim-homes data/homes/train \\
        --val-homes data/gated/val --out runs/gate

writes ``gate_backbone.onnx`` (image -> features), ``gate_head.onnx`` (features -> probs) and
``gate.json`` (input spec, selection accuracies, sources).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from scenepolicy.errors import UserError
from scenepolicy.preprocess import LITE_MEAN, LITE_STD, InputSpec
from scenepolicy.training import array_cache
from scenepolicy.training.config_flags import add_config_flags, config_from_args, option
from scenepolicy.data.homes import VIEWS_PER_POINT
from scenepolicy.training.gated.gate_runner import GateRunner, _batched, home_gate_features  # noqa: F401  (their home before)

DEFAULT_SIZE = 128
WEIGHT_DECAYS = (1e-4, 1e-3, 1e-2)
LABELS = ("bathroom", "bedroom", "dining_room", "kitchen", "living_room")


def gate_spec(size: int) -> InputSpec:
    """The gate's input at ``size`` px (``--size``: even, 64 to 260)."""
    if not 64 <= size <= 260 or size % 2:
        raise UserError(f"--size {size}: use an even size from 64 to 260 pixels")
    return InputSpec(height=size, width=size, mean=LITE_MEAN, std=LITE_STD)


class _Features(torch.nn.Module):
    def __init__(self, net: torch.nn.Module):
        super().__init__()
        self.net = net

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.net.forward_features(image)


class _Head(torch.nn.Module):
    def __init__(self, lin: torch.nn.Linear):
        super().__init__()
        self.lin = lin

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return torch.softmax(self.lin(features), dim=-1)


def export_gate_backbone(size: int, path: Path) -> Path:
    """Lite0 (package ImageNet weights) at ``size`` px as an ONNX graph ``image -> features``."""
    from scenepolicy.training.onnx_graphs import export_graph
    from scenepolicy.training.backbones.lite0 import efficientnet_lite

    net = efficientnet_lite("efficientnet_lite0", pretrained=True).eval()
    export_graph(_Features(net), [torch.zeros(2, 3, size, size)], ["image"], ["features"], path)
    return path


def export_gate_head(lin: torch.nn.Linear, path: Path) -> Path:
    from scenepolicy.training.onnx_graphs import export_graph

    export_graph(_Head(lin), [torch.zeros(2, lin.in_features)], ["features"], ["probs"], path)
    return path


def _kept(labels, exclude_holdout: tuple[float, int] | None) -> np.ndarray:
    """Bool per photo: False for the classifier's hold-out (those photos hang in the policy's homes)."""
    from scenepolicy.data.imagefolder import holdout_split

    keep = np.ones(len(labels), bool)
    if exclude_holdout is not None:
        keep[holdout_split(list(labels), exclude_holdout[0], exclude_holdout[1])[1]] = False
    return keep


def photo_items(folder: str, exclude_holdout: tuple[float, int] | None) -> list[tuple[Path, int]]:
    """``(path, label)`` of the class-folder photos, the classifier's hold-out left out."""
    from scenepolicy.data.imagefolder import scan_image_folder

    items = scan_image_folder(folder, LABELS)
    keep = _kept([lab for _, lab in items], exclude_holdout)
    return [it for it, k in zip(items, keep) if k]


def parse_holdout(text: str) -> tuple[float, int] | None:
    """``--exclude-holdout``: FRACTION,SEED, or none."""
    if text == "none":
        return None
    try:
        frac, seed = text.split(",")
        return float(frac), int(seed)
    except ValueError:
        raise UserError(f"--exclude-holdout {text!r}: use FRACTION,SEED such as 0.1,0, or none") from None


def _photo_set(folder: str, gate: GateRunner, cache_dir: Path, exclude_holdout: tuple[float, int] | None):
    """Gate features and labels of the photos, the hold-out left out (features cached for all of them)."""
    from scenepolicy.data.imagefolder import scan_image_folder

    items = scan_image_folder(folder, LABELS)
    key = hashlib.sha256(("".join(str(p) for p, _ in items) + gate.cache_tag).encode()).hexdigest()[:16]
    path = cache_dir / f"photos-{key}.gate.npy"
    x = array_cache.load_rows(path, len(items))
    if x is None:
        t0 = time.perf_counter()
        x = _batched([p for p, _ in items], gate)
        array_cache.save(path, x)
        print(f"gate features of {len(items)} photos in {folder}: {time.perf_counter() - t0:.0f} s", flush=True)
    y = np.array([lab for _, lab in items], np.int64)
    keep = _kept(y, exclude_holdout)
    return x[keep], y[keep]


def _home_set(folder: str, gate: GateRunner, cache_dir: Path):
    from scenepolicy.data.avd import load_homes

    xs, ys = [], []
    for h in load_homes(folder):
        t0 = time.perf_counter()
        f = home_gate_features(h, gate, cache_dir)
        print(f"gate features of {h.name} ({len(f)} views): {time.perf_counter() - t0:.0f} s", flush=True)
        y = np.repeat([LABELS.index(p.label) for p in h.points], VIEWS_PER_POINT)
        ok = ~np.isnan(f[:, 0])
        xs.append(f[ok])
        ys.append(y[ok])
    return np.concatenate(xs), np.concatenate(ys)


@dataclass
class GateConfig:
    """Every field is a flag of ``scenepolicy train gate`` (training/config_flags.py)."""

    size: int = option(DEFAULT_SIZE, "gate input size in pixels (even, 64 to 260)")
    steps: int = option(300, "full-batch Adam steps of the head fit")
    exclude_holdout: str = option("0.1,0", "FRACTION,SEED of the classifier's photo hold-out, left out "
                                           "(those photos hang in the policy's homes); none: keep every photo")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--photos", required=True, help="class-folder photos for the gate's head (e.g. places5/train: `make places5`)")
    p.add_argument("--sim-homes", required=True, help="homes whose every view trains the head (not the policy's homes)")
    p.add_argument("--val-homes", required=True, help="homes that choose the weight decay (single-view accuracy)")
    p.add_argument("--cache", default="runs/arrays", help="cache folder for gate features (default runs/arrays)")
    p.add_argument("--out", required=True, help="output folder")
    add_config_flags(p, GateConfig)


def run(args: argparse.Namespace) -> int:
    from scenepolicy.training.refit_head import accuracy, fit_linear_head

    cfg = config_from_args(GateConfig, args)
    spec = gate_spec(cfg.size)
    holdout = parse_holdout(cfg.exclude_holdout)
    torch.set_num_threads(2)
    out, cache = Path(args.out), Path(args.cache)
    out.mkdir(parents=True, exist_ok=True)
    cache.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    bb = export_gate_backbone(cfg.size, out / "gate_backbone.onnx")
    gate = GateRunner(bb, None, spec, threads=2)
    xp, yp = _photo_set(args.photos, gate, cache, holdout)
    xs, ys = _home_set(args.sim_homes, gate, cache)
    xv, yv = _home_set(args.val_homes, gate, cache)
    print(f"gate features: {len(yp)} photos, {len(ys)} views, {len(yv)} val views in {time.perf_counter() - t0:.0f} s", flush=True)
    x = np.concatenate([xp, xs]).astype(np.float32)
    y = np.concatenate([yp, ys])
    w = np.concatenate([np.full(len(yp), 0.5 / len(yp)), np.full(len(ys), 0.5 / len(ys))]).astype(np.float32)
    mu, sd = x.mean(0), x.std(0) + 1e-6
    norm = lambda a: ((a - mu) / sd).astype(np.float32)  # noqa: E731
    table = []
    for wd in WEIGHT_DECAYS:
        lin = fit_linear_head(norm(x), y, w, len(LABELS), wd, cfg.steps, 0)
        acc = accuracy(lin, norm(xv), yv)
        table.append((acc, wd, lin))
        print(f"gate head, weight decay {wd:g}: val-home single view {acc:.3f}", flush=True)
    acc, wd, lin = max(table, key=lambda t: t[0])
    with torch.no_grad():  # standardisation folded into the layer
        W = lin.weight / torch.from_numpy(sd)
        b = lin.bias - W @ torch.from_numpy(mu)
        lin.weight.copy_(W)
        lin.bias.copy_(b)
    export_gate_head(lin, out / "gate_head.onnx")
    info = {"input": spec.to_dict(), "labels": list(LABELS), "backbone": "efficientnet_lite0 (package ImageNet weights, frozen)",
            "photos": args.photos, "exclude_holdout": cfg.exclude_holdout, "sim_homes": args.sim_homes,
            "val_homes": args.val_homes, "weight_decay": wd, "val_single_view": acc,
            "n_train": {"photos": int(len(yp)), "views": int(len(ys))}, "seconds": time.perf_counter() - t0}
    (out / "gate.json").write_text(json.dumps(info, indent=1) + "\n")
    print(json.dumps(info, indent=1))
    return 0


def load_gate(folder: str | Path, threads: int = 1) -> GateRunner:
    """The gate of a gate folder (``gate.json`` and its two graphs) or of a gated bundle (its manifest's gate)."""
    folder = Path(folder)
    meta = folder / "gate.json"
    if not meta.is_file() and (folder / "manifest.json").is_file():
        from scenepolicy.bundle import load_bundle

        b = load_bundle(folder)
        if b.manifest.gate is None:
            raise UserError(f"{folder}: this bundle has no gate (policy kind {b.policy_kind}); give a gated bundle or a gate folder")
        return GateRunner(b.graph_path("gate_backbone"), b.graph_path("gate_head"), b.gate_spec, threads)
    if not meta.is_file():
        raise UserError(f"{folder}: no gate.json (write it with `scenepolicy train gate --out {folder}`)")
    info = json.loads(meta.read_text())
    return GateRunner(folder / "gate_backbone.onnx", folder / "gate_head.onnx", InputSpec.from_dict(info["input"]), threads)
