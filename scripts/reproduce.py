"""The headline comparison of RESULTS.md regenerated from a clone, with no `make models`, and printed
beside the committed figures (`make reproduce`).

It renders the pipeline's test homes at one panel density (`sim.cached_homes.test_homes`: seed 20263,
scenes 8-12, places5/val photos) and its validation homes (`VALIDATION_HOMES`) once into `runs/cache/homes`,
then runs `scenepolicy eval` on the shipped bundle (`models/default`) with the methods of Table II
that need nothing a clone lacks: SRM, SRM-Bayes and its every-2nd-node variant (tuned on the
validation homes), the threshold baseline, Ours (the bundle's own policy, one training seed) with
its price frontier, and the best-actions oracle. The per-view arrays go to `runs/cache/arrays` and are
reused by later runs. The printed table gives, per row, the reproduced value, the committed one
(`docs/results/density_XX/results.json`, the evaluation RESULTS.md quotes) and their difference;
Ours is set beside the committed run of the same seed and beside the five seeds' range.

    python scripts/reproduce.py [--density 1.0] [--homes 5] [--val-homes 2] [--paths 300] [--out runs/reproduce]

Writes OUT/eval/ (the eval's results.json and results.md) and OUT/reproduce.json, OUT/reproduce.md
(the side-by-side table).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))  # noqa: E402 - run as a script from any folder

from scenepolicy.data.metrics import LOOK_AROUND  # noqa: E402
from scenepolicy.errors import UserError  # noqa: E402

METHODS = ("srm", "srm-bayes", "srm-bayes-k2", "threshold", "ours", "oracle-best")
LEFT_OUT = ("VSM, SRM-Bayes every 3rd node and the paper-faithful policy need policy checkpoints of `make models` "
            "(runs/policy/{vsm,faithful}) that are not shipped; the 12-view oracles are left out for time")
FIGURES = (("acc", "acc", 3), ("re", "re", 2), ("runs_per_node", "runs/node", 2), ("rotations_per_node", "rot./node", 2),
           ("views_per_node", "views/node", 2), ("turn_deg_per_node", "turn deg/node", 1))


def committed_results(density: float) -> Path:
    return REPO / "docs" / "results" / f"density_{str(density).replace('.', '')}" / "results.json"


def bundle_seed(bundle: Path) -> int | None:
    """The training seed of the bundle's policy, as its provenance records it."""
    try:
        prov = json.loads((bundle / "provenance.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None
    seed = ((prov.get("training") or {}).get("policy") or {}).get("seed")
    return int(seed) if seed is not None else None


def seed_row(ours: dict, seed: int | None) -> dict | None:
    """The committed run of the policy trained with ``seed`` (its checkpoint path names it: seed_N/)."""
    for s in ours.get("seeds") or []:
        if seed is not None and f"seed_{seed}/" in str(s.get("policy")):
            return s
    return None


def _diff(a, b):
    return None if a is None or b is None else a - b


def rows(rep: dict, ref: dict, seed: int | None) -> list[dict]:
    """One row per (method, figure): reproduced, committed, difference (and Ours' seed range)."""
    out = []
    for m in METHODS:
        mine, theirs = rep["methods"].get(m), ref["methods"].get(m)
        if mine is None:
            continue
        same_seed = seed_row(theirs, seed) if (theirs and m == "ours") else None
        for key, label, nd in FIGURES + (("mct", "mct ms", 2),):
            value = mine["mct"]["ms_per_node"] if key == "mct" else mine["avg"].get(key)
            row = {"method": m, "name": mine["name"], "figure": label, "key": key, "digits": nd, "reproduced": value}
            if theirs is not None:
                src = same_seed or theirs
                row["committed"] = src["mct"]["ms_per_node"] if key == "mct" else src["avg"].get(key)
                if m == "ours" and key not in ("mct",) + LOOK_AROUND:  # the committed look-around counts missed Ours' turns
                    seeds = [s["avg"][key] for s in theirs.get("seeds") or [] if s["avg"].get(key) is not None]
                    row["seeds_mean"] = theirs["avg"].get(key)
                    row["seeds_range"] = [min(seeds), max(seeds)] if seeds else None
                    row["within_seed_range"] = (None if not seeds or value is None
                                                else min(seeds) - 1e-9 <= value <= max(seeds) + 1e-9)
            row["difference"] = _diff(value, row.get("committed"))
            out.append(row)
    return out


def mct_ratio(methods: dict) -> float | None:
    try:
        return methods["ours"]["mct"]["ms_per_node"] / methods["srm"]["mct"]["ms_per_node"]
    except (KeyError, TypeError, ZeroDivisionError):
        return None


def frontier_rows(rep: dict, ref: dict) -> list[dict]:
    theirs = {f["run_price"]: f for f in (ref["methods"].get("ours") or {}).get("frontier") or []}
    out = []
    for f in rep["methods"]["ours"].get("frontier") or []:
        t = theirs.get(f["run_price"], {})
        out.append({"run_price": f["run_price"], "reproduced": {k: f.get(k) for k in ("acc", "runs_per_node", "re", "rotations_per_node",
                                                                                     "views_per_node", "turn_deg_per_node")},
                    "committed": {k: t.get(k) for k in ("acc", "runs_per_node", "acc_std")} if t else None})
    return out


def _f(x, nd=3, sign=False) -> str:
    if x is None:
        return "-"
    return f"{x:+.{nd}f}" if sign else f"{x:.{nd}f}"


def markdown(summary: dict) -> str:
    s = summary
    lines = [f"# make reproduce: Table II at panel density {s['density']}", "",
             f"Homes: {s['homes']} test home(s) `{s['data']}` ({s['nodes']} nodes, {s['paths_per_home']} paths each), "
             f"tuned on `{s['tune_on']}`; bundle `{s['bundle']}` {s['bundle_version']} (policy seed {s['seed']}). "
             f"Committed figures: `{s['committed']}`" + (" (the same homes and paths)" if s["same_nodes"] else
                                                         f" ({s['committed_nodes']} nodes: other homes or paths, so "
                                                         "differences are not only noise)") + ".",
             "", f"Ours: the committed figure is that of seed {s['seed']} (the bundle's), beside it the five seeds' "
                 "mean and range (RESULTS.md's seed spread); 'in range' says whether the reproduced value lies in it.",
             "The committed evaluation counted a node's turns from its one action, which the look-around walk does not "
             "record: its rot./node for Ours is 0.00, and views/node and turn deg/node did not exist then.", "",
             "| method | figure | reproduced | committed | difference | 5 seeds mean | 5 seeds range | in range |",
             "|---|---|---|---|---|---|---|---|"]
    for r in s["rows"]:
        nd = r["digits"]
        rng = r.get("seeds_range")
        lines.append(f"| {r['name']} | {r['figure']} | {_f(r['reproduced'], nd)} | {_f(r.get('committed'), nd)} | "
                     f"{_f(r['difference'], nd, sign=True)} | {_f(r.get('seeds_mean'), nd)} | "
                     f"{'-' if not rng else _f(rng[0], nd) + ' - ' + _f(rng[1], nd)} | "
                     f"{ {True: 'yes', False: 'no'}.get(r.get('within_seed_range'), '-')} |")
    lines += ["", f"mct Ours / SRM (this run): {_f(s['mct_ratio'], 2)}; committed (5 seeds' mean / SRM): "
                  f"{_f(s['committed_mct_ratio'], 2)}; machine load average at the start {s['load_start']}, at the end {s['load_end']}.",
              "", "## Ours across prices (reproduced: the bundle's seed; committed: mean of 5 seeds)", "",
              "| run price | acc | committed acc (± seed std) | runs/node | committed runs/node | rot./node | views/node | turn deg/node |",
              "|---|---|---|---|---|---|---|---|"]
    for f in s["frontier"]:
        m, c = f["reproduced"], f["committed"] or {}
        lines.append(f"| {f['run_price']:g} | {_f(m['acc'])} | {_f(c.get('acc'))} ± {_f(c.get('acc_std'))} | {_f(m['runs_per_node'])} | "
                     f"{_f(c.get('runs_per_node'))} | {_f(m['rotations_per_node'])} | {_f(m['views_per_node'])} | "
                     f"{_f(m['turn_deg_per_node'], 1)} |")
    lines += ["", f"Left out: {LEFT_OUT}.", "", f"Wall time: {s['wall_s']:.0f} s (homes {s['homes_s']:.0f} s, eval {s['eval_s']:.0f} s).", ""]
    return "\n".join(lines)


def _load() -> str:
    try:
        return " ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        return "-"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--density", type=float, default=1.0, choices=(0.3, 0.6, 1.0), help="photo-panel density (default 1.0)")
    p.add_argument("--homes", type=int, default=5, help="test homes, from the first (default 5, as RESULTS.md)")
    p.add_argument("--paths", type=int, default=300, help="paths per home (default 300, as RESULTS.md)")
    p.add_argument("--val-homes", type=int, default=2, help="validation homes to tune on, from the first (default 2, as RESULTS.md)")
    p.add_argument("--tune-paths", type=int, default=200, help="paths per validation home for tuning (default 200)")
    p.add_argument("--timed-nodes", type=int, default=400, help="node positions replayed for mct (default 400)")
    p.add_argument("--bundle", default=str(REPO / "models" / "default"))
    p.add_argument("--out", default=str(REPO / "runs" / "reproduce"))
    args = p.parse_args(argv)
    try:
        return reproduce(args)
    except UserError as e:
        print(f"reproduce: {e}", file=sys.stderr)
        return 2


def reproduce(args) -> int:
    from scenepolicy.cli import main as scenepolicy
    from scenepolicy.sim.cached_homes import ARRAY_CACHE, VALIDATION_HOMES, cached_homes, test_homes

    t0, load_start = time.perf_counter(), _load()
    out = Path(args.out)
    ref_path = committed_results(args.density)
    ref = json.loads(ref_path.read_text())
    test = cached_homes(test_homes(args.density, args.homes))
    val = cached_homes(replace(VALIDATION_HOMES, homes=args.val_homes))
    t_homes = time.perf_counter() - t0
    print(f"reproduce: homes ready in {t_homes:.0f} s ({test}, {val}); load average {_load()}", file=sys.stderr, flush=True)
    rc = scenepolicy(["eval", "--data", str(test), "--tune-on", str(val), "--bundle", args.bundle, "--cache", str(ARRAY_CACHE),
                      "--methods", ",".join(METHODS), "--paths", str(args.paths), "--tune-paths", str(args.tune_paths),
                      "--timed-nodes", str(args.timed_nodes), "--out", str(out / "eval")])
    if rc != 0:
        return rc
    rep = json.loads((out / "eval" / "results.json").read_text())
    seed = bundle_seed(Path(args.bundle))
    nodes = sum(h["nodes"] for h in rep["homes"])
    committed_nodes = sum(h["nodes"] for h in ref["homes"])
    ref_ours = ref["methods"].get("ours") or {}
    summary = {
        "density": args.density, "data": str(test), "tune_on": str(val), "homes": len(rep["homes"]),
        "paths_per_home": args.paths, "nodes": nodes, "bundle": args.bundle,
        "bundle_version": json.loads((Path(args.bundle) / "manifest.json").read_text())["version"], "seed": seed,
        "committed": str(ref_path.relative_to(REPO)), "committed_nodes": committed_nodes,
        "same_nodes": [(h["name"], h["nodes"]) for h in rep["homes"]] == [(h["name"], h["nodes"]) for h in ref["homes"]],
        "rows": rows(rep, ref, seed), "frontier": frontier_rows(rep, ref),
        "mct_ratio": mct_ratio(rep["methods"]), "committed_mct_ratio": mct_ratio(ref["methods"]),
        "committed_seed_mct_ratio": (None if not seed_row(ref_ours, seed) else
                                     seed_row(ref_ours, seed)["mct"]["ms_per_node"] / ref["methods"]["srm"]["mct"]["ms_per_node"]),
        "left_out": LEFT_OUT, "load_start": load_start, "load_end": _load(),
        "homes_s": t_homes, "eval_s": time.perf_counter() - t0 - t_homes, "wall_s": time.perf_counter() - t0,
    }
    (out / "reproduce.json").write_text(json.dumps(summary, indent=2) + "\n")
    text = markdown(summary)
    (out / "reproduce.md").write_text(text)
    print(text)
    print(f"wrote {out / 'reproduce.md'} and reproduce.json", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
