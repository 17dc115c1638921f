"""Refit a classifier's linear head on its frozen backbone features of photos and of every
view of simulated training homes.

Why: a head fitted on photos (plus a few renders) reads renders poorly, yet the backbone's
features of all 12 views of every scan point are cached for the policy anyway, so fitting the
head on them is nearly free. The weight decay is chosen on the selection set (held-out photos
and validation homes: never test homes); the standardisation is folded into the saved linear
layer, so the checkpoint is an ordinary SceneClassifier.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from scenepolicy.errors import UserError
from scenepolicy.training import array_cache
from scenepolicy.data.avd import load_homes
from scenepolicy.training.classifier import load_classifier, save_classifier
from scenepolicy.training.config_flags import add_config_flags, config_from_args, option
from scenepolicy.training.features import ort_backbone, run_batched, state_hash
from scenepolicy.data.imagefolder import holdout_split, scan_image_folder

WEIGHT_DECAYS = (1e-3, 1e-2, 3e-2, 1e-1, 3e-1, 1.0)


@dataclass
class RefitConfig:
    """Every field is a flag of ``scenepolicy train head`` (training/config_flags.py)."""

    holdout: float | None = option(None, "fraction of photos per class held out for selection",
                                   shown="the photos the checkpoint's fine-tune held out when --photos is its training folder, else 0.1")
    photo_weight: float = option(1.0, "weight of the photo set against the renders in the loss (1: equal total weight)")
    steps: int = option(400, "full-batch Adam steps per fit")
    seed: int = option(0, "seed of the fits (and of the photo hold-out when it is not the fine-tune's)")
    extra_out_of_fold: bool = option(False, "write out-of-fold probabilities of the --extra-homes too, so that a policy may train on them")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--classifier", required=True, help="classifier checkpoint whose backbone is kept")
    parser.add_argument("--photos", help="photo folder DIR/<label>/*.jpg (e.g. places5/train: `make places5`)")
    parser.add_argument("--sim-homes", help="simulated training homes (all 12 views of every point are used)")
    parser.add_argument("--extra-homes", help="more simulated homes for the head only: in every fit, never held out, "
                        "no out-of-fold probabilities unless --extra-out-of-fold")
    parser.add_argument("--val-homes", help="homes for selection (e.g. data/homes/val)")
    parser.add_argument("--out", required=True, help="output checkpoint")
    parser.add_argument("--cache", default="runs/cache/features", help="feature cache folder (default: %(default)s)")
    add_config_flags(parser, RefitConfig)


def _photo_holdout(args: argparse.Namespace, cfg: RefitConfig, clf) -> tuple[float, int]:
    """The (fraction, seed) of the photo hold-out. When the photos are the ones the backbone was
    fine-tuned on, the fine-tune's own hold-out is reused: a photo the backbone trained on would
    make the selection accuracy optimistic."""
    stage1 = clf.config.get("photo_holdout")
    if cfg.holdout == 0:
        return 0.0, cfg.seed
    if stage1 and Path(stage1["data"]) == Path(args.photos).resolve():
        if cfg.holdout not in (None, stage1["fraction"]):
            raise UserError(f"{args.classifier} was fine-tuned holding out {stage1['fraction']:g} of {args.photos}; "
                            f"--holdout {cfg.holdout:g} would select on photos it trained on (leave --holdout out)")
        return float(stage1["fraction"]), int(stage1["seed"])
    return (0.1 if cfg.holdout is None else cfg.holdout), cfg.seed


def _photo_features(clf, folder: str, cache: Path) -> tuple[np.ndarray, np.ndarray]:
    items = scan_image_folder(folder, clf.labels)
    key = hashlib.sha256("".join(f"{p}:{y};" for p, y in items).encode()).hexdigest()[:16]
    path = cache / f"photos-{key}-bb{state_hash(clf.backbone)}.npy"
    y = np.array([lab for _, lab in items])
    feats = array_cache.load_rows(path, len(items))
    if feats is None:
        feats = run_batched(ort_backbone(clf.backbone, clf.input_spec, cache), [p for p, _ in items], clf.input_spec, 32, "photos", True)
        array_cache.save(path, feats)
    return feats, y


def _home_features(clf, folder: str, cache: Path) -> list[tuple]:
    """Per home: (home, all rows' features, labels per row (-1 = no image), rows to use)."""
    from scenepolicy.training.features import home_features

    out = []
    for home in load_homes(folder):
        f = home_features(home, clf.backbone, clf.input_spec, cache, progress=True)
        y = np.repeat([clf.labels.index(p.label) if p.label in clf.labels else -1 for p in home.points], 12)
        out.append((home, f, y, ~np.isnan(f[:, 0]) & (y >= 0)))
    return out


def _stack(per_home: list[tuple]) -> tuple[np.ndarray, np.ndarray]:
    return np.concatenate([f[k] for _, f, _, k in per_home]), np.concatenate([y[k] for _, _, y, k in per_home])


def _weights(parts: list[tuple[np.ndarray, float]]) -> np.ndarray:
    """Per-row loss weights: each (labels, weight) part gets ``weight`` in total, shared by its rows."""
    return np.concatenate([np.full(len(y), wt / len(y), np.float32) for y, wt in parts])


def fit_linear_head(x, y, w, n_classes, wd, steps, seed):
    """A linear layer fitted by full-batch Adam (lr 1e-2) on per-row weighted cross-entropy."""
    torch.manual_seed(seed)
    lin = torch.nn.Linear(x.shape[1], n_classes)
    opt = torch.optim.Adam(lin.parameters(), lr=1e-2, weight_decay=wd)
    xt, yt, wt = torch.from_numpy(x), torch.from_numpy(y), torch.from_numpy(w)
    for _ in range(steps):
        opt.zero_grad()
        loss = (torch.nn.functional.cross_entropy(lin(xt), yt, reduction="none") * wt).sum() / wt.sum()
        loss.backward()
        opt.step()
    return lin


def accuracy(lin, x, y) -> float:
    with torch.no_grad():
        return float((lin(torch.from_numpy(x)).argmax(1).numpy() == y).mean()) if len(y) else float("nan")


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(RefitConfig, args)
    torch.set_num_threads(1)
    if not args.photos and not args.sim_homes and not args.extra_homes:
        raise UserError("give --photos and/or --sim-homes / --extra-homes: there is nothing to fit the head on")
    clf = load_classifier(args.classifier)
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    parts = {}
    if args.photos:
        x, y = _photo_features(clf, args.photos, cache)
        fraction, seed = _photo_holdout(args, cfg, clf)
        held = np.zeros(len(y), bool)
        held[holdout_split(y, fraction, seed)[1]] = True
        parts["photos"] = (x[~held], y[~held])
        if held.any():
            parts["photos_holdout"] = (x[held], y[held])
    sim_homes = _home_features(clf, args.sim_homes, cache) if args.sim_homes else []
    extra_homes = _home_features(clf, args.extra_homes, cache) if args.extra_homes else []
    if sim_homes or extra_homes:
        parts["sim"] = _stack(sim_homes + extra_homes)
    if args.val_homes:
        parts["sim_val"] = _stack(_home_features(clf, args.val_homes, cache))
    train_keys = [k for k in ("photos", "sim") if k in parts]
    x = np.concatenate([parts[k][0] for k in train_keys]).astype(np.float32)
    y = np.concatenate([parts[k][1] for k in train_keys])
    weight = {"photos": cfg.photo_weight, "sim": 1.0}
    w = _weights([(parts[k][1], weight[k]) for k in train_keys])
    mu, sd = x.mean(0), x.std(0) + 1e-6
    norm = lambda a: ((a - mu) / sd).astype(np.float32)  # noqa: E731
    sel = [k for k in ("photos_holdout", "sim_val") if k in parts]
    if not sel:
        raise UserError("no selection set: give --holdout > 0 with --photos, or --val-homes")
    table = []
    for wd in WEIGHT_DECAYS:
        lin = fit_linear_head(norm(x), y, w, len(clf.labels), wd, cfg.steps, cfg.seed)
        accs = {k: accuracy(lin, norm(parts[k][0]), parts[k][1]) for k in sel}
        table.append((float(np.mean(list(accs.values()))), wd, accs, lin))
        print(f"weight decay {wd:g}: " + ", ".join(f"{k} {v:.3f}" for k, v in accs.items()), flush=True)
    best_score, best_wd, best_accs, lin = max(table, key=lambda t: t[0])
    with torch.no_grad():  # fold the standardisation into the layer: W' = W / sd, b' = b - W' mu
        W = lin.weight / torch.from_numpy(sd)
        b = lin.bias - W @ torch.from_numpy(mu)
        head = clf.head
        if not isinstance(head, torch.nn.Linear) or head.weight.shape != W.shape:
            raise UserError(f"{args.classifier}: head is not a {W.shape[1]}->{W.shape[0]} linear layer; cannot refit it")
        head.weight.copy_(W)
        head.bias.copy_(b)
    info = {"refit_head": {"from": str(args.classifier), "photos": args.photos, "sim_homes": args.sim_homes,
                           "extra_homes": args.extra_homes, "val_homes": args.val_homes, "weight_decay": best_wd, "selection": best_accs,
                           "n_train": {k: int(len(parts[k][1])) for k in train_keys}}}
    save_classifier(args.out, clf, info)
    _write_out_of_fold(args, cfg, clf, parts, sim_homes, extra_homes, weight, norm, best_wd, cache)
    print(json.dumps({"out": args.out, **info["refit_head"]}, indent=1))
    return 0


def _write_out_of_fold(args, cfg: RefitConfig, clf, parts, sim_homes, extra_homes, weight, norm, wd, cache: Path) -> None:
    """Probabilities of each training home (and of each extra home with --extra-out-of-fold) from a
    head fitted without that home.

    The policy trains on these: with in-sample probabilities the classifier looks far more
    reliable on its own training homes than on new ones, and the policy learns to inherit too
    much (seen in development: 0.96 in-sample vs about 0.5 on other homes).
    """
    pool = sim_homes + extra_homes  # held out one at a time, in this order
    held_out = pool if cfg.extra_out_of_fold else sim_homes
    if not held_out or len(pool) < 2:
        return
    from scenepolicy.training.features import out_of_fold_path

    final_hash = state_hash(load_classifier(args.out))
    photos = [k for k in ("photos",) if k in parts]
    for i, (home, f, y, use) in enumerate(held_out):
        xs, ys = _stack([h for j, h in enumerate(pool) if j != i])
        x = np.concatenate([parts[k][0] for k in photos] + [xs])
        yy = np.concatenate([parts[k][1] for k in photos] + [ys])
        w = _weights([(parts[k][1], weight[k]) for k in photos] + [(ys, weight["sim"])])
        lin = fit_linear_head(norm(x), yy, w, len(clf.labels), wd, cfg.steps, cfg.seed)
        with torch.no_grad():
            probs = torch.softmax(lin(torch.from_numpy(norm(np.nan_to_num(f)))), 1).numpy().astype(np.float32)
        probs[np.isnan(f[:, 0])] = np.nan
        path = out_of_fold_path(cache, home, final_hash)
        array_cache.save(path, probs)
        own = probs[use].argmax(1) == y[use]
        print(f"out-of-fold probabilities of {home.name}: single-view accuracy {own.mean():.3f} -> {path}", flush=True)
