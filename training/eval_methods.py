"""The method runners of the evaluation: every method walks the same seeded paths of every home,
from the same per-view arrays, and its sampled nodes are queued for one interleaved timed replay
(``training.timed_replay``) once every walk is done. Parameters are tuned on training or validation
homes only (``tune``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from scenepolicy.actions import ROTATE_0
from scenepolicy.data.metrics import LOOK_AROUND, NodeResult, as_result, average, count, mean_std, pooled
from scenepolicy.errors import UserError
from scenepolicy.labelling import LabellingRule
from scenepolicy.training import baselines as B
from scenepolicy.training.eval_models import Models

DEFAULT_STAY, DEFAULT_TAU = 0.9, 0.5
TUNED_METHODS = ("srm-bayes", "srm-bayes-k2", "srm-bayes-k3", "threshold", "vsm")


def progress_for(args, total: int, desc: str, unit: str, **kw):
    from scenepolicy.progress import progress_bar

    return progress_bar(total=total, desc=desc, unit=unit, enabled=not args.quiet, **kw)


def load_homes_arg(path: str, what: str):
    """The homes under the folder an argument (``what``) names; a missing folder is the user's to fix."""
    from scenepolicy.data.avd import load_homes

    p = Path(path)
    if not p.exists():
        raise UserError(f"{p}: {what} folder not found (make data writes data/homes/{{train,val,test}})")
    return load_homes(p)


def seeded_paths(home, n: int, seed: int, args) -> list:
    """``n`` paths of ``home``, seeded by the home's name so that every method walks the same ones."""
    from scenepolicy.data.paths import generate_paths, home_seed

    return generate_paths(home, n, home_seed(seed, home.name), args.min_nodes, args.max_nodes)


def home_arrays(homes, models: Models, cache: Path, policy=None, args=None, desc: str = "features"):
    """Per-view arrays of ``homes``, with a progress bar over their views (``args.quiet``: none)."""
    from scenepolicy.training import onnx_models as O

    total = sum(len(h.all_views()) for h in homes)
    with progress_for(args or argparse.Namespace(quiet=True), total, desc, "views", mininterval=1.0) as progress:
        return [O.home_arrays_for(h, models.bulk, policy, cache, progress=progress) for h in homes]


def figures_of(results: list[list[list[NodeResult]]], homes) -> dict:
    per_home = {h.name: count(r).figures() for h, r in zip(homes, results)}
    return {"per_home": per_home, "avg": average(per_home), "pooled": pooled_figures(results)}


def pooled_figures(results) -> dict:
    return pooled(count(r) for r in results)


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
    homes = load_homes_arg(src, "--tune-on")
    tune_set = []
    for h, a in zip(homes, home_arrays(homes, models, cache, args=args, desc=f"features of the tuning homes ({Path(src).name})")):
        tune_set.append((seeded_paths(h, args.tune_paths, args.seed + 7919, args), a.probs, B.truth_indices(h, models.labels)))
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


class MethodRuns:
    """The methods of one evaluation on the same homes, paths and arrays. ``run(method)`` walks one
    and returns its figures; the node positions it replays for mct are the same for every method
    (a seeded sample), and ``time_all`` replays them for every method in turn."""

    def __init__(self, args: argparse.Namespace, models: Models, homes, paths, arrays, truths, tuned: dict, cache: Path):
        self.args, self.models, self.homes, self.paths, self.arrays, self.truths = args, models, homes, paths, arrays, truths
        self.tuned, self.cache = tuned, cache
        self.stay = tuned.get("stay_prob", DEFAULT_STAY)
        rng = np.random.default_rng(args.seed)
        all_pos = [(h, i, t) for h in range(len(homes)) for i, p in enumerate(paths[h]) for t in range(len(p))]
        pick = rng.choice(len(all_pos), size=min(args.timed_nodes, len(all_pos)), replace=False)
        self.positions = [all_pos[j] for j in sorted(pick)]
        self.pending: list[tuple[Any, dict]] = []  # (replay, the mct dict it fills): timed together once the walks are done

    def _sample(self, res) -> list[tuple[Any, NodeResult]]:
        return [(self.homes[h], res[h][i][t]) for h, i, t in self.positions]

    def timed(self, res, policy=None, rule=B.OVERWRITE) -> dict:
        """The mct figures of ``res``, filled in by ``time_all``."""
        from scenepolicy.training.timed_replay import NodeReplay

        mct: dict = {}
        self.pending.append((NodeReplay(self._sample(res), self.models.classifier, policy, rule), mct))
        return mct

    def simple(self, fn, replay_rule=B.OVERWRITE, **params) -> dict:
        """A baseline or oracle: ``fn(paths, probs, truth)`` on every home."""
        res = [fn(self.paths[h], self.arrays[h].probs, self.truths[h]) for h in range(len(self.homes))]
        return {**figures_of(res, self.homes), "mct": self.timed(res, None, replay_rule), "params": params, "_res": res}

    def run(self, m: str) -> dict:
        args, stay, tuned = self.args, self.stay, self.tuned
        bayes = LabellingRule("bayes", stay)
        if m == "srm":
            return self.simple(B.srm)
        if m == "none":
            r = self.simple(lambda p, pr, tr: B.fixed_action(p, pr, tr, ROTATE_0), action="rotate_0")
            r["note"] = "always rotate_0 and classify: identical to SRM by construction"
            return r
        if m == "random":
            r = self.simple(lambda p, pr, tr: B.random_action(p, pr, tr, args.seed), seed=args.seed, rule="overwrite")
            r["note"] = "uniform over the six actions (inherit masked at a path's first node)"
            return r
        if m == "srm-bayes":
            return self.simple(lambda p, pr, tr: B.srm_bayes(p, pr, tr, stay), bayes, stay_prob=stay)
        if m in ("srm-bayes-k2", "srm-bayes-k3"):
            k = int(m[-1])
            return self.simple(lambda p, pr, tr, k=k: B.srm_bayes(p, pr, tr, stay, every=k), bayes, stay_prob=stay, every=k)
        if m == "threshold":
            rule = LabellingRule.from_dict(tuned.get("threshold_rule"))
            tau = tuned.get("tau", DEFAULT_TAU)
            return self.simple(lambda p, pr, tr: B.threshold(p, pr, tr, tau, rule), rule, tau=tau, rule=rule.to_dict())
        if m == "oracle-confident":
            return self.simple(B.oracle_confident)
        if m == "oracle-best":
            return self.simple(B.oracle_best_actions)
        if m == "oracle-any":
            r = self.simple(B.oracle_any_view)
            r["note"] = "INFLATED: a node counts as right when any of its 12 views is classified right; near-random guessing passes it"
            return r
        if m in ("ours", "vsm", "faithful"):
            return policy_method(m, self.models, self.homes, self.paths, self.arrays, stay, self.timed, self.cache, args)
        raise UserError(f"unknown method {m}")  # pragma: no cover - parse_methods guards

    def time_all(self, results: dict[str, dict]) -> None:
        time_methods(self.args, self.pending, results, len(self.positions))


def policy_method(m, models: Models, homes, paths, arrays, stay, timed, cache, args=None) -> dict:
    from scenepolicy.training.paper.walk import walk_path, walk_vsm

    entries = {"ours": models.ours, "vsm": models.vsm, "faithful": models.faithful}[m]
    if m == "ours" and entries and getattr(entries[0]["walk"], "policy_kind", None) == "gated":
        return gated_method(models, entries, homes, paths, arrays, timed, cache)
    seeds = []
    for e in entries:
        pol = e["walk"]
        rule = LabellingRule("bayes", stay) if m == "vsm" else pol.labelling
        arr = arrays
        if pol.policy_kind == "two_input" or pol.has_backbone:
            arr = home_arrays(homes, models, cache, pol, args=args, desc=f"features for {e['name']}")
        cfg = getattr(getattr(getattr(pol, "model", None), "head", None), "cfg", None)
        if cfg is not None and pol.policy_kind == "shared_backbone" and not pol.has_backbone and cfg.feature_dim != arr[0].features.shape[1]:
            raise UserError(f"{e['name']}: the policy head takes {cfg.feature_dim}-d features but the classifier gives "
                            f"{arr[0].features.shape[1]}-d ones: pass the classifier (or bundle) this policy was trained with")
        res = []
        for h, home in enumerate(homes):
            fn = pol.policy_fn(home, models.classifier.input_spec)
            walker = walk_vsm if m == "vsm" else walk_path
            res.append([[as_result(x) for x in walker(home, p, arr[h], fn, rule, labels=models.labels)] for p in paths[h]])
        seeds.append({"policy": e["name"], "labelling": rule.to_dict(), **figures_of(res, homes),
                      "mct": timed(res, e["timed"], rule), "_res": res})
    out = {
        "per_home": mean_per_home(seeds),
        "avg": {k: mean_std([s["avg"][k] for s in seeds])["mean"] for k in seeds[0]["avg"]},
        "std": {k: mean_std([s["avg"][k] for s in seeds])["std"] for k in seeds[0]["avg"]},
        "pooled": seeds[0]["pooled"] if len(seeds) == 1 else None,
        "mct": {},  # the seeds' mean, once they are timed (time_methods)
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
    from scenepolicy.training.gated import gated_eval as GE
    from scenepolicy.training.gated.lookaround_env import PathSet

    first = entries[0]["walk"]
    truths = [B.truth_indices(h, models.labels) for h in homes]
    path_set = PathSet.build(GE.home_arrays(homes, arrays, first.gate, truths, cache), paths)
    seeds, no_pose = [], []
    for e in entries:
        pol = e["walk"]
        rule = LabellingRule("bayes", pol.stay_prob)
        res = GE.walk_results(pol, path_set, paths, pol.default_price, pose=True)
        seeds.append({"policy": e["name"], "labelling": rule.to_dict(), "price": list(pol.default_price), **figures_of(res, homes),
                      "mct": timed(res, e["timed"], rule), "_res": res})
        res_np = GE.walk_results(pol, path_set, paths, pol.default_price, pose=False)
        no_pose.append(figures_of(res_np, homes)["avg"])
    frontier = []
    for c in models.prices:
        per_seed = [figures_of(GE.walk_results(e["walk"], path_set, paths, (c, e["walk"].default_price[1]), pose=True), homes)["avg"]
                    for e in entries]
        frontier.append({"run_price": c, **{k: mean_std([f[k] for f in per_seed])["mean"] for k in ("acc", "re", "runs_per_node") + LOOK_AROUND},
                         "acc_std": mean_std([f["acc"] for f in per_seed])["std"]})
    keys = seeds[0]["avg"]
    return {
        "per_home": mean_per_home(seeds),
        "avg": {k: mean_std([s["avg"][k] for s in seeds])["mean"] for k in keys},
        "std": {k: mean_std([s["avg"][k] for s in seeds])["std"] for k in keys},
        "pooled": seeds[0]["pooled"] if len(seeds) == 1 else None,
        "mct": {},  # the seeds' mean, once they are timed (time_methods)
        "n_seeds": len(seeds),
        "seeds": [{k: v for k, v in s.items() if not k.startswith("_")} for s in seeds],
        "params": {"labelling": seeds[0]["labelling"], "price": seeds[0]["price"], "policy": "gated look-around"},
        "no_pose": {k: mean_std([f[k] for f in no_pose])["mean"] for k in ("acc", "re", "runs_per_node")},
        "frontier": frontier,
        "note": "gate (small encoder) on every arrival frame, classifier only on the views the policy asks for "
                f"(up to 3 per node), Bayes fusion; price per run {seeds[0]['price'][0]:g}, per 30 degrees {seeds[0]['price'][1]:g}",
        "_res": seeds[0]["_res"],
    }


def time_methods(args, pending: list[tuple[Any, dict]], results: dict[str, dict], n_positions: int) -> None:
    """Run the timed replay of every method (and seed) in turn, node by node, and fill in the mct
    figures: per seed, and a method's mean and std over its seeds."""
    from scenepolicy.training.timed_replay import time_interleaved

    progress = progress_for(args, n_positions, f"timed replay ({len(pending)} runs, in turn)", "nodes")
    timings = time_interleaved([rp for rp, _ in pending], repeats=args.timing_repeats, progress=progress)
    progress.close()
    for (_, mct), t in zip(pending, timings):
        mct.update(t.to_dict(), repeats=args.timing_repeats)
    for m, r in results.items():
        if r.get("seeds"):
            ms = [s["mct"]["ms_per_node"] for s in r["seeds"]]
            r["mct"].update({**r["seeds"][0]["mct"], "ms_per_node": mean_std(ms)["mean"], "ms_per_node_std": mean_std(ms)["std"]})
        if not args.quiet:
            print(f"  {m:18s} mct {r['mct']['ms_per_node']:.2f} ms", file=sys.stderr)


def mean_per_home(seeds: list[dict]) -> dict:
    homes = seeds[0]["per_home"].keys()
    return {h: {k: mean_std([s["per_home"][h][k] for s in seeds])["mean"] for k in seeds[0]["per_home"][h]} for h in homes}
