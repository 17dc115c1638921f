"""Accuracy against recognition rate for every method of one or more `scenepolicy eval` runs on
the same test paths: where each method sits relative to the brief's bar (re <= 0.40, more
accurate than every baseline). Prints the points as a markdown table and saves the plot.

Usage: python scripts/plot_frontier.py --out PNG RESULTS_JSON [RESULTS_JSON ...]
The first file contributes every non-oracle method; each further file only its learned rows
('ours'), named after the policy folder its first seed came from."""

import argparse
import json
from pathlib import Path

SKIP = {"none", "oracle-confident", "oracle-best", "oracle-any"}


def points(path: Path, first: bool) -> list[dict]:
    methods = json.loads(path.read_text())["methods"]
    out = []
    for key, m in methods.items():
        if key in SKIP or (not first and key != "ours"):
            continue
        name = m.get("name", key)
        if key == "ours" and m.get("seeds"):
            name = f"Ours ({Path(m['seeds'][0]['policy']).parent.parent.name})"
        std = m.get("std") or {}
        out.append({"name": name, "acc": m["avg"]["acc"], "acc_std": std.get("acc", 0.0), "re": m["avg"]["re"],
                    "runs_per_node": m["avg"]["runs_per_node"], "learned": bool(std)})
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="+", type=Path)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--bar-re", type=float, default=0.40)
    args = ap.parse_args()
    for p in args.results:
        if not p.is_file():
            raise SystemExit(f"plot_frontier: {p} not found (run `scenepolicy eval ... --out {p.parent}` first)")
    pts = [q for i, p in enumerate(args.results) for q in points(p, i == 0)]

    print("| method | acc | re | runs/node |\n|---|---|---|---|")
    for q in sorted(pts, key=lambda q: q["re"]):
        acc = f"{q['acc']:.3f} ± {q['acc_std']:.3f}" if q["learned"] else f"{q['acc']:.3f}"
        print(f"| {q['name']} | {acc} | {q['re']:.2f} | {q['runs_per_node']:.2f} |")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5.5))
    placed: list[dict] = []
    for q in pts:
        # labels of nearby points would overprint: step each one further down
        near = sum(abs(o["re"] - q["re"]) < 0.15 and abs(o["acc"] - q["acc"]) < 0.012 for o in placed)
        placed.append(q)
        ax.errorbar(q["re"], q["acc"], yerr=q["acc_std"] or None, fmt="o" if q["learned"] else "s",
                    color="tab:red" if q["name"].startswith("Ours") else ("tab:orange" if q["learned"] else "tab:blue"), capsize=3)
        ax.annotate(q["name"], (q["re"], q["acc"]), textcoords="offset points", xytext=(5, 4 - 10 * near), fontsize=7)
    ax.axvline(args.bar_re, color="gray", ls="--", lw=1)
    ax.text(args.bar_re, ax.get_ylim()[0], f" re = {args.bar_re:.2f}", color="gray", fontsize=8, va="bottom")
    ax.set_xlabel("re = classifier runs / correct nodes (lower is better)")
    ax.set_ylabel("accuracy (test homes)")
    ax.set_title("accuracy against recognition rate (squares: rules, circles: learned, mean ± std over seeds)")
    ax.title.set_fontsize(9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    print(f"saved {args.out}")


if __name__ == "__main__":
    main()
