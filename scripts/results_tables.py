"""The tables of docs/results/table_ii.md (RESULTS.md quotes its density-1.0 rows and its goals) from
`scenepolicy eval` runs, one per photo-panel density: per density, every method's accuracy, re,
runs per node and mct, then the gated policy's goals (accuracy against SRM-Bayes on every node, mct
against SRM's in the same run, the frontier against every baseline) and its no-pose row.

Usage: python scripts/results_tables.py docs/results/density_03 docs/results/density_06 docs/results/density_10"""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scenepolicy.training.frontier_plot import BASELINES, frontier_check  # noqa: E402

MAX_RUNS = 0.5  # the goal's budget: classifier runs per node
ORDER = ("srm", "srm-bayes", "srm-bayes-k2", "srm-bayes-k3", "threshold", "vsm", "faithful", "random", "ours",
         "oracle-confident", "oracle-best")


def pm(m: dict, key: str, nd: int = 3) -> str:
    v, s = m["avg"][key], (m.get("std") or {}).get(key)
    return f"{v:.{nd}f} ± {s:.{nd}f}" if m.get("n_seeds", 1) > 1 and s is not None else f"{v:.{nd}f}"


def main(dirs: list[str]) -> int:
    reps = [(Path(d).name, json.loads((Path(d) / "results.json").read_text())) for d in dirs]
    for name, rep in reps:
        ms = rep["methods"]
        nodes = sum(h["nodes"] for h in rep["homes"])
        print(f"\n### {name}: `{rep['data']}` ({len(rep['homes'])} homes, {nodes} nodes)\n")
        print("| method | acc | re | runs/node | mct ms |\n|---|---|---|---|---|")
        for k in (k for k in ORDER if k in ms):
            m = ms[k]
            label = m["name"] + (f" ({m['n_seeds']} seeds)" if m.get("n_seeds", 1) > 1 else "")
            print(f"| {label} | {pm(m, 'acc')} | {pm(m, 're', 2)} | {m['avg']['runs_per_node']:.2f} | {m['mct']['ms_per_node']:.1f} |")
    print("\n### Goals of the gated policy (default price)\n")
    print("| density | Ours acc | SRM-Bayes acc | Ours runs/node | Ours re | mct Ours / SRM | frontier >= every baseline | worst margin | no pose: acc / runs/node |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, rep in reps:
        ms = rep["methods"]
        o, sb, srm = ms["ours"], ms["srm-bayes"], ms["srm"]
        checks = [(k, frontier_check(o["frontier"], ms[k]["avg"])) for k in BASELINES if k in ms]
        margins = [(k, m) for k, (at, m) in checks if at is not None]
        worst = min(margins, key=lambda t: t[1])
        ok = all(m >= 0 for _, m in margins)
        np_ = o["no_pose"]
        print(f"| {name} | {o['avg']['acc']:.3f} ± {o['std']['acc']:.3f} | {sb['avg']['acc']:.3f} | {o['avg']['runs_per_node']:.3f} | "
              f"{o['avg']['re']:.3f} | {o['mct']['ms_per_node'] / srm['mct']['ms_per_node']:.2f} | {'yes' if ok else 'no'} | "
              f"{worst[1]:+.3f} ({ms[worst[0]]['name']}) | {np_['acc']:.3f} / {np_['runs_per_node']:.3f} |")
    print("\n### Ours across prices (one model, mean over seeds; acc / runs per node)\n")
    prices = [f["run_price"] for f in reps[0][1]["methods"]["ours"]["frontier"]]
    print("| density | " + " | ".join(f"price {p:g}" for p in prices) + " |\n|---|" + "---|" * len(prices))
    for name, rep in reps:
        fr = rep["methods"]["ours"]["frontier"]
        print(f"| {name} | " + " | ".join(f"{f['acc']:.3f} / {f['runs_per_node']:.2f}" for f in fr) + " |")
    print(f"\n### Ours within {MAX_RUNS} classifier runs per node (the most accurate price of those above) against SRM-Bayes on every node\n")
    print("| density | price | Ours acc (mean ± std over seeds) | runs/node | SRM-Bayes acc | margin |\n|---|---|---|---|---|---|")
    for name, rep in reps:
        ms = rep["methods"]
        within = [f for f in ms["ours"]["frontier"] if f["runs_per_node"] <= MAX_RUNS]
        sb = ms["srm-bayes"]["avg"]["acc"]
        if not within:
            print(f"| {name} | none of the prices | - | - | {sb:.3f} | - |")
            continue
        f = max(within, key=lambda f: f["acc"])
        print(f"| {name} | {f['run_price']:g} | {f['acc']:.3f} ± {f.get('acc_std', 0.0):.3f} | {f['runs_per_node']:.3f} | {sb:.3f} | "
              f"{f['acc'] - sb:+.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
