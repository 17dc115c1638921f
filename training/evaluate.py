"""Evaluate labelling methods on test homes: every method walks the same seeded paths, and the
report gives accuracy, classifier runs and compute per node (the paper's Tables II and III).

Example (the bundle defaults to models/default)::

    scenepolicy eval --data data/homes/test --out runs/eval
    scenepolicy eval --data DIR --out DIR --policy CKPT [--classifier CKPT] --methods srm,srm-bayes,ours
        [--vsm CKPT] [--seeds-policies CKPT,...] [--tune-on DIR] [--paths N] [--seed S] [--json]

Writes ``results.json``, ``results.md`` (Table II and Table III shaped tables),
``fig6_paths.png`` (path instances) and ``fig7_path.png`` (one path: views, actions, labels).
Progress goes to stderr (a bar on a terminal, one line per stage or per 10% elsewhere);
warnings (untuned baselines, homes unlike the bundle's training homes) and notes (a method
skipped) go to stdout, or to stderr with ``--json``.

Accuracy figures come from per-view arrays (features and softmax of every view, computed once
per home and cached); every method walks the same seeded paths of a home
(``scenepolicy.data.paths.generate_paths`` with ``home_seed(seed, home)``), so the numbers compare.
``mct`` comes from replaying a seeded sample of node positions (the same positions for every
method) with the real models on one backend, once every walk is done, every method and seed in
turn at each node so that the machine's drift falls on all alike (``training.timed_replay``): ONNX Runtime
with ``--bundle`` (fp32 or int8, as the bundle says), torch eager with checkpoints; policy
checkpoints evaluated next to a bundle (``--vsm``, ``--seeds-policies``) have their head exported
to ONNX first so they are timed on the same backend. Image decoding is timed apart.

Tuned parameters (SRM-Bayes stay probability, shared by its every-k variants and VSM's fusion;
the threshold baseline's tau and rule) are chosen on ``--tune-on`` homes (training / validation
homes, never the test homes); without ``--tune-on`` a sibling ``val`` folder of ``--data`` is
used when it exists, else documented defaults (marked untuned, with a warning).

The VSM row needs a VSM policy checkpoint (``--vsm``, trained with ``scenepolicy train policy
--variant vsm``); the bundle ships none, so without ``--vsm`` the row is skipped with a note.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from scenepolicy.actions import ROTATE_0
from scenepolicy.data.places import places_root
from scenepolicy.errors import UserError
from scenepolicy.labelling import LabellingRule
from scenepolicy.training import baselines as B
from scenepolicy.data.metrics import LOOK_AROUND, NodeResult, as_result, average, count, mean_std, pooled

METHODS = ("srm", "srm-bayes", "srm-bayes-k2", "srm-bayes-k3", "threshold", "vsm", "none", "random", "faithful", "ours", "oracle")
ORACLES = ("oracle-confident", "oracle-best", "oracle-any")
ALIASES = {"oracle": ("oracle-confident", "oracle-best")}
DISPLAY = {
    "srm": "SRM (initial view)",
    "srm-bayes": "SRM-Bayes",
    "srm-bayes-k2": "SRM-Bayes, every 2nd node",
    "srm-bayes-k3": "SRM-Bayes, every 3rd node",
    "threshold": "inherit while prev. score >= tau",
    "vsm": "VSM (view selection + Bayes fusion)",
    "none": "No action + SRM",
    "random": "Random action + SRM",
    "faithful": "Paper-faithful policy (reference)",
    "ours": "Ours (policy + classifier)",
    "oracle-confident": "oracle: most confident of 12 views",
    "oracle-best": "oracle: best possible actions",
    "oracle-any": "oracle: any of 12 views right (INFLATED)",
}
TABLE2 = ("srm", "srm-bayes", "srm-bayes-k2", "srm-bayes-k3", "threshold", "vsm", "faithful", "ours", "oracle-confident", "oracle-best", "oracle-any")
TABLE3 = ("none", "random", "ours")
DEFAULT_STAY, DEFAULT_TAU = 0.9, 0.5
DEFAULT_BUNDLE = "models/default"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, help="folder of test homes (AVD layout), or one home folder")
    p.add_argument("--bundle", help=f"model bundle folder (ONNX Runtime): classifier + policy (default {DEFAULT_BUNDLE} "
                                    "when no --policy, --classifier or --seeds-policies is given)")
    p.add_argument("--policy", help="policy checkpoint (.pt) when not using --bundle")
    p.add_argument("--classifier", help="classifier checkpoint (.pt); default: the one the policy checkpoint names")
    p.add_argument("--methods", default=None,
                   help=f"comma-separated, from {', '.join(METHODS + ORACLES)} (default: all; 'faithful' when --faithful is given)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--json", action="store_true", help="print results.json on stdout")
    p.add_argument("--paths", type=int, default=300, help="paths per home (default 300)")
    p.add_argument("--min-nodes", type=int, default=4)
    p.add_argument("--max-nodes", type=int, default=12)
    p.add_argument("--seed", type=int, default=0, help="seed of the path sets and of the random baseline")
    p.add_argument("--tune-on", help="training/validation homes to tune SRM-Bayes and the threshold on (never test homes)")
    p.add_argument("--tune-paths", type=int, default=200, help="paths per tuning home")
    p.add_argument("--budget", type=float, default=0.40, help="classifier runs per node allowed to the threshold baseline when tuning tau")
    p.add_argument("--vsm", help="VSM policy checkpoint(s) (variant 'vsm'), comma-separated for several seeds; "
                                 "without it the vsm row is skipped with a note")
    p.add_argument("--seeds-policies", help="several policy checkpoints (training seeds) for 'ours': mean and std")
    p.add_argument("--faithful", help="paper-faithful policy checkpoint(s), comma-separated seeds: the reference row 'faithful'")
    p.add_argument("--threads", type=int, default=1, help="intra-op threads for the timed replay (default 1)")
    p.add_argument("--bulk-threads", type=int, default=2, help="threads for computing per-view arrays")
    p.add_argument("--timed-nodes", type=int, default=400, help="node positions replayed for mct (default 400: a sample's classifier "
                   "runs per node stray from the walk's by about 0.5/sqrt(n), 0.025 at 400, and mct with them)")
    p.add_argument("--timing-repeats", type=int, default=3, help="replays per timed node; its median counts (default 3)")
    p.add_argument("--cache", help="cache folder for per-view arrays (default OUT/cache)")
    p.add_argument("--prices", default="0.05,0.08,0.12,0.18,0.22,0.25,0.28,0.3,0.33,0.35,0.4,0.5,0.7",
                   help="run prices at which the gated policy's frontier is drawn (default 0.05,...,0.7)")
    p.add_argument("--quiet", action="store_true", help="no progress output and no per-method lines (warnings stay)")


# --------------------------------------------------------------------------------------------
# argument checks and model loading
# --------------------------------------------------------------------------------------------


def parse_methods(text: str) -> list[str]:
    known = set(METHODS) | set(ORACLES)
    out: list[str] = []
    for raw in (m.strip() for m in text.split(",")):
        if not raw:
            continue
        if raw not in known:
            raise UserError(f"--methods: unknown method {raw!r}; choose from {', '.join(METHODS + ORACLES)}")
        for m in ALIASES.get(raw, (raw,)):
            if m not in out:
                out.append(m)
    if not out:
        raise UserError("--methods: no method given")
    return out


def _split(s: str | None) -> list[str]:
    return [x.strip() for x in (s or "").split(",") if x.strip()]


def _no_onnx(path: str, flag: str) -> None:
    if str(path).endswith(".onnx"):
        raise UserError(
            f"{path}: {flag} takes a torch checkpoint; for ONNX graphs pass the bundle folder they belong to "
            "with --bundle (written by `scenepolicy export`), since the walk needs the backbone, classifier head "
            "and policy graphs together"
        )


class Models:
    """The classifier and policies, as runners for the walk (accuracy) and the timed replay."""

    def __init__(self, args: argparse.Namespace, methods: Sequence[str], out: Path):
        from scenepolicy.training import onnx_models as O

        self.notes: list[str] = []
        self.bundle = None
        try:
            self.prices = [float(x) for x in str(getattr(args, "prices", "") or "").split(",") if x.strip()]
        except ValueError:
            raise UserError(f"--prices {args.prices!r}: comma-separated numbers such as 0.1,0.25,0.5") from None
        self.ours: list[dict] = []  # {"name", "walk": runner, "timed": runner}
        self.vsm: list[dict] = []
        need_policy = "ours" in methods
        if args.policy and Path(args.policy).is_dir() and not args.bundle:
            args.bundle, args.policy = args.policy, None
        if not (args.bundle or args.policy or args.classifier or args.seeds_policies) and Path(DEFAULT_BUNDLE).is_dir():
            args.bundle = DEFAULT_BUNDLE
        ckpts = _split(args.seeds_policies) or ([args.policy] if args.policy else [])
        if args.bundle:
            from scenepolicy.bundle import load_bundle

            if args.classifier:
                raise UserError(f"--classifier {args.classifier}: the bundle {args.bundle} has its own classifier; give --bundle or --classifier, not both")
            self.bundle = load_bundle(args.bundle)
            self.classifier = O.OrtClassifier(self.bundle, args.threads)
            self.bulk = O.OrtClassifier(self.bundle, args.bulk_threads)
            if need_policy and not ckpts and self.bundle.policy_kind == "gated":
                from scenepolicy.training.gated_eval import GatedPolicy

                pol = GatedPolicy.from_bundle(self.bundle, args.threads)
                self.ours.append({"name": pol.name, "walk": pol, "timed": pol})
            elif need_policy and not ckpts:
                pol = O.OrtPolicy(self.bundle, args.threads)
                self.ours.append({"name": f"{self.bundle.name} {self.bundle.version} (bundle)", "walk": pol, "timed": pol})
            self.backend = self.classifier.backend
        else:
            if not (args.policy or args.classifier or _split(args.seeds_policies)):
                raise UserError(f"give the models: --bundle DIR, or --policy CKPT (with --classifier CKPT); the default "
                                f"bundle {DEFAULT_BUNDLE} is not in {Path.cwd()} (run from the repository root, or pass --bundle)")
            first = args.policy or (_split(args.seeds_policies) or [None])[0]
            clf_path = args.classifier
            if clf_path is None:
                from scenepolicy.training.policy_model import load_policy

                _no_onnx(first, "--policy")
                ref = load_policy(first).classifier_ref
                if not isinstance(ref, str):
                    raise UserError(f"{first}: the policy checkpoint does not name its classifier file: pass --classifier CKPT")
                clf_path = ref
            _no_onnx(clf_path, "--classifier")
            from scenepolicy.training.classifier import load_classifier

            clf = load_classifier(clf_path)
            self.classifier = O.TorchClassifier(clf, args.threads)
            self.bulk = self.classifier
            self.torch_classifier = clf
            self.backend = self.classifier.backend
        self.labels = tuple(self.classifier.labels)
        if need_policy and not self.ours and not ckpts:
            raise UserError("method 'ours' needs a policy: --bundle DIR, --policy CKPT or --seeds-policies CKPT,...")
        if need_policy:
            for c in ckpts:
                self.ours.append(self._policy_ckpt(c, out, "policy"))
        self.faithful: list[dict] = []
        if "faithful" in methods:
            faithful = _split(getattr(args, "faithful", None))
            if not faithful:
                raise UserError("method 'faithful' needs its checkpoints: --faithful CKPT[,CKPT...] (variant 'faithful'), or leave it out of --methods")
            self.faithful = [self._policy_ckpt(c, out, "faithful") for c in faithful]
        if "vsm" in methods:
            if not _split(args.vsm):
                raise UserError("method 'vsm' needs the VSM checkpoint: --vsm CKPT (a policy trained with variant 'vsm'), or leave vsm out of --methods")
            for c in _split(args.vsm):
                self.vsm.append(self._policy_ckpt(c, out, "vsm"))

    def _policy_ckpt(self, path: str, out: Path, role: str) -> dict:
        from scenepolicy.training import onnx_models as O
        from scenepolicy.training.gated_eval import GatedPolicy, is_gated_checkpoint
        from scenepolicy.training.policy_model import load_policy

        _no_onnx(path, "--vsm" if role == "vsm" else "--policy")
        if role == "policy" and is_gated_checkpoint(path):
            pol = GatedPolicy.from_checkpoint(path, self.bundle, self.classifier.threads)
            return {"name": str(path), "walk": pol, "timed": pol, "variant": "gated"}
        model = load_policy(path)
        if tuple(model.labels) and tuple(model.labels) != self.labels:
            raise UserError(f"{path}: policy labels {list(model.labels)} differ from the classifier's {list(self.labels)}")
        if role == "vsm" and model.variant != "vsm":
            self.notes.append(f"{path}: variant is {model.variant!r}, not 'vsm'; used as the VSM policy anyway")
        walk = O.TorchPolicy(model, self.classifier.threads)
        timed = walk
        if self.bundle is not None:
            if model.policy_kind != "shared_backbone" or getattr(model, "backbone", None) is not None:
                raise UserError(f"{path}: only a shared-backbone policy head can run next to a bundle's backbone; export it into its own bundle")
            onnx = out / "cache" / f"{role}-{Path(path).stem}-head.onnx"
            O.export_vsm_head(model, onnx)
            timed = O.OrtPolicy(head_path=onnx, threads=self.classifier.threads, labelling=model.labelling,
                                uses_prev_probs=model.uses_prev_probs)
        return {"name": str(path), "walk": walk, "timed": timed, "variant": model.variant}


# --------------------------------------------------------------------------------------------
# the evaluation
# --------------------------------------------------------------------------------------------


def _log(args, msg: str) -> None:
    if not args.quiet:
        print(msg, file=sys.stderr, flush=True)


def _say(args, kind: str, msg: str) -> None:
    """A warning or note for the user: on stdout (where the 'wrote ...' line goes), on stderr
    with --json so that stdout stays one JSON document."""
    print(f"{kind}: {msg}", file=sys.stderr if getattr(args, "json", False) else sys.stdout, flush=True)


def _bar(args, total: int, desc: str, unit: str, **kw):
    from scenepolicy.progress import progress_bar

    return progress_bar(total=total, desc=desc, unit=unit, enabled=not args.quiet, **kw)


def _homes(path: str, what: str):
    from scenepolicy.data.avd import load_homes

    p = Path(path)
    if not p.exists():
        raise UserError(f"{p}: {what} folder not found (make data writes data/homes/{{train,val,test}})")
    return load_homes(p)


def _paths(home, n: int, seed: int, args) -> list:
    from scenepolicy.data.paths import generate_paths, home_seed

    return generate_paths(home, n, home_seed(seed, home.name), args.min_nodes, args.max_nodes)


def _arrays(homes, models: Models, cache: Path, policy=None, args=None, desc: str = "features"):
    """Per-view arrays of ``homes``, with a progress bar over their views (``args.quiet``: none)."""
    from scenepolicy.training import onnx_models as O

    total = sum(len(h.all_views()) for h in homes)
    with _bar(args or argparse.Namespace(quiet=True), total, desc, "views", mininterval=1.0) as bar:
        return [O.home_arrays_for(h, models.bulk, policy, cache, progress=bar) for h in homes]


def _figures_of(results: list[list[list[NodeResult]]], homes) -> dict:
    per_home = {h.name: count(r).figures() for h, r in zip(homes, results)}
    return {"per_home": per_home, "avg": average(per_home), "pooled": _pooled(results)}


def _pooled(results) -> dict:
    return pooled(count(r) for r in results)


def _clean(x: Any) -> Any:
    """JSON-safe: inf/nan -> None (with the figure kept readable in results.md)."""
    if isinstance(x, float) and (math.isinf(x) or math.isnan(x)):
        return None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x


def panel_warnings(homes, bundle) -> list[str]:
    """Homes without the photo panels the bundle's models were trained with (simulated homes
    say so in home.json): their accuracy is not what the bundle's figures promise."""
    if bundle is None:
        return []
    trained = json.dumps(bundle.read_provenance().get("training") or {})
    if "photo" not in trained and "gated" not in str(bundle.policy_kind):
        return []
    bare = []
    for h in homes:
        meta = Path(h.root) / "home.json"
        if meta.is_file():
            try:
                panels = json.loads(meta.read_text()).get("photo_panels")
            except (OSError, json.JSONDecodeError):
                continue
            if panels is not None and len(panels) == 0:
                bare.append(h.name)
    if not bare:
        return []
    return [f"homes {', '.join(bare)} have no photo panels, but the bundle was trained on homes with them: expect lower "
            "accuracy than the bundle's figures (make homes like its training homes with: scenepolicy sim generate "
            f"--photos DIR --photo-panels F, e.g. --photos {places_root() / 'val'} --photo-panels 1)"]


VSM_SKIPPED = ("vsm skipped: no VSM checkpoint given (the bundle ships none); train one with "
               "'scenepolicy train policy --variant vsm' and pass --vsm CKPT")


def untuned_warning(tuned: dict, methods: Sequence[str]) -> str | None:
    tuned_methods = [m for m in methods if m in ("srm-bayes", "srm-bayes-k2", "srm-bayes-k3", "threshold", "vsm")]
    if not tuned or tuned.get("source") or not tuned_methods:
        return None
    return (f"{', '.join(tuned_methods)} untuned: no --tune-on homes and no val/ folder beside --data, so they use the "
            f"defaults stay_prob={DEFAULT_STAY}, tau={DEFAULT_TAU}; pass --tune-on DIR (training or validation homes) for "
            "tuned baselines")


def tune(args, models: Models, data_dir: Path, cache: Path) -> dict:
    """Stay probability and threshold chosen on training / validation homes only."""
    src = args.tune_on
    auto = False
    if src is None:
        sib = data_dir.parent / "val"
        if sib.is_dir() and sib.resolve() != data_dir.resolve():
            src, auto = str(sib), True
    if src is None:
        return {"source": None, "stay_prob": DEFAULT_STAY, "tau": DEFAULT_TAU, "threshold_rule": {"kind": "overwrite"},
                "note": f"untuned: no --tune-on homes given; defaults stay_prob={DEFAULT_STAY}, tau={DEFAULT_TAU}"}
    if Path(src).resolve() == data_dir.resolve():
        raise UserError(f"--tune-on {src}: the tuning homes are the test homes; tune on training or validation homes")
    homes = _homes(src, "--tune-on")
    tune_set = []
    for h, a in zip(homes, _arrays(homes, models, cache, args=args, desc=f"features of the tuning homes ({Path(src).name})")):
        tune_set.append((_paths(h, args.tune_paths, args.seed + 7919, args), a.probs, B.truth_indices(h, models.labels)))
    stay = B.tune_stay_prob(tune_set)
    thr = B.tune_threshold(tune_set, args.budget, rules=(B.OVERWRITE, LabellingRule("bayes", stay["stay_prob"])))
    return {
        "source": str(src) + (" (sibling of --data, picked automatically)" if auto else ""),
        "homes": [h.name for h in homes],
        "paths_per_home": args.tune_paths,
        "stay_prob": stay["stay_prob"],
        "stay_grid": stay["grid"],
        "tau": thr["tau"],
        "threshold_rule": thr["rule"],
        "threshold_budget_runs_per_node": args.budget,
        "threshold_within_budget": thr["within_budget"],
        "threshold_tuning_acc": thr["acc"],
        "threshold_tuning_runs_per_node": thr["runs_per_node"],
        "note": "stay_prob: best mean SRM-Bayes accuracy over the tuning homes; tau and rule: best mean accuracy "
                f"among settings with <= {args.budget} classifier runs per node on the tuning homes",
    }


def evaluate(args: argparse.Namespace) -> dict:
    t_start = time.perf_counter()
    default = ",".join(m for m in METHODS if m != "faithful" or getattr(args, "faithful", None))
    methods = parse_methods(args.methods or default)
    skipped: dict[str, str] = {}
    if "vsm" in methods and not _split(args.vsm):
        methods.remove("vsm")
        skipped["vsm"] = VSM_SKIPPED
    data_dir = Path(args.data)
    if not data_dir.exists():
        raise UserError(f"{data_dir}: --data folder not found (make data writes data/homes/test)")
    if args.paths < 1:
        raise UserError(f"--paths must be >= 1, got {args.paths}")
    if args.threads < 1 or args.bulk_threads < 1:
        raise UserError("--threads and --bulk-threads must be >= 1")
    if not methods:
        for note in skipped.values():
            _say(args, "note", note)
        return {"methods": {}, "skipped": skipped}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cache = Path(args.cache) if args.cache else out / "cache"
    homes = _homes(args.data, "--data")
    models = Models(args, methods, out)
    for note in skipped.values():
        _say(args, "note", note)
    for w in panel_warnings(homes, models.bundle):
        models.notes.append(w)
        _say(args, "warning", w)
    if models.bundle is None:
        import torch

        torch.set_num_threads(args.bulk_threads)
    _log(args, f"eval: {len(homes)} homes, methods {', '.join(methods)}, backend {models.backend}")
    arrays = _arrays(homes, models, cache, args=args, desc=f"features of {len(homes)} home(s)")
    truths = [B.truth_indices(h, models.labels) for h in homes]
    paths = [_paths(h, args.paths, args.seed, args) for h in homes]
    tuned = tune(args, models, data_dir, cache) if any(m in methods for m in ("srm-bayes", "srm-bayes-k2", "srm-bayes-k3", "threshold", "vsm")) else {}
    stay = tuned.get("stay_prob", DEFAULT_STAY)
    w = untuned_warning(tuned, methods)
    if w:
        models.notes.append(w)
        _say(args, "warning", w)
    t_arrays = time.perf_counter() - t_start
    if models.bundle is None:  # torch: arrays were computed with --bulk-threads, the timed replay uses --threads
        import torch

        torch.set_num_threads(args.threads)

    # node positions replayed for mct: the same (home, path, step) for every method
    rng = np.random.default_rng(args.seed)
    all_pos = [(h, i, t) for h in range(len(homes)) for i, p in enumerate(paths[h]) for t in range(len(p))]
    pick = rng.choice(len(all_pos), size=min(args.timed_nodes, len(all_pos)), replace=False)
    positions = [all_pos[j] for j in sorted(pick)]

    def sample(res) -> list[tuple[Any, NodeResult]]:
        return [(homes[h], res[h][i][t]) for h, i, t in positions]

    pending: list[tuple[Any, dict]] = []  # (replay, the mct dict it fills): timed together once the walks are done

    def timed(res, policy=None, rule=B.OVERWRITE) -> dict:
        from scenepolicy.training.timed_replay import NodeReplay

        mct: dict = {}
        pending.append((NodeReplay(sample(res), models.classifier, policy, rule), mct))
        return mct

    def simple(fn, replay_rule=B.OVERWRITE, **params) -> dict:
        res = [fn(paths[h], arrays[h].probs, truths[h]) for h in range(len(homes))]
        return {**_figures_of(res, homes), "mct": timed(res, None, replay_rule), "params": params, "_res": res}

    bayes = LabellingRule("bayes", stay)
    results: dict[str, dict] = {}
    walks = _bar(args, len(methods), "walks", "methods", step_pct=200)  # lines: start, end; the method lines between
    for i, m in enumerate(methods):
        t0 = time.perf_counter()
        walks.set_description(f"walks ({m})")
        if m in ("srm",):
            r = simple(B.srm)
        elif m == "none":
            r = simple(lambda p, pr, tr: B.fixed_action(p, pr, tr, ROTATE_0), action="rotate_0")
            r["note"] = "always rotate_0 and classify: identical to SRM by construction"
        elif m == "random":
            r = simple(lambda p, pr, tr: B.random_action(p, pr, tr, args.seed), seed=args.seed, rule="overwrite")
            r["note"] = "uniform over the six actions (inherit masked at a path's first node)"
        elif m == "srm-bayes":
            r = simple(lambda p, pr, tr: B.srm_bayes(p, pr, tr, stay), bayes, stay_prob=stay)
        elif m in ("srm-bayes-k2", "srm-bayes-k3"):
            k = int(m[-1])
            r = simple(lambda p, pr, tr, k=k: B.srm_bayes(p, pr, tr, stay, every=k), bayes, stay_prob=stay, every=k)
        elif m == "threshold":
            rule = LabellingRule.from_dict(tuned.get("threshold_rule"))
            tau = tuned.get("tau", DEFAULT_TAU)
            r = simple(lambda p, pr, tr: B.threshold(p, pr, tr, tau, rule), rule, tau=tau, rule=rule.to_dict())
        elif m == "oracle-confident":
            r = simple(B.oracle_confident)
        elif m == "oracle-best":
            r = simple(B.oracle_best_actions)
        elif m == "oracle-any":
            r = simple(B.oracle_any_view)
            r["note"] = "INFLATED: a node counts as right when any of its 12 views is classified right; near-random guessing passes it"
        elif m in ("ours", "vsm", "faithful"):
            r = policy_method(m, models, homes, paths, arrays, stay, timed, cache, args)
        else:  # pragma: no cover - parse_methods guards
            raise UserError(f"unknown method {m}")
        r["name"] = DISPLAY[m]
        r["wall_s"] = time.perf_counter() - t0
        results[m] = r
        walks.update(1)
        if not args.quiet:
            walks.write(f"  [{i + 1}/{len(methods)}] {m:18s} acc {_fmt(r['avg']['acc'])}  re {_fmt(r['avg']['re'])}  "
                        f"runs/node {_fmt(r['avg']['runs_per_node'])}  ({r['wall_s']:.1f} s)", file=sys.stderr)
    walks.set_description("walks")
    walks.close()
    _time_methods(args, pending, results, len(positions))

    figures = write_figures(out, homes, results, models.labels)
    if results.get("ours", {}).get("frontier"):
        from scenepolicy.training.frontier_plot import frontier_figure

        figures["frontier"] = frontier_figure([(data_dir.name, {"methods": results})], out / "frontier.png").name
    report = {
        "command": "scenepolicy eval " + " ".join(sys.argv[2:]) if sys.argv[1:2] == ["eval"] else None,
        "data": str(data_dir),
        "homes": [{"name": h.name, "points": len(h.points), "paths": len(p), "nodes": sum(len(x) for x in p)} for h, p in zip(homes, paths)],
        "labels": list(models.labels),
        "paths_per_home": args.paths,
        "seed": args.seed,
        "backend": {"name": models.backend, "threads": args.threads, "timed_nodes": len(positions),
                    "bundle": str(models.bundle.root) if models.bundle else None,
                    "note": "mct = ms of compute per node on this backend (gate + policy + classifier + label update), "
                            "every method replayed in turn at each sampled node; image decoding (JPEG decode, resize, "
                            "normalise) reported apart as decode_ms_per_node"},
        "tuning": tuned,
        "action_set": "{-60, -30, 0, +30, +60} degrees + inherit: AVD-layout homes only have 30-degree view steps "
                      "(the paper's VSM used {-30, -15, 0, +15, +30})",
        "notes": models.notes + list(skipped.values()),
        "skipped": skipped,
        "methods": {m: {k: v for k, v in r.items() if not k.startswith("_")} for m, r in results.items()},
        "figures": figures,
        "timing_s": {"arrays_and_tuning": t_arrays, "total": time.perf_counter() - t_start},
    }
    report = _clean(report)
    (out / "results.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / "results.md").write_text(markdown(report))
    return report


def policy_method(m, models: Models, homes, paths, arrays, stay, timed, cache, args=None) -> dict:
    from scenepolicy.training import onnx_models as O
    from scenepolicy.training.walk import walk_path, walk_vsm

    entries = {"ours": models.ours, "vsm": models.vsm, "faithful": models.faithful}[m]
    if m == "ours" and entries and getattr(entries[0]["walk"], "policy_kind", None) == "gated":
        return gated_method(models, entries, homes, paths, arrays, timed, cache)
    seeds = []
    for e in entries:
        pol = e["walk"]
        rule = LabellingRule("bayes", stay) if m == "vsm" else pol.labelling
        arr = arrays
        if pol.policy_kind == "two_input" or pol.has_backbone:
            arr = _arrays(homes, models, cache, pol, args=args, desc=f"features for {e['name']}")
        cfg = getattr(getattr(getattr(pol, "model", None), "head", None), "cfg", None)
        if cfg is not None and pol.policy_kind == "shared_backbone" and not pol.has_backbone and cfg.feature_dim != arr[0].features.shape[1]:
            raise UserError(f"{e['name']}: the policy head takes {cfg.feature_dim}-d features but the classifier gives "
                            f"{arr[0].features.shape[1]}-d ones: pass the classifier (or bundle) this policy was trained with")
        res = []
        for h, home in enumerate(homes):
            fn = pol.policy_fn(home, models.classifier.input_spec)
            walker = walk_vsm if m == "vsm" else walk_path
            res.append([[as_result(x) for x in walker(home, p, arr[h], fn, rule, labels=models.labels)] for p in paths[h]])
        seeds.append({"policy": e["name"], "labelling": rule.to_dict(), **_figures_of(res, homes),
                      "mct": timed(res, e["timed"], rule), "_res": res})
    out = {
        "per_home": _mean_per_home(seeds),
        "avg": {k: mean_std([s["avg"][k] for s in seeds])["mean"] for k in seeds[0]["avg"]},
        "std": {k: mean_std([s["avg"][k] for s in seeds])["std"] for k in seeds[0]["avg"]},
        "pooled": seeds[0]["pooled"] if len(seeds) == 1 else None,
        "mct": {},  # the seeds' mean, once they are timed (_time_methods)
        "n_seeds": len(seeds),
        "seeds": [{k: v for k, v in s.items() if not k.startswith("_")} for s in seeds],
        "params": {"labelling": seeds[0]["labelling"]},
        "_res": seeds[0]["_res"],
    }
    if m == "vsm":
        out["note"] = ("classifier on the initial and on the selected view, fused by the Bayes filter (stay_prob from "
                       "tuning); actions {-60,-30,0,+30,+60} (AVD steps are 30 degrees); re > 1 by construction; "
                       "same backbone features as ours")
    return out


def gated_method(models: Models, entries, homes, paths, arrays, timed, cache) -> dict:
    """Ours as the gated look-around policy: every seed at its default price (pose sent), the
    same without pose, and the first seed's frontier over ``--prices``."""
    from scenepolicy.training import gated_eval as GE
    from scenepolicy.training.lookaround_env import PathSet

    first = entries[0]["walk"]
    truths = [B.truth_indices(h, models.labels) for h in homes]
    path_set = PathSet.build(GE.home_arrays(homes, arrays, first.gate, truths, cache), paths)
    seeds, no_pose = [], []
    for e in entries:
        pol = e["walk"]
        rule = LabellingRule("bayes", pol.stay_prob)
        res = GE.walk_results(pol, path_set, paths, pol.default_price, pose=True)
        seeds.append({"policy": e["name"], "labelling": rule.to_dict(), "price": list(pol.default_price), **_figures_of(res, homes),
                      "mct": timed(res, e["timed"], rule), "_res": res})
        res_np = GE.walk_results(pol, path_set, paths, pol.default_price, pose=False)
        no_pose.append(_figures_of(res_np, homes)["avg"])
    frontier = []
    for c in models.prices:
        per_seed = [_figures_of(GE.walk_results(e["walk"], path_set, paths, (c, e["walk"].default_price[1]), pose=True), homes)["avg"]
                    for e in entries]
        frontier.append({"run_price": c, **{k: mean_std([f[k] for f in per_seed])["mean"] for k in ("acc", "re", "runs_per_node") + LOOK_AROUND},
                         "acc_std": mean_std([f["acc"] for f in per_seed])["std"]})
    keys = seeds[0]["avg"]
    return {
        "per_home": _mean_per_home(seeds),
        "avg": {k: mean_std([s["avg"][k] for s in seeds])["mean"] for k in keys},
        "std": {k: mean_std([s["avg"][k] for s in seeds])["std"] for k in keys},
        "pooled": seeds[0]["pooled"] if len(seeds) == 1 else None,
        "mct": {},  # the seeds' mean, once they are timed (_time_methods)
        "n_seeds": len(seeds),
        "seeds": [{k: v for k, v in s.items() if not k.startswith("_")} for s in seeds],
        "params": {"labelling": seeds[0]["labelling"], "price": seeds[0]["price"], "policy": "gated look-around"},
        "no_pose": {k: mean_std([f[k] for f in no_pose])["mean"] for k in ("acc", "re", "runs_per_node")},
        "frontier": frontier,
        "note": "gate (small encoder) on every arrival frame, classifier only on the views the policy asks for "
                f"(up to 3 per node), Bayes fusion; price per run {seeds[0]['price'][0]:g}, per 30 degrees {seeds[0]['price'][1]:g}",
        "_res": seeds[0]["_res"],
    }


def _time_methods(args, pending: list[tuple[Any, dict]], results: dict[str, dict], n_positions: int) -> None:
    """Run the timed replay of every method (and seed) in turn, node by node, and fill in the mct
    figures: per seed, and a method's mean and std over its seeds."""
    from scenepolicy.training.timed_replay import time_interleaved

    bar = _bar(args, n_positions, f"timed replay ({len(pending)} runs, in turn)", "nodes")
    timings = time_interleaved([rp for rp, _ in pending], repeats=args.timing_repeats, progress=bar)
    bar.close()
    for (_, mct), t in zip(pending, timings):
        mct.update(t.to_dict(), repeats=args.timing_repeats)
    for m, r in results.items():
        if r.get("seeds"):
            ms = [s["mct"]["ms_per_node"] for s in r["seeds"]]
            r["mct"].update({**r["seeds"][0]["mct"], "ms_per_node": mean_std(ms)["mean"], "ms_per_node_std": mean_std(ms)["std"]})
        if not args.quiet:
            print(f"  {m:18s} mct {r['mct']['ms_per_node']:.2f} ms", file=sys.stderr)


def _mean_per_home(seeds: list[dict]) -> dict:
    homes = seeds[0]["per_home"].keys()
    return {h: {k: mean_std([s["per_home"][h][k] for s in seeds])["mean"] for k in seeds[0]["per_home"][h]} for h in homes}


def write_figures(out: Path, homes, results: dict, labels) -> dict:
    from scenepolicy.training import figures as F

    key = "ours" if "ours" in results else next(iter(results))
    res = results[key]["_res"]
    # the home with the most room changes among its first paths; paths with a room change first
    h = 0
    home = homes[h]

    def interest(path):
        changes = sum(1 for a, b in zip(path, path[1:]) if home.points[a.point].label != home.points[b.point].label)
        return (changes > 0, any(r.inherited for r in path), len(path))

    ranked = sorted(range(len(res[h])), key=lambda i: interest(res[h][i]), reverse=True)
    chosen = [res[h][i] for i in ranked[:4]]
    f6 = F.path_instances(home, chosen, labels, out / "fig6_paths.png", title=f"{home.name}: {DISPLAY[key]} on 4 test paths")
    f7 = F.path_strip(home, chosen[0], labels, out / "fig7_path.png", title=f"{home.name}: {DISPLAY[key]}, one path")
    return {"fig6": str(f6.name), "fig7": str(f7.name), "method": key, "home": home.name}


# --------------------------------------------------------------------------------------------
# results.md
# --------------------------------------------------------------------------------------------


def _fmt(x, nd: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and math.isinf(x):
        return "inf"
    return f"{x:.{nd}f}"


def _pm(r: dict, key: str, nd: int = 3) -> str:
    v = r["avg"].get(key)
    s = (r.get("std") or {}).get(key)
    if r.get("n_seeds", 1) > 1 and s is not None:
        return f"{_fmt(v, nd)} ± {_fmt(s, nd)}"
    return _fmt(v, nd)


def _table(report: dict, keys: Sequence[str]) -> list[str]:
    ms = report["methods"]
    homes = [h["name"] for h in report["homes"]]
    head = ["method"] + homes + ["avg acc", "avg re", "runs/node", "inherit rate", "inherit prec.", "rot./node", "views/node",
                                 "turn deg/node", "mct ms", "decode ms"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for k in keys:
        if k not in ms:
            continue
        r = ms[k]
        mct = r["mct"]
        mct_s = _fmt(mct["ms_per_node"], 2)
        if r.get("n_seeds", 1) > 1 and mct.get("ms_per_node_std") is not None:
            mct_s += f" ± {_fmt(mct['ms_per_node_std'], 2)}"
        row = [r["name"] + (f" ({r['n_seeds']} seeds)" if r.get("n_seeds", 1) > 1 else "")]
        row += [_fmt(r["per_home"][h]["acc"]) for h in homes]
        row += [_pm(r, "acc"), _pm(r, "re", 2), _pm(r, "runs_per_node", 2), _pm(r, "inherit_rate", 2),
                _pm(r, "inherit_precision", 2), _pm(r, "rotations_per_node", 2), _pm(r, "views_per_node", 2),
                _pm(r, "turn_deg_per_node", 1), mct_s, _fmt(mct["decode_ms_per_node"], 2)]
        lines.append("| " + " | ".join(row) + " |")
    return lines


def markdown(report: dict) -> str:
    b = report["backend"]
    t = report.get("tuning") or {}
    lines = ["# Evaluation results", ""]
    lines.append(f"Data: `{report['data']}` ({len(report['homes'])} homes, {report['paths_per_home']} seeded paths each, seed {report['seed']}; "
                 f"{sum(h['nodes'] for h in report['homes'])} nodes). Labels: {', '.join(report['labels'])}.")
    lines.append("")
    lines.append(f"mct: {b['name']}, {b['threads']} intra-op thread(s), {b['timed_nodes']} node positions replayed per method "
                 "(the same positions for every method); image decoding is excluded from mct and given as 'decode ms'.")
    if t:
        if t.get("source"):
            lines.append(f"Tuning on {t['source']} ({', '.join(t.get('homes', []))}): SRM-Bayes stay probability {t['stay_prob']} "
                         f"(grid {[g['stay_prob'] for g in t.get('stay_grid', [])]}, best mean accuracy); threshold tau {t['tau']} "
                         f"with rule {t['threshold_rule'].get('kind')} (best accuracy at <= {t.get('threshold_budget_runs_per_node')} runs/node).")
        else:
            lines.append(t.get("note", ""))
    lines.append(f"Actions: {report['action_set']}.")
    lines.append("")
    lines.append("re = classifier runs / correctly labelled nodes (lower is better). acc per home, then averaged over homes.")
    lines.append("")
    lines.append("## Table II: methods")
    lines.append("")
    lines += _table(report, TABLE2)
    lines.append("")
    lines.append("## Table III: ablations")
    lines.append("")
    lines += _table(report, TABLE3)
    lines.append("")
    ours = report["methods"].get("ours") or {}
    if ours.get("frontier"):
        from scenepolicy.training.frontier_plot import frontier_table

        lines += ["## Ours across prices (one model, mean over seeds)", "",
                  "| run price | acc | runs/node | re | rot./node | views/node | turn deg/node |", "|---|---|---|---|---|---|---|"]
        lines += [f"| {f['run_price']:g} | {_fmt(f['acc'])} ± {_fmt(f.get('acc_std'))} | {_fmt(f['runs_per_node'], 3)} | {_fmt(f['re'], 3)} "
                  f"| {_fmt(f.get('rotations_per_node'), 3)} | {_fmt(f.get('views_per_node'), 3)} | {_fmt(f.get('turn_deg_per_node'), 1)} |"
                  for f in ours["frontier"]]
        np_ = ours.get("no_pose") or {}
        lines += ["", f"Without pose (robots without odometry), default price: acc {_fmt(np_.get('acc'))}, "
                      f"runs/node {_fmt(np_.get('runs_per_node'), 3)}, re {_fmt(np_.get('re'), 3)}.", "",
                  "Each baseline against Ours at the baseline's runs per node (frontier interpolated):", ""]
        lines += frontier_table(report) + [""]
    notes = [f"- {r['name']}: {r['note']}" for r in report["methods"].values() if r.get("note")]
    notes += [f"- {n}" for n in report.get("notes", [])]
    if notes:
        lines += ["## Notes", ""] + notes + [""]
    figs = report.get("figures") or {}
    if figs:
        lines += [f"Figures: `{figs['fig6']}` (path instances: red error, blue correct by the classifier, green correct by inheritance) "
                  f"and `{figs['fig7']}` (one path), {figs['method']} on {figs['home']}.", ""]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    report = evaluate(args)
    if args.json:
        print(json.dumps(report, indent=2))
    elif report["methods"]:
        print(f"wrote {Path(args.out) / 'results.json'} and results.md")
    return 0
