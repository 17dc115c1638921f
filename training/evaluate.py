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
import sys
import time
from pathlib import Path
from typing import Sequence

from scenepolicy.data.places import places_root
from scenepolicy.errors import UserError
from scenepolicy.training import baselines as B
from scenepolicy.training.eval_methods import (DEFAULT_STAY, DEFAULT_TAU, TUNED_METHODS, MethodRuns, home_arrays,
                                               load_homes_arg, progress_for, seeded_paths, tune)
from scenepolicy.training.eval_models import DEFAULT_BUNDLE, Models, split_list
from scenepolicy.training.eval_report import DISPLAY, clean, fmt, markdown, write_figures

METHODS = ("srm", "srm-bayes", "srm-bayes-k2", "srm-bayes-k3", "threshold", "vsm", "none", "random", "faithful", "ours", "oracle")
ORACLES = ("oracle-confident", "oracle-best", "oracle-any")
ALIASES = {"oracle": ("oracle-confident", "oracle-best")}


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


def _log(args, msg: str) -> None:
    if not args.quiet:
        print(msg, file=sys.stderr, flush=True)


def _say(args, kind: str, msg: str) -> None:
    """A warning or note for the user: on stdout (where the 'wrote ...' line goes), on stderr
    with --json so that stdout stays one JSON document."""
    print(f"{kind}: {msg}", file=sys.stderr if getattr(args, "json", False) else sys.stdout, flush=True)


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
    tuned_methods = [m for m in methods if m in TUNED_METHODS]
    if not tuned or tuned.get("source") or not tuned_methods:
        return None
    return (f"{', '.join(tuned_methods)} untuned: no --tune-on homes and no val/ folder beside --data, so they use the "
            f"defaults stay_prob={DEFAULT_STAY}, tau={DEFAULT_TAU}; pass --tune-on DIR (training or validation homes) for "
            "tuned baselines")


def evaluate(args: argparse.Namespace) -> dict:
    t_start = time.perf_counter()
    default = ",".join(m for m in METHODS if m != "faithful" or getattr(args, "faithful", None))
    methods = parse_methods(args.methods or default)
    skipped: dict[str, str] = {}
    if "vsm" in methods and not split_list(args.vsm):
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
    homes = load_homes_arg(args.data, "--data")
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
    arrays = home_arrays(homes, models, cache, args=args, desc=f"features of {len(homes)} home(s)")
    truths = [B.truth_indices(h, models.labels) for h in homes]
    paths = [seeded_paths(h, args.paths, args.seed, args) for h in homes]
    tuned = tune(args, models, data_dir, cache) if any(m in methods for m in TUNED_METHODS) else {}
    w = untuned_warning(tuned, methods)
    if w:
        models.notes.append(w)
        _say(args, "warning", w)
    t_arrays = time.perf_counter() - t_start
    if models.bundle is None:  # torch: arrays were computed with --bulk-threads, the timed replay uses --threads
        import torch

        torch.set_num_threads(args.threads)

    runs = MethodRuns(args, models, homes, paths, arrays, truths, tuned, cache)
    results: dict[str, dict] = {}
    walks = progress_for(args, len(methods), "walks", "methods", step_pct=200)  # lines: start, end; the method lines between
    for i, m in enumerate(methods):
        t0 = time.perf_counter()
        walks.set_description(f"walks ({m})")
        r = runs.run(m)
        r["name"] = DISPLAY[m]
        r["wall_s"] = time.perf_counter() - t0
        results[m] = r
        walks.update(1)
        if not args.quiet:
            walks.write(f"  [{i + 1}/{len(methods)}] {m:18s} acc {fmt(r['avg']['acc'])}  re {fmt(r['avg']['re'])}  "
                        f"runs/node {fmt(r['avg']['runs_per_node'])}  ({r['wall_s']:.1f} s)", file=sys.stderr)
    walks.set_description("walks")
    walks.close()
    runs.time_all(results)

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
        "backend": {"name": models.backend, "threads": args.threads, "timed_nodes": len(runs.positions),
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
    report = clean(report)
    (out / "results.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / "results.md").write_text(markdown(report))
    return report


def run(args: argparse.Namespace) -> int:
    report = evaluate(args)
    if args.json:
        print(json.dumps(report, indent=2))
    elif report["methods"]:
        print(f"wrote {Path(args.out) / 'results.json'} and results.md")
    return 0
