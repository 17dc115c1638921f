"""The evaluation's report: results.json made JSON-safe, results.md (the paper's Table II and
Table III shaped tables, the gated policy's frontier, the notes) and the path figures."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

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


def clean(x: Any) -> Any:
    """JSON-safe: inf/nan -> None (with the figure kept readable in results.md)."""
    if isinstance(x, float) and (math.isinf(x) or math.isnan(x)):
        return None
    if isinstance(x, dict):
        return {k: clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [clean(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x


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


def fmt(x, nd: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and math.isinf(x):
        return "inf"
    return f"{x:.{nd}f}"


def _pm(r: dict, key: str, nd: int = 3) -> str:
    v = r["avg"].get(key)
    s = (r.get("std") or {}).get(key)
    if r.get("n_seeds", 1) > 1 and s is not None:
        return f"{fmt(v, nd)} ± {fmt(s, nd)}"
    return fmt(v, nd)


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
        mct_s = fmt(mct["ms_per_node"], 2)
        if r.get("n_seeds", 1) > 1 and mct.get("ms_per_node_std") is not None:
            mct_s += f" ± {fmt(mct['ms_per_node_std'], 2)}"
        row = [r["name"] + (f" ({r['n_seeds']} seeds)" if r.get("n_seeds", 1) > 1 else "")]
        row += [fmt(r["per_home"][h]["acc"]) for h in homes]
        row += [_pm(r, "acc"), _pm(r, "re", 2), _pm(r, "runs_per_node", 2), _pm(r, "inherit_rate", 2),
                _pm(r, "inherit_precision", 2), _pm(r, "rotations_per_node", 2), _pm(r, "views_per_node", 2),
                _pm(r, "turn_deg_per_node", 1), mct_s, fmt(mct["decode_ms_per_node"], 2)]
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
        lines += [f"| {f['run_price']:g} | {fmt(f['acc'])} ± {fmt(f.get('acc_std'))} | {fmt(f['runs_per_node'], 3)} | {fmt(f['re'], 3)} "
                  f"| {fmt(f.get('rotations_per_node'), 3)} | {fmt(f.get('views_per_node'), 3)} | {fmt(f.get('turn_deg_per_node'), 1)} |"
                  for f in ours["frontier"]]
        np_ = ours.get("no_pose") or {}
        lines += ["", f"Without pose (robots without odometry), default price: acc {fmt(np_.get('acc'))}, "
                      f"runs/node {fmt(np_.get('runs_per_node'), 3)}, re {fmt(np_.get('re'), 3)}.", "",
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
