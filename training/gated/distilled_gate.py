"""A distilled gate: EfficientNet-Lite0 at a small input (80 px by default) taught to say what the
scene classifier would say of the same frame, at a fraction of its cost.

The gate's job is to tell the policy, before any classifier run, what the classifier would
answer and how far the view has drifted. A frozen ImageNet encoder with a linear scene head
(``scenepolicy train gate``) answers the first question poorly. Here the stem and the first
``--frozen-blocks`` blocks keep their ImageNet weights (their activations are computed once per
image and cached), and the later blocks, the head convolution and a linear scene head are fitted
so that

- the gate's features (Lite0's pooled features, mapped linearly to the classifier's width) point
  where the classifier's do (cosine loss): the policy's frame similarities then measure drift as
  the classifier sees it;
- the gate's scene probabilities match the classifier's (KL divergence): the teacher is the
  classifier, not the ground truth, because the policy must predict what a run would return.

Training images are the classifier's own training photos (its hold-out excluded: those photos
hang in the policy's homes) and every view of homes the policy never walks, each also mirrored;
the validation homes choose the epoch (lowest validation loss).

    scenepolicy train distilled-gate --teacher models/default --photos data/places5/train \\
        --sim-homes data/homes/train --val-homes data/gated/val --out runs/distilled_gate

writes the same folder as ``scenepolicy train gate`` (``gate_backbone.onnx``, ``gate_head.onnx``,
``gate.json``) plus ``distill_curves.png``, so ``scenepolicy train gated --gate`` and
``scenepolicy export gated --gate`` take either.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from scenepolicy.errors import UserError
from scenepolicy.preprocess import read_array
from scenepolicy.progress import progress_bar
from scenepolicy.training import array_cache
from scenepolicy.training.config_flags import add_config_flags, config_from_args, option
from scenepolicy.training.gated.gate import LABELS, export_gate_head, gate_spec, parse_holdout, photo_items


@dataclass
class DistillConfig:
    """Every field is a flag of ``scenepolicy train distilled-gate`` (training/config_flags.py)."""

    size: int = option(80, "gate input size in pixels (even, 64 to 260)")
    frozen_blocks: int = option(5, "Lite0 blocks kept at their ImageNet weights (with the stem); the rest are fitted")
    epochs: int = option(3, "passes over the training images (each image and its mirror image; about 400 s each on 2 cores)")
    batch: int = option(128, "minibatch size")
    lr: float = option(2e-3, "AdamW learning rate at the start (cosine decay to 0)")
    weight_decay: float = option(1e-4, "AdamW weight decay")
    feature_weight: float = option(1.0, "weight of the feature cosine loss beside the probability KL")
    adapter: bool = option(False, "a linear map of the pooled features into the teacher's feature space (a 1280x1280 "
                                  "matrix read on every frame); without it the head convolution learns the teacher's space")
    exclude_holdout: str = option("0.1,0", "FRACTION,SEED of the classifier's photo hold-out, left out "
                                           "(those photos hang in the policy's homes); none: keep every photo")
    seed: int = option(0, "seed of the head's init and the minibatch order")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--teacher", required=True, help="classifier bundle whose answers the gate learns (e.g. models/default)")
    p.add_argument("--photos", required=True, help="class-folder photos (e.g. places5/train: `make places5`)")
    p.add_argument("--sim-homes", required=True, help="homes whose every view trains the gate (not the policy's homes)")
    p.add_argument("--val-homes", required=True, help="homes that choose the epoch")
    p.add_argument("--cache", default="runs/arrays", help="cache folder for the teacher's arrays and the frozen activations")
    p.add_argument("--out", required=True, help="output folder")
    add_config_flags(p, DistillConfig)


# --- the images and the teacher's answers -----------------------------------------------------


def _teacher_photos(clf, paths: list[Path], cache: Path) -> tuple[np.ndarray, np.ndarray]:
    key = hashlib.sha256(("".join(f"{p};" for p in paths) + clf.cache_tag).encode()).hexdigest()[:16]
    fp, pp = cache / f"photos-{key}.teacher-features.npy", cache / f"photos-{key}.teacher-probs.npy"
    feats, probs = array_cache.load_rows(fp, len(paths)), array_cache.load_rows(pp, len(paths))
    if feats is None or probs is None:
        fl, pl = [], []
        with progress_bar(total=len(paths), desc="teacher on photos", unit="img") as bar:
            for i in range(0, len(paths), 32):
                x = np.stack([read_array(p, clf.input_spec) for p in paths[i : i + 32]])
                f = clf.backbone(x)
                fl.append(f)
                pl.append(clf.head(f))
                bar.update(len(x))
        feats, probs = np.concatenate(fl), np.concatenate(pl)
        array_cache.save(fp, feats)
        array_cache.save(pp, probs)
    return feats, probs


def _home_images(folder: str, clf, cache: Path):
    """Image paths, teacher features and probabilities, and true labels of every view of every home."""
    from scenepolicy.data.avd import load_homes
    from scenepolicy.data.homes import VIEWS_PER_POINT
    from scenepolicy.training.onnx_models import home_arrays_for

    paths, feats, probs, ys = [], [], [], []
    for h in load_homes(folder):
        arr = home_arrays_for(h, clf, None, cache)
        y = np.repeat([LABELS.index(p.label) for p in h.points], VIEWS_PER_POINT)
        for r in h.all_views():
            i = h.flat_index(r)
            paths.append(h.image_path(r))
            feats.append(arr.features[i])
            probs.append(arr.probs[i])
            ys.append(y[i])
    if not paths:
        raise UserError(f"{folder}: no homes with views (write them with `scenepolicy sim generate --out {folder}`)")
    return paths, np.stack(feats), np.stack(probs), np.array(ys)


def _frozen_activations(net, paths: list[Path], cfg: DistillConfig, cache: Path, desc: str, mirror: bool) -> np.ndarray:
    """float16 activations after the frozen blocks (``[n, C, H, W]``; with ``mirror`` the mirrored
    images follow as rows ``n..2n``), cached: they never change while the later blocks learn."""
    spec = gate_spec(cfg.size)
    key = hashlib.sha256(("".join(f"{p};" for p in paths) + f"{cfg.size}-{cfg.frozen_blocks}-{mirror}").encode()).hexdigest()[:16]
    path = cache / f"frozen-{key}.lite0.npy"
    rows = len(paths) * (2 if mirror else 1)
    got = array_cache.load_rows(path, rows)
    if got is not None:
        return got
    outs, flips = [], []
    with torch.no_grad(), progress_bar(total=len(paths), desc=desc, unit="img") as bar:
        for i in range(0, len(paths), 64):
            x = torch.from_numpy(np.stack([read_array(p, spec) for p in paths[i : i + 64]]))
            outs.append(net.stem_forward(x, cfg.frozen_blocks).half().numpy())
            if mirror:
                flips.append(net.stem_forward(torch.flip(x, dims=[3]), cfg.frozen_blocks).half().numpy())
            bar.update(len(x))
    act = np.concatenate(outs + flips)
    array_cache.save(path, act)
    return act


# --- the fit ----------------------------------------------------------------------------------


class _Student(torch.nn.Module):
    """The fitted part: Lite0's blocks from ``start`` on and its head convolution, optionally a
    linear map of the pooled features into the teacher's feature space (the identity to start with
    when the widths match), and a linear scene head on those.

    Without the map the pooled features themselves learn the teacher's: both are pooled ReLU6
    activations, and the map's 6.5 MB of weights, read on every frame, weigh most on a gate call
    that follows a classifier run (its weights no longer in cache)."""

    def __init__(self, net, start: int, teacher_dim: int, adapter: bool):
        super().__init__()
        self.net, self.start = net, start
        if adapter:
            self.adapter = torch.nn.Linear(net.feature_dim, teacher_dim)
            if teacher_dim == net.feature_dim:
                torch.nn.init.eye_(self.adapter.weight)
                torch.nn.init.zeros_(self.adapter.bias)
        else:  # run() has checked that the widths match
            self.adapter = torch.nn.Identity()
        self.head = torch.nn.Linear(teacher_dim, len(LABELS))
        torch.nn.init.zeros_(self.head.weight)
        torch.nn.init.zeros_(self.head.bias)

    def forward(self, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        f = self.adapter(self.net.tail_features(act, self.start))
        return f, self.head(f)


class _GateGraph(torch.nn.Module):
    """What ``gate_backbone.onnx`` computes: image -> the gate's features (in the teacher's space)."""

    def __init__(self, student: _Student):
        super().__init__()
        self.net, self.adapter = student.net, student.adapter

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.adapter(self.net.forward_features(image))


def _terms(student, act, t_feat, t_prob) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per row: the gate's logits, KL(teacher || gate) of the probabilities, 1 - cosine of the features."""
    f, logits = student(act.float())
    kl = F.kl_div(F.log_softmax(logits, -1), t_prob, reduction="none").sum(-1)
    return logits, kl, 1.0 - F.cosine_similarity(f, t_feat, dim=-1)


def _evaluate(student, act, t_feat, t_prob, y, cfg) -> dict:
    student.eval()
    kl = cos = 0.0
    agree = right = 0
    with torch.no_grad():
        for i in range(0, len(act), 512):
            tp = torch.from_numpy(t_prob[i : i + 512])
            logits, k, c = _terms(student, torch.from_numpy(act[i : i + 512]), torch.from_numpy(t_feat[i : i + 512]), tp)
            kl, cos = kl + k.sum().item(), cos + c.sum().item()
            pred = logits.argmax(-1).numpy()
            agree += int((pred == tp.argmax(-1).numpy()).sum())
            right += int((pred == y[i : i + 512]).sum())
    n = len(act)
    kl, cos = kl / n, cos / n
    return {"loss": kl + cfg.feature_weight * cos, "kl": kl, "cosine_loss": cos,
            "agreement": agree / n, "single_view": right / n}


def _plot(curve: list[dict], png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [c["epoch"] for c in curve]
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.4))
    a.plot(ep, [c["train_loss"] for c in curve], label="train")
    a.plot(ep, [c["val"]["loss"] for c in curve], label="validation homes")
    a.set_xlabel("epoch"), a.set_ylabel("KL + cosine loss"), a.legend()
    b.plot(ep, [c["val"]["agreement"] for c in curve], label="argmax agrees with the classifier")
    b.plot(ep, [c["val"]["single_view"] for c in curve], label="single-view accuracy")
    b.set_xlabel("epoch"), b.set_ylim(0, 1), b.legend()
    fig.suptitle("distilled gate, validation homes")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    from scenepolicy.bundle import load_bundle
    from scenepolicy.training.backbones.lite0 import efficientnet_lite
    from scenepolicy.training.onnx_graphs import export_graph
    from scenepolicy.training.onnx_models import OrtClassifier

    cfg = config_from_args(DistillConfig, args)
    spec = gate_spec(cfg.size)
    holdout = parse_holdout(cfg.exclude_holdout)
    torch.set_num_threads(2)
    torch.manual_seed(cfg.seed)
    out, cache = Path(args.out), Path(args.cache)
    out.mkdir(parents=True, exist_ok=True)
    cache.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    teacher_bundle = load_bundle(args.teacher)
    if tuple(teacher_bundle.labels) != LABELS:
        raise UserError(f"{args.teacher}: labels {list(teacher_bundle.labels)}; the gate speaks {list(LABELS)}")
    clf = OrtClassifier(teacher_bundle, threads=2)
    net = efficientnet_lite("efficientnet_lite0", pretrained=True).eval()
    if not 0 <= cfg.frozen_blocks < net.n_blocks:
        raise UserError(f"--frozen-blocks {cfg.frozen_blocks}: use 0 to {net.n_blocks - 1}")
    teacher_dim = int(teacher_bundle.graph("backbone").outputs["features"].shape[1])
    if not cfg.adapter and teacher_dim != net.feature_dim:
        raise UserError(f"{args.teacher}: the classifier's features are {teacher_dim}-d and Lite0's {net.feature_dim}-d: "
                        "pass --adapter to learn a linear map from one to the other")

    items = photo_items(args.photos, holdout)
    p_paths = [p for p, _ in items]
    pf, pp = _teacher_photos(clf, p_paths, cache)
    h_paths, hf, hp, hy = _home_images(args.sim_homes, clf, cache)
    v_paths, vf, vp, vy = _home_images(args.val_homes, clf, cache)
    t_feat = np.concatenate([pf, hf]).astype(np.float32)
    t_prob = np.concatenate([pp, hp]).astype(np.float32)
    act = _frozen_activations(net, p_paths + h_paths, cfg, cache, "frozen blocks, training images", mirror=True)
    v_act = _frozen_activations(net, v_paths, cfg, cache, "frozen blocks, validation views", mirror=False)
    n = len(t_feat)
    t_feat, t_prob = np.concatenate([t_feat, t_feat]), np.concatenate([t_prob, t_prob])  # the mirror rows
    print(f"distilled gate: {len(p_paths)} photos and {len(h_paths)} views (each mirrored), {len(v_paths)} validation "
          f"views; teacher and frozen activations in {time.perf_counter() - t0:.0f} s", flush=True)

    for p in net.parameters():
        p.requires_grad_(False)
    student = _Student(net, cfg.frozen_blocks, teacher_dim, cfg.adapter)
    params = [p for b in net._blocks[cfg.frozen_blocks:] for p in b.parameters()]
    params += list(net._conv_head.parameters()) + list(net._bn1.parameters())
    params += list(student.adapter.parameters()) + list(student.head.parameters())
    for p in params:
        p.requires_grad_(True)
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = -(-2 * n // cfg.batch)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs * steps_per_epoch)
    rng = np.random.default_rng(cfg.seed)
    best, best_state, curve = None, None, []
    start = _evaluate(student, v_act, vf, vp, vy, cfg)
    print(f"epoch 0: validation loss {start['loss']:.4f}, agreement {start['agreement']:.3f}", flush=True)
    for epoch in range(1, cfg.epochs + 1):
        student.train()  # the frozen blocks never run here: their activations are cached
        order = rng.permutation(2 * n)
        total, seen = 0.0, 0
        e0 = time.perf_counter()
        for i in range(0, len(order), cfg.batch):
            idx = np.sort(order[i : i + cfg.batch])
            _, kl, cos = _terms(student, torch.from_numpy(act[idx]), torch.from_numpy(t_feat[idx]), torch.from_numpy(t_prob[idx]))
            loss = kl.mean() + cfg.feature_weight * cos.mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item() * len(idx)
            seen += len(idx)
        val = _evaluate(student, v_act, vf, vp, vy, cfg)
        curve.append({"epoch": epoch, "train_loss": total / seen, "val": val, "seconds": time.perf_counter() - e0})
        print(f"epoch {epoch}/{cfg.epochs}: train loss {total / seen:.4f}, validation loss {val['loss']:.4f} "
              f"(KL {val['kl']:.4f}, cosine {val['cosine_loss']:.4f}), agreement {val['agreement']:.3f}, "
              f"single view {val['single_view']:.3f}, {time.perf_counter() - e0:.0f} s", flush=True)
        if best is None or val["loss"] < best["loss"]:
            best = dict(val, epoch=epoch)
            best_state = {k: v.detach().clone() for k, v in student.state_dict().items()}
    student.load_state_dict(best_state)
    student.eval()
    _plot(curve, out / "distill_curves.png")

    export_graph(_GateGraph(student), [torch.zeros(2, 3, cfg.size, cfg.size)], ["image"], ["features"], out / "gate_backbone.onnx")
    export_gate_head(student.head, out / "gate_head.onnx")
    info = {"input": spec.to_dict(), "labels": list(LABELS),
            "backbone": f"efficientnet_lite0 (package ImageNet weights; blocks from {cfg.frozen_blocks} on, the head "
                        f"convolution{', a linear feature map' if cfg.adapter else ''} and a linear head distilled "
                        "from the classifier)",
            "teacher": {"bundle": args.teacher, "name": teacher_bundle.name, "version": teacher_bundle.version,
                        "backbone_sha256": teacher_bundle.graph("backbone").sha256},
            "photos": args.photos, "exclude_holdout": cfg.exclude_holdout, "sim_homes": args.sim_homes,
            "val_homes": args.val_homes, "config": asdict(cfg), "best_epoch": best["epoch"], "val_loss": best["loss"],
            "val_single_view": best["single_view"], "val_agreement": best["agreement"], "val_kl": best["kl"],
            "val_cosine_loss": best["cosine_loss"], "val_at_start": start,
            "n_train": {"photos": len(p_paths), "views": len(h_paths)}, "curve": curve,
            "seconds": time.perf_counter() - t0}
    (out / "gate.json").write_text(json.dumps(info, indent=1) + "\n")
    print(json.dumps({k: v for k, v in info.items() if k != "curve"}, indent=1))
    return 0
