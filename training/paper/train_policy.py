"""Train the inherit-or-rotate DQN policy (Algorithm 2, Table I) on generated paths of homes.

``scenepolicy train policy --data data/gated/train --val data/gated/val --bundle models/default
--variant faithful --out runs/policy/faithful``

Writes to ``--out``: ``config.json``; per seed ``seed_<s>/rewards.csv`` (reward of every step),
``seed_<s>/selection.csv`` (validation figures of every checkpoint, one per 25 steps) and
``seed_<s>/best.pt`` (the checkpoint selected on the validation homes: acc first, then re);
``best.pt`` (the best seed's), ``reward_curve.png`` (mean reward per 100 steps, mean and std
over seeds, like the paper's Figure 5) and ``summary.json``.

Every field of ``training.paper.dqn.DQNConfig`` is a flag (Table I's schedule included: ``--help`` shows
each default); ``--variant`` sets some of them first, the flags given override it.

With ``--freeze-backbone`` (the default for every variant but ``paper``) the policy head trains on
the classifier's cached per-view features: minutes on a CPU. ``--no-freeze-backbone`` fine-tunes
the backbone(s) on decoded images as the paper does: hours on a CPU (see ``--max-steps`` to time
a few steps). The validation homes choose checkpoints and tune ``stay_prob``; never pass test homes.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

from scenepolicy.errors import UserError

DEFAULT_CACHE = "runs/cache/features"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from scenepolicy.training.config_flags import add_config_flags
    from scenepolicy.training.paper.dqn import VARIANTS, DQNConfig

    parser.add_argument("--data", required=True, nargs="+", metavar="DIR",
                        help="training homes: one or more folders of home folders (AVD layout)")
    parser.add_argument("--val", help="validation homes for checkpoint selection and tuning (default: ../val beside the first DIR when it exists)")
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--classifier", help="classifier checkpoint (scenepolicy train classifier)")
    src.add_argument("--bundle", help="or a bundle whose classifier graphs give the features (frozen-backbone variants; "
                                      "homes the classifier never trained on, so no out-of-fold probabilities are needed)")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--max-steps", type=int, default=None, help="stop each seed after this many steps (timing runs)")
    parser.add_argument("--cache", default=DEFAULT_CACHE, help="per-view feature cache folder (default: %(default)s)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_config_flags(parser, DQNConfig, variants={k: v for k, v in VARIANTS.items() if v})


def _load_homes(path: str, what: str):
    from scenepolicy.data.avd import load_homes

    p = Path(path)
    if not p.exists():
        raise UserError(f"{p}: {what} folder not found (make homes with `make data` or pass an AVD folder)")
    homes = load_homes(p)
    if not homes:
        raise UserError(f"{p}: no home folders in it (a home folder has jpg_rgb/ and annotations.json)")
    return homes


def build_homeset(homes, classifier, cache: str, progress: bool, out_of_fold: bool = False):
    """Per-view arrays of homes; training homes take out-of-fold probabilities when the
    classifier's head was fitted on them (see training/refit_head.py). A bundle's classifier
    (``training.onnx_models.OrtClassifier``) gives the arrays the evaluation itself uses."""
    from scenepolicy.training.paper.dqn import HomeSet
    from scenepolicy.training.features import home_arrays
    from scenepolicy.training.onnx_models import OrtClassifier, home_arrays_for

    if isinstance(classifier, OrtClassifier):
        arrays = [home_arrays_for(h, classifier, None, cache) for h in homes]
    else:
        arrays = [home_arrays(h, classifier, cache, progress=progress, out_of_fold=out_of_fold) for h in homes]
    return HomeSet(homes, arrays, tuple(classifier.labels))


def tune_stay_prob(data, paths) -> dict:
    """SRM-Bayes stay probability with the best accuracy on the given (training/validation) paths."""
    from scenepolicy.training.baselines import tune_stay_prob as tune

    by_home = {}
    for h, p in paths:
        by_home.setdefault(h, []).append(p)
    tune_set = [(by_home[h], data.arrays[h].probs, data.truths[h]) for h in sorted(by_home)]
    return tune(tune_set)


def save_selection(rows: list[dict], path: Path) -> None:
    if not rows:
        return
    keys = list(rows[0].keys())
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def _std(values) -> float:
    """Std over seeds; inf when a seed had no correct node (re = inf)."""
    v = np.asarray(values, np.float64)
    return float(v.std()) if np.isfinite(v).all() else float("inf")


def run(args: argparse.Namespace) -> int:
    from scenepolicy.training.classifier import load_classifier
    from scenepolicy.training.config_flags import given
    from scenepolicy.training.paper.dqn import DQNConfig, SeedResult, Validator, make_paths, plot_reward_curve, selection_key, train_seed, variant_config
    from scenepolicy.training.paper.policy_model import save_policy

    progress = not args.no_progress
    try:
        flags = given(DQNConfig, args)  # a --variant's settings first, then the flags given
        cfg = variant_config(flags.get("variant", DQNConfig.variant), **flags)
    except ValueError as e:
        raise UserError(str(e)) from None
    val_dir = args.val
    if val_dir is None:
        cand = Path(args.data[0]).resolve().parent / "val"
        val_dir = str(cand) if cand.is_dir() and cand not in {Path(d).resolve() for d in args.data} else None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    if args.bundle:
        from scenepolicy.bundle import load_bundle
        from scenepolicy.training.onnx_models import OrtClassifier

        if cfg.freeze_backbone is False:
            raise UserError("--bundle gives frozen features only: drop --no-freeze-backbone or pass --classifier CKPT")
        classifier = OrtClassifier(load_bundle(args.bundle), threads=2)
    else:
        classifier = load_classifier(args.classifier)
    train_homes = [h for d in args.data for h in _load_homes(d, "training homes")]
    names = [h.name for h in train_homes]
    repeated = sorted(n for n, k in Counter(names).items() if k > 1)
    if repeated:
        raise UserError(f"--data {' '.join(args.data)}: homes {repeated} appear in more than one folder; give each home once")
    val_homes = _load_homes(val_dir, "validation homes") if val_dir else []
    overlap = {h.name for h in train_homes} & {h.name for h in val_homes}
    if overlap:
        raise UserError(f"{val_dir}: homes {sorted(overlap)} are also training homes; keep validation homes apart")
    t0 = time.time()
    train = build_homeset(train_homes, classifier, args.cache, progress, out_of_fold=True)
    val = build_homeset(val_homes, classifier, args.cache, progress) if val_homes else None
    t_feat = time.time() - t0
    train_paths = make_paths(train_homes, cfg.paths_per_home, cfg.path_seed, cfg.min_nodes, cfg.max_nodes)
    val_paths = make_paths(val_homes, cfg.val_paths_per_home, cfg.val_path_seed, cfg.min_nodes, cfg.max_nodes) if val else []
    tuning = None
    if cfg.stay_prob is None:
        tuning = tune_stay_prob(train, train_paths)
        cfg.stay_prob = tuning["stay_prob"]
    rule = cfg.rule()
    print(f"scenepolicy train policy: variant {cfg.variant}; config:", file=sys.stderr)
    print(json.dumps(cfg.to_dict(), indent=2), file=sys.stderr)
    print(
        f"{len(train_homes)} training homes, {len(train_paths)} paths, {sum(len(p) for _, p in train_paths)} nodes per epoch; "
        f"{len(val_homes)} validation homes, {len(val_paths)} paths; labelling {rule.to_dict()}"
        + (f" (stay_prob tuned on training homes: SRM-Bayes acc {tuning['acc']:.3f})" if tuning else ""),
        file=sys.stderr,
    )
    (out / "config.json").write_text(json.dumps({"config": cfg.to_dict(), "stay_prob_tuning": tuning, "classifier": str(args.classifier or args.bundle),
                                                 "train_homes": names, "val_homes": [h.name for h in val_homes]}, indent=2))
    validator = Validator(val, val_paths, rule, cfg.method) if val else None
    if validator is None:
        print("no validation homes: each seed keeps its last checkpoint", file=sys.stderr)
    backbone = None if args.bundle else classifier.backbone  # a bundle's graphs are never trained
    results: list[SeedResult] = []
    for seed in cfg.seeds:
        sd = out / f"seed_{seed}"
        res = train_seed(
            cfg, seed, train, train_paths, validator, backbone=backbone, input_spec=classifier.input_spec,
            csv_path=sd / "rewards.csv", progress=progress, max_steps=args.max_steps,
        )
        results.append(res)
        save_selection(res.selection, sd / "selection.csv")
        res.net.load_state_dict(res.best_state)
        meta = {"seed": seed, "step": res.best_step, "val": res.best_metrics, "train_seconds": res.seconds}
        save_policy(sd / "best.pt", res.net, variant=cfg.variant, config={**cfg.to_dict(), **meta}, labels=train.labels,
                    labelling=rule, classifier=str(Path(args.classifier or args.bundle).resolve()), metrics=res.best_metrics)
        bm = res.best_metrics
        print(
            f"seed {seed}: {len(res.rewards)} steps in {res.seconds:.0f}s; best step {res.best_step}"
            + (f": val acc {bm['acc']:.3f} re {bm['re']:.3f} runs/node {bm['runs_per_node']:.3f}" if bm else ""),
            file=sys.stderr,
        )
    best = max(results, key=lambda r: selection_key(r.best_metrics, cfg.select_max_re) if r.best_metrics else (0,))
    (out / "best.pt").write_bytes((out / f"seed_{best.seed}" / "best.pt").read_bytes())
    curve = None
    if min(len(r.rewards) for r in results) >= 100:
        curve = str(plot_reward_curve([r.rewards for r in results], out / "reward_curve.png", f"{cfg.variant}: reward per step"))
    vals = [r.best_metrics for r in results if r.best_metrics]
    summary = {
        "variant": cfg.variant,
        "config": cfg.to_dict(),
        "feature_seconds": t_feat,
        "seeds": {str(r.seed): {"best_step": r.best_step, "steps": len(r.rewards), "seconds": r.seconds, "val": r.best_metrics} for r in results},
        "val_mean": {k: float(np.mean([v[k] for v in vals])) for k in ("acc", "re", "runs_per_node", "inherit_rate")} if vals else None,
        "val_std": {k: _std([v[k] for v in vals]) for k in ("acc", "re", "runs_per_node", "inherit_rate")} if vals else None,
        "best_seed": best.seed,
        "reward_curve": curve,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    if summary["val_mean"]:
        m, s = summary["val_mean"], summary["val_std"]
        print(f"{cfg.variant}: val acc {m['acc']:.3f} +- {s['acc']:.3f}, re {m['re']:.3f} +- {s['re']:.3f} over {len(vals)} seeds; best seed {best.seed} -> {out / 'best.pt'}", file=sys.stderr)
    return 0
