"""Train the scene classifier (backbone + linear head) on photos, optionally plus simulated homes.

The defaults (``ClassifierConfig``: every field is a flag) are the recipe of models/default's
classifier (scripts/make_models.sh): EfficientNet-Lite2 at its 260 px, all but its last block
frozen (20 of 21), 4 epochs of Adam at lr 1e-4 (head 1e-3), batch 32, the best epoch chosen on a
validation set. The paper's Table I trained at 224 px with lr 3e-5 (``--backbone
efficientnet_lite0 --lr 3e-5``: Lite0 is 224 px, 15 of its 16 blocks frozen). Modes (``--mode``):

- ``partial`` (default, made for CPUs): the stem and blocks ``[0, --freeze-blocks)`` of the
  EfficientNet-Lite backbone stay frozen; their output is computed once per image for one
  plain copy and ``--aug-copies`` augmented copies (random resized crop, flip, colour jitter)
  and cached on disk (fp16); the last blocks, the head conv and the linear head are then
  fine-tuned on the cache (each epoch draws one copy per image).
- ``head``: the same cache, the whole backbone frozen; only the linear head learns.
- ``full``: end-to-end on images with on-the-fly augmentation (use on a GPU, or for ResNet-18
  from scratch). ``--init CKPT`` starts it from a trained classifier (a partial run's best.pt:
  the linear probe, then fine-tune order), and BatchNorm keeps its pretrained running statistics
  unless ``--bn-stats batch``; give a continued run a new ``--shuffle-seed`` so that it draws new
  batches and crops on the same hold-out split.

Validation: ``--val-dir DIR`` (a class-folder tree) if given, else ``--holdout`` of each class
of ``--data`` (deterministic) is held out for selection. Output in ``--out``: ``epoch_NNN.pt``
per epoch, ``best.pt``, ``history.json``, ``curves.png``, ``confusion.png``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal, Sequence

import numpy as np

from scenepolicy.errors import UserError
from scenepolicy.training.backbones import BACKBONES, LITE
from scenepolicy.training.config_flags import add_config_flags, config_from_args, option
from scenepolicy.data.imagefolder import first_per_class, holdout_split, scan_image_folder


DEFAULT_BACKBONE = "efficientnet_lite2"


@dataclass
class ClassifierConfig:
    """The training recipe; every field is a flag of ``scenepolicy train classifier``
    (training/config_flags.py). The defaults are models/default's classifier (scripts/make_models.sh)."""

    backbone: str | None = option(None, "backbone architecture", choices=BACKBONES,
                                  shown=f"{DEFAULT_BACKBONE}, or the --init checkpoint's")
    mode: Literal["partial", "head", "full"] = option("partial", "partial: the last blocks + head on cached activations; "
                                                      "head: the head only; full: end to end on images")
    freeze_blocks: int | None = option(None, "partial/head: blocks [0, N) are frozen and cached (Lite0 has 16 blocks, Lite2 21)",
                                       shown="all but the last block: 20 of Lite2's 21")
    aug_copies: int = option(0, "partial/head: augmented cached copies per image besides the plain one "
                                "(each costs one more forward pass over the data)")
    sim_views_per_point: int = option(2, "views per scan point taken from each sim home (evenly spaced)")
    holdout: float = option(0.1, "fraction of each class held out for selection when --val-dir is not given")
    epochs: int = option(4, "training epochs; the best on the selection set is best.pt")
    batch: int = option(32, "batch size")
    lr: float = option(1e-4, "Adam learning rate of the backbone layers that learn (the paper's Table I: 3e-5)")
    head_lr: float = option(1e-3, "Adam learning rate of the new linear head")
    lr_schedule: Literal["constant", "cosine"] = option("constant", "constant (Table I), or cosine: both learning rates decay "
                                                        "to 0 over all steps, so the last epochs take small steps")
    bn_stats: Literal["batch", "frozen"] | None = option(
        None, "BatchNorm layers that learn normalise with the batch's statistics (batch) or keep the pretrained running "
              "statistics (frozen; their scale and shift still learn); batch statistics in every layer at once wreck a "
              "pretrained Lite: experiments/probe_bn_stats.py", shown="frozen for --mode full from trained weights, else batch")
    weight_decay: float = option(1e-4, "Adam weight decay")
    label_smoothing: float = option(0.1, "label smoothing of the cross-entropy")
    dropout: float = option(0.2, "dropout on the pooled features while training (Lite's own rate)")
    size: int | None = option(None, "input size in pixels", shown="the backbone's own: Lite0 224, Lite1 240, Lite2 260")
    limit_per_class: int | None = option(None, "use only the first N photos per class (quick runs)")
    max_steps: int | None = option(None, "stop each epoch after N steps (quick runs)")
    threads: int = option(1, "torch CPU threads")
    seed: int = option(0, "seed of the hold-out split and of torch")
    shuffle_seed: int | None = option(None, "seed of the batch order and augmentation; give a new one when continuing a run "
                                            "with --init, or its batches and crops come again in the same order", shown="--seed + 1")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="photos: DIR/<label>/*.jpg")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--init", help="start from this classifier checkpoint (backbone and head; its labels and input size), "
                        "e.g. a partial run's best.pt before a --mode full fine-tune")
    parser.add_argument("--pretrained", help="weights file for the backbone (torchvision names for ResNets); Lite uses its package weights by default")
    parser.add_argument("--labels", default=None, help="labels (comma separated, or a file with one per line); default the five AVD scene types")
    parser.add_argument("--sim-homes", help="folder of simulated training homes (AVD layout) whose renders join the training set")
    parser.add_argument("--sim-val-homes", help="homes for selection alongside the photo validation set")
    parser.add_argument("--val-dir", help="selection set (class folders); default: --holdout of --data")
    parser.add_argument("--report-dir", help="after training, score best.pt on this class-folder tree (not used for selection)")
    parser.add_argument("--cache-dir", default="runs/cache", help="activation cache folder, shared by runs (default %(default)s)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_config_flags(parser, ClassifierConfig)


# ------------------------------------------------------------------ data


def sim_items(root: str | Path, labels: tuple[str, ...], views_per_point: int) -> list[tuple[Path, int]]:
    from scenepolicy.data.avd import load_homes

    homes = load_homes(root)
    if not homes:
        raise UserError(f"{root}: no home folders found (expected Home_XXX_1 folders in AVD layout)")
    items = []
    step = max(1, 12 // max(1, views_per_point))
    for h in homes:
        for p in h.points:
            if p.label not in labels:
                raise UserError(f"{h.root}: scan point {p.cluster_id} has label {p.label!r}, not among {list(labels)}; pass --labels")
            y = labels.index(p.label)
            for k in range(0, len(p.views), step)[:views_per_point]:
                items.append((h.image_path(p.views[k]), y))
    return items


# ------------------------------------------------------------------ plots


VAL_NAMES = {"sim": "validation: simulated homes' views", "photo": "validation: held-out photos"}


def plot_curves(history: list[dict], path: Path, marks: Sequence[int] = (), title: str = "", best_epoch: int | None = None) -> None:
    """Loss and accuracy per epoch, every line named in a legend: training batches (augmented,
    the running mean over the epoch), the validation photos, and each extra validation set
    (``val_acc_<name>``: simulated homes' views). ``marks``: epochs where a continued run starts
    (dotted lines); ``best_epoch``: the selected epoch (a grey band)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [h["epoch"] for h in history]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4.2))
    a.plot(ep, [h["train_loss"] for h in history], "o-", label="training batches (augmented, mean over the epoch)")
    a.plot(ep, [h["val_loss"] for h in history], "o-", label=VAL_NAMES["photo"])
    a.set(title="loss", xlabel="epoch", ylabel="cross-entropy")
    b.plot(ep, [h["train_acc"] for h in history], "o-", label="training batches (augmented, mean over the epoch)")
    b.plot(ep, [h["val_acc"] for h in history], "o-", label=VAL_NAMES["photo"])
    for key in sorted({k for h in history for k in h if k.startswith("val_acc_")}):
        name = key[len("val_acc_"):]
        b.plot(ep, [h.get(key) for h in history], "o--", label=VAL_NAMES.get(name, f"validation: {name}"))
    b.set(title="accuracy", xlabel="epoch", ylabel="accuracy")
    for ax in (a, b):
        for i, m in enumerate(marks):
            ax.axvline(m - 0.5, color="grey", linestyle=":", label="a continued run starts" if i == 0 else None)
        if best_epoch is not None:
            ax.axvspan(best_epoch - 0.15, best_epoch + 0.15, color="0.85", zorder=0, label="selected epoch")
        ax.xaxis.get_major_locator().set_params(integer=True)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title or "Scene classifier training: loss and accuracy per epoch", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------ training


def _trainable_partial(model, upto: int, mode: str):
    bb = model.backbone.net
    for p in bb.parameters():
        p.requires_grad_(False)
    tail = []
    if mode == "partial":
        mods = list(bb._blocks[upto:]) + [bb._conv_head, bb._bn1]
        for m in mods:
            for p in m.parameters():
                p.requires_grad_(True)
                tail.append(p)
    return tail


def _set_train(model, mode: str, upto: int, train: bool, bn_stats: str) -> None:
    import torch

    model.eval()
    if not train:
        return
    if mode == "full":
        model.train()
    elif mode == "partial":
        bb = model.backbone.net
        for m in list(bb._blocks[upto:]) + [bb._bn1]:
            m.train()
    if bn_stats == "frozen":  # batch statistics in every layer at once cost a pretrained Lite most of its accuracy
        for m in model.backbone.modules():
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                m.eval()
    model.head.train()


def _initial_model(args: argparse.Namespace, cfg: ClassifierConfig):
    """The model training starts from (a fresh backbone + head, or the --init checkpoint, whose
    backbone, labels and input size then rule: a conflicting flag is an error, not ignored), where
    its weights first came from ("package", a --pretrained path, or None from scratch), and the
    config with its backbone and BatchNorm statistics resolved."""
    from scenepolicy.training.classifier import build_classifier, load_classifier, read_labels_arg

    if args.init:
        model = load_classifier(args.init)
        name = model.backbone.name
        if cfg.backbone and cfg.backbone != name:
            raise UserError(f"--init {args.init} holds a {name} classifier, not {cfg.backbone}; drop --backbone or pick another checkpoint")
        if args.labels and read_labels_arg(args.labels) != model.labels:
            raise UserError(f"--init {args.init} has labels {list(model.labels)}, not those of --labels; drop --labels or pick another checkpoint")
        if cfg.size and cfg.size != model.input_spec.height:
            raise UserError(f"--init {args.init} takes {model.input_spec.height} px input, not --size {cfg.size}; drop --size")
        if args.pretrained:
            raise UserError("--init already holds the backbone weights; drop --pretrained")
        backbone, weights_from = name, model.config.get("pretrained")
    else:
        backbone = cfg.backbone or DEFAULT_BACKBONE
        weights_from = str(args.pretrained) if args.pretrained else ("package" if backbone in LITE else None)
    if cfg.mode in ("partial", "head") and backbone not in LITE:
        raise UserError(f"--mode {cfg.mode} caches the frozen blocks of an EfficientNet-Lite backbone; use --mode full for {backbone}")
    # a trained start (--init, or pretrained weights) has running statistics worth keeping
    bn_stats = cfg.bn_stats or ("frozen" if cfg.mode == "full" and (args.init or weights_from) else "batch")
    cfg = replace(cfg, backbone=backbone, bn_stats=bn_stats)
    if args.init:
        return model, weights_from, cfg
    if weights_from is None:
        print(f"note: no --pretrained file given: {backbone} trains from scratch (random initialisation); "
              f"pass --pretrained resnet18-*.pth (torchvision ImageNet weights) to fine-tune instead", file=sys.stderr)
    package_weights = weights_from == "package"  # build_backbone: True = the Lite package's weights
    return build_classifier(backbone, read_labels_arg(args.labels), args.pretrained or package_weights, cfg.size), weights_from, cfg


def run(args: argparse.Namespace) -> int:
    import torch
    import torch.nn.functional as F
    from scenepolicy.progress import progress_bar

    from scenepolicy.training.classifier import save_classifier
    from scenepolicy.training.classifier_eval import plot_confusion, summary
    from scenepolicy.preprocess import read_array
    from scenepolicy.training.features import activation_cache, read_augmented

    cfg = config_from_args(ClassifierConfig, args)
    torch.set_num_threads(max(1, cfg.threads))
    torch.manual_seed(cfg.seed)
    model, weights_from, cfg = _initial_model(args, cfg)
    labels, spec = model.labels, model.input_spec
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    progress = not args.no_progress

    items = scan_image_folder(args.data, labels)
    if cfg.limit_per_class:
        items = first_per_class(items, cfg.limit_per_class)
    photo_holdout = None
    if args.val_dir:
        tr_idx, va_items = list(range(len(items))), scan_image_folder(args.val_dir, labels)
        sel_src = str(args.val_dir)
    else:
        tr_idx, va_idx = holdout_split([y for _, y in items], cfg.holdout, cfg.seed)
        if not va_idx:
            raise UserError("--holdout 0 needs --val-dir for the best-epoch selection")
        va_items = [items[i] for i in va_idx]
        sel_src = f"{cfg.holdout:.0%} of {args.data} held out per class (seed {cfg.seed})"
        if not cfg.limit_per_class:  # what `train head` needs to hold out the very same photos
            photo_holdout = {"data": str(Path(args.data).resolve()), "fraction": cfg.holdout, "seed": cfg.seed}
    groups = {"photo": ([items[i] for i in tr_idx], va_items)}
    if args.sim_homes:
        groups["sim"] = (sim_items(args.sim_homes, labels, cfg.sim_views_per_point),
                         sim_items(args.sim_val_homes, labels, cfg.sim_views_per_point) if args.sim_val_homes else [])
    n_tr = sum(len(g[0]) for g in groups.values())
    print(f"{cfg.backbone} {cfg.mode}: {n_tr} training images ({', '.join(f'{k} {len(v[0])}' for k, v in groups.items())}), "
          f"selection on {sel_src}" + (f" + {len(groups['sim'][1])} sim views" if args.sim_homes and groups["sim"][1] else ""), file=sys.stderr)

    upto = 0  # blocks frozen and cached (none in --mode full)
    t0 = time.time()
    if cfg.mode in ("partial", "head"):
        nb = model.backbone.net.n_blocks
        upto = nb - 1 if cfg.freeze_blocks is None else cfg.freeze_blocks
        if not 0 <= upto <= nb:
            raise UserError(f"--freeze-blocks {upto}: {cfg.backbone} has {nb} blocks")
        cache_dir = Path(args.cache_dir)
        # the cache is computed over the whole --data tree (all files, in scan order) so that
        # runs with another split or holdout reuse it
        all_paths = [p for p, _ in items]
        data_tag = Path(args.data).resolve().parent.name + "-" + Path(args.data).name
        train_sets, val_sets = [], {}
        photo_copies = [activation_cache(model.backbone, upto, all_paths, spec, cache_dir, c, cfg.seed, 32, progress, data_tag)
                        for c in range(cfg.aug_copies + 1)]
        y_all = np.array([y for _, y in items])
        train_sets.append((photo_copies, np.array(tr_idx), y_all))
        if args.val_dir:
            vp = [p for p, _ in va_items]
            vtag = Path(args.val_dir).resolve().parent.name + "-" + Path(args.val_dir).name
            val_sets["photo"] = (activation_cache(model.backbone, upto, vp, spec, cache_dir, 0, cfg.seed, 32, progress, vtag), np.arange(len(vp)), np.array([y for _, y in va_items]))
        else:
            val_sets["photo"] = (photo_copies[0], np.array(va_idx), y_all)
        if "sim" in groups:
            st, sv = groups["sim"]
            sp = [p for p, _ in st]
            sim_copies = [activation_cache(model.backbone, upto, sp, spec, cache_dir, c, cfg.seed, 32, progress, "sim-" + Path(args.sim_homes).name)
                          for c in range(cfg.aug_copies + 1)]
            train_sets.append((sim_copies, np.arange(len(sp)), np.array([y for _, y in st])))
            if sv:
                vp = [p for p, _ in sv]
                val_sets["sim"] = (activation_cache(model.backbone, upto, vp, spec, cache_dir, 0, cfg.seed, 32, progress, "sim-" + Path(args.sim_val_homes).name),
                                   np.arange(len(vp)), np.array([y for _, y in sv]))
        print(f"activation cache ready in {time.time() - t0:.0f} s ({cache_dir})", file=sys.stderr)
    cache_s = round(time.time() - t0, 1)
    tail_params = _trainable_partial(model, upto, cfg.mode) if cfg.mode != "full" else [p for p in model.backbone.parameters()]
    param_groups = [{"params": list(model.head.parameters()), "lr": cfg.head_lr}]
    if tail_params:
        param_groups.append({"params": tail_params, "lr": cfg.lr})
    opt = torch.optim.Adam(param_groups, weight_decay=cfg.weight_decay)

    def logits_of(batch_x):
        if cfg.mode == "full":
            f = model.backbone(batch_x)
        elif cfg.mode == "head":
            with torch.no_grad():
                f = model.backbone.tail_features(batch_x, upto)
        else:
            f = model.backbone.tail_features(batch_x, upto)
        return model.head(F.dropout(f, cfg.dropout, training=model.head.training))

    # --- batches
    shuffle_seed = cfg.seed + 1 if cfg.shuffle_seed is None else cfg.shuffle_seed
    rng = np.random.default_rng(shuffle_seed)

    def train_batches():
        if cfg.mode == "full":
            allt = [it for g in groups.values() for it in g[0]]
            order = rng.permutation(len(allt))
            for a in range(0, len(order), cfg.batch):
                sel = [allt[i] for i in order[a : a + cfg.batch]]
                x = np.stack([read_augmented(p, spec, rng) for p, _ in sel])
                yield torch.from_numpy(x), torch.tensor([y for _, y in sel])
            return
        pool = [(si, int(i)) for si, (_, idx, _) in enumerate(train_sets) for i in idx]
        order = rng.permutation(len(pool))
        for a in range(0, len(order), cfg.batch):
            sel = [pool[i] for i in order[a : a + cfg.batch]]
            xs, ys = [], []
            for si, i in sel:
                copies, _, yv = train_sets[si]
                xs.append(np.asarray(copies[int(rng.integers(len(copies)))][i], np.float32))
                ys.append(int(yv[i]))
            yield torch.from_numpy(np.stack(xs)), torch.tensor(ys)

    def val_batches(name):
        if cfg.mode == "full":
            vs = groups["photo"][1] if name == "photo" else groups["sim"][1]
            for a in range(0, len(vs), 64):
                x = np.stack([read_array(p, spec) for p, _ in vs[a : a + 64]])
                yield torch.from_numpy(x), torch.tensor([y for _, y in vs[a : a + 64]])
            return
        arr, idx, yv = val_sets[name]
        for a in range(0, len(idx), 64):
            ii = idx[a : a + 64]
            yield torch.from_numpy(np.asarray(arr[ii], np.float32)), torch.from_numpy(yv[ii]).long()

    val_names = ["photo"] + (["sim"] if "sim" in groups and groups["sim"][1] else [])

    def evaluate():
        _set_train(model, cfg.mode, upto, False, cfg.bn_stats)
        res = {}
        with torch.no_grad():
            for name in val_names:
                loss, yt, yp = 0.0, [], []
                for x, y in val_batches(name):
                    lg = logits_of(x)
                    loss += float(F.cross_entropy(lg, y, reduction="sum"))
                    yt += y.tolist()
                    yp += lg.argmax(1).tolist()
                res[name] = (loss / max(1, len(yt)), summary(yt, yp, labels))
        return res

    steps_per_epoch = math.ceil(n_tr / cfg.batch)
    if cfg.max_steps:
        steps_per_epoch = min(steps_per_epoch, cfg.max_steps)
    total_steps = steps_per_epoch * cfg.epochs
    schedule = torch.optim.lr_scheduler.LambdaLR(
        opt, (lambda s: 0.5 * (1 + math.cos(math.pi * s / total_steps))) if cfg.lr_schedule == "cosine" else (lambda s: 1.0))
    history, best = [], (-1.0, None)
    for epoch in range(1, cfg.epochs + 1):
        _set_train(model, cfg.mode, upto, True, cfg.bn_stats)
        te = time.time()
        tl, tc, tn = 0.0, 0, 0
        bar = progress_bar(total=steps_per_epoch, desc=f"epoch {epoch}/{cfg.epochs}", unit="steps", enabled=progress, mininterval=5.0)
        for step, (x, y) in enumerate(train_batches()):
            if step >= steps_per_epoch:
                break
            lg = logits_of(x)
            loss = F.cross_entropy(lg, y, label_smoothing=cfg.label_smoothing)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            schedule.step()
            tl += float(loss.detach()) * len(y)
            tc += int((lg.argmax(1) == y).sum())
            tn += len(y)
            bar.update(1)
            bar.set_postfix(loss=f"{tl / tn:.3f}", acc=f"{tc / tn:.3f}", refresh=False)
        bar.close()
        res = evaluate()
        vloss, vs = res["photo"]
        sel = float(np.mean([r[1]["accuracy"] for r in res.values()]))
        h = {"epoch": epoch, "train_loss": tl / max(1, tn), "train_acc": tc / max(1, tn), "val_loss": vloss,
             "val_acc": vs["accuracy"], "selection": sel, "seconds": time.time() - te,
             "lr_end": opt.param_groups[-1]["lr"]}
        for name, (_, s) in res.items():
            if name != "photo":
                h[f"val_acc_{name}"] = s["accuracy"]
        history.append(h)
        record = {"mode": cfg.mode, "freeze_blocks": upto if cfg.mode != "full" else 0, "epoch": epoch, "lr": cfg.lr, "lr_schedule": cfg.lr_schedule, "bn_stats": cfg.bn_stats,
               "head_lr": cfg.head_lr, "batch": cfg.batch, "data": str(args.data), "sim_homes": args.sim_homes,
               "selection_set": sel_src, "photo_holdout": photo_holdout, "val_acc": vs["accuracy"], "init": str(args.init) if args.init else None,
               "pretrained": weights_from, "shuffle_seed": shuffle_seed}
        save_classifier(out / f"epoch_{epoch:03d}.pt", model, record)
        if sel > best[0]:
            best = (sel, epoch)
            save_classifier(out / "best.pt", model, record)
            best_res = res
        print(f"epoch {epoch}: train loss {h['train_loss']:.4f} acc {h['train_acc']:.4f} | val loss {vloss:.4f} acc {vs['accuracy']:.4f}"
              + "".join(f" | {k} {v:.4f}" for k, v in h.items() if k.startswith("val_acc_")) + f" | {h['seconds']:.0f} s"
              + (" *best" if best[1] == epoch else ""), file=sys.stderr, flush=True)
        (out / "history.json").write_text(json.dumps({"history": history, "best_epoch": best[1], "cache_seconds": cache_s}, indent=1))
        plot_curves(history, out / "curves.png", title=f"Scene classifier training ({cfg.mode}): loss and accuracy per epoch",
                    best_epoch=best[1])
    for name, (_, s) in best_res.items():
        plot_confusion(s["confusion"], labels, out / ("confusion.png" if name == "photo" else f"confusion_{name}.png"),
                       f"{name} selection set, epoch {best[1]}: acc {s['accuracy']:.3f}")
    report = None
    if args.report_dir:
        report = _report(args, cfg, out / "best.pt", upto, cache_dir if cfg.mode != "full" else None, progress)
    print(f"best epoch {best[1]} (selection accuracy {best[0]:.4f}) -> {out / 'best.pt'}; total {time.time() - t0:.0f} s", file=sys.stderr)
    if report is not None:
        print(f"best.pt on {args.report_dir}: accuracy {report['accuracy']:.4f} (n {report['n']})", file=sys.stderr)
    return 0


def _report(args, cfg: ClassifierConfig, ckpt: Path, upto: int, cache_dir: Path | None, progress: bool) -> dict:
    """Score the best checkpoint on --report-dir; partial/head modes reuse (or fill) the
    activation cache, which gives the same numbers as a full forward pass."""
    import torch

    from scenepolicy.training.classifier import load_classifier
    from scenepolicy.training.classifier_eval import format_summary, plot_confusion, summary
    from scenepolicy.training.features import activation_cache, run_batched

    model = load_classifier(ckpt)
    items = scan_image_folder(args.report_dir, model.labels)
    paths, y = [p for p, _ in items], [c for _, c in items]
    if cache_dir is not None:
        tag = Path(args.report_dir).resolve().parent.name + "-" + Path(args.report_dir).name
        act = activation_cache(model.backbone, upto, paths, model.input_spec, cache_dir, 0, cfg.seed, 32, progress, tag)
        preds = []
        with torch.no_grad():
            for a in range(0, len(paths), 64):
                f = model.backbone.tail_features(torch.from_numpy(np.asarray(act[a : a + 64], np.float32)), upto)
                preds += model.head(f).argmax(1).tolist()
    else:
        probs = run_batched(lambda x: model.head(model.backbone(x)), paths, model.input_spec, 32, "report", progress)
        preds = probs.argmax(1).tolist()
    s = summary(y, preds, model.labels)
    out = Path(args.out)
    (out / "report.json").write_text(json.dumps({"images": str(args.report_dir), "checkpoint": str(ckpt), **s}, indent=1))
    plot_confusion(s["confusion"], model.labels, out / "confusion_report.png", f"{Path(args.report_dir).name}: acc {s['accuracy']:.3f}")
    print(format_summary(s), file=sys.stderr)
    return s


if __name__ == "__main__":  # python -m scenepolicy.training.train_classifier ... (same as `scenepolicy train classifier`)
    from scenepolicy.errors import UserError as _UE

    _p = argparse.ArgumentParser(prog="scenepolicy train classifier", description=__doc__)
    add_arguments(_p)
    try:
        sys.exit(run(_p.parse_args()))
    except _UE as e:
        print(f"scenepolicy train classifier: {e}", file=sys.stderr)
        sys.exit(2)
