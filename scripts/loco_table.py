"""The leave-one-class-out table (docs/results/loco/table.md, quoted by RESULTS.md) from the
`scenepolicy eval` runs of scripts/leave_one_class_out.sh: per left-out class, the retargeted
bundle (its policy never saw that class) against SRM, SRM-Bayes and the label-free policy trained
on all five classes from scratch, all with the same five-class heads on the same test paths; then
the three targets, each ratio taken within one eval run.

Usage: python scripts/loco_table.py runs/loco --classes bathroom,dining_room --out docs/results/loco"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

MAX_RUNS = 0.5  # the target's budget: classifier runs per node
ROWS = ("srm", "srm-bayes", "srm-bayes-k2")


def _row(name: str, m: dict, srm_mct: float) -> str:
    a = m["avg"]
    return (f"| {name} | {a['acc']:.3f} | {a['re']:.2f} | {a['runs_per_node']:.2f} | {m['mct']['ms_per_node']:.2f} | "
            f"{m['mct']['ms_per_node'] / srm_mct:.2f} |")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", type=Path)
    ap.add_argument("--classes", required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--scratch", default="eval_scratch_photo_heads",
                    help="the from-scratch run the targets compare with: a label-free policy trained on five-class homes "
                         "with the same photo-fitted heads the left-out policies trained with")
    ap.add_argument("--also", default="eval_scratch", help="another from-scratch run shown beside it (trained on the "
                                                          "bundle's own heads); empty: none")
    args = ap.parse_args()
    scratch = json.loads((args.runs / args.scratch / "results.json").read_text())
    ms = scratch["methods"]
    srm_mct = ms["srm"]["mct"]["ms_per_node"]
    nodes = sum(h["nodes"] for h in scratch["homes"])
    lines = [f"Test homes: `{scratch['data']}` ({len(scratch['homes'])} homes, {nodes} nodes, "
             f"{scratch['paths_per_home']} seeded paths per home, the same for every row). mct in ms per node; "
             "the last column divides it by SRM's in the same eval run.", "",
             "| method | acc | re | runs/node | mct ms | mct / SRM |", "|---|---|---|---|---|---|"]
    lines += [_row(ms[k]["name"], ms[k], srm_mct) for k in ROWS if k in ms]
    lines.append(_row("label-free policy trained on all five classes (from scratch)", ms["ours"], srm_mct))
    if args.also and (args.runs / args.also / "results.json").is_file():
        other = json.loads((args.runs / args.also / "results.json").read_text())["methods"]
        lines.append(_row("the same, trained on the five-class homes with the bundle's own heads", other["ours"],
                          other["srm"]["mct"]["ms_per_node"]))
    checks, summary = [], {"scratch": ms["ours"]["avg"], "srm_bayes": ms["srm-bayes"]["avg"], "left_out": {}}
    for x in [c for c in args.classes.split(",") if c]:
        rep = json.loads((args.runs / f"eval_no_{x}" / "results.json").read_text())
        m, base = rep["methods"]["ours"], rep["methods"]
        own_srm = base["srm"]["mct"]["ms_per_node"]
        lines.append(_row(f"**policy trained without {x}, retargeted to five classes**", m, own_srm).replace(
            f"| {m['avg']['acc']:.3f} |", f"| **{m['avg']['acc']:.3f}** |", 1))
        a, bayes = m["avg"], base["srm-bayes"]["avg"]
        ratio = m["mct"]["ms_per_node"] / own_srm
        ok = {"as accurate as SRM-Bayes at <= 0.5 runs/node": a["acc"] >= bayes["acc"] and a["runs_per_node"] <= MAX_RUNS,
              "within 0.02 of the from-scratch policy": a["acc"] >= ms["ours"]["avg"]["acc"] - 0.02,
              "mct <= 0.6 x SRM's (same run)": ratio <= 0.6}
        checks.append((x, a, bayes, ratio, ok))
        summary["left_out"][x] = {"avg": a, "srm_bayes": bayes, "mct_over_srm": ratio, "targets": ok}
    lines += ["", "| left out | acc (SRM-Bayes) | runs/node | vs from scratch | mct / SRM | targets met |", "|---|---|---|---|---|---|"]
    for x, a, bayes, ratio, ok in checks:
        lines.append(f"| {x} | {a['acc']:.3f} ({bayes['acc']:.3f}) | {a['runs_per_node']:.2f} | "
                     f"{a['acc'] - ms['ours']['avg']['acc']:+.3f} | {ratio:.2f} | "
                     f"{sum(ok.values())}/3{'' if all(ok.values()) else ' (missed: ' + '; '.join(k for k, v in ok.items() if not v) + ')'} |")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "table.md").write_text("\n".join(lines) + "\n")
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    for name in ("five_report", *(f"no_{x}/bundle5_report" for x, *_ in checks)):
        png = args.runs / name / "confusion.png"
        if png.is_file():
            shutil.copy2(png, args.out / (name.replace("/", "_") + "_confusion.png"))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
