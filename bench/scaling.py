"""Scaling table of the service (``bench/service_load.py`` in a grid): labelled nodes/s and p99
latency against robots (closed loop), for 1 and 2 server workers, memory and Redis stores; the
open-loop fleet point (16 robots at 2 nodes/s); and a run with idle sessions present. Prints the
tables, writes JSON and a PNG of throughput and p99 against robots.

    python bench/scaling.py [--robots 1,4,16,64] [--seconds 20] [--idle-sessions 10000] [--out runs/bench]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))

import service_load  # noqa: E402


def load(**kw) -> dict:
    ap = argparse.ArgumentParser()
    service_load.add_arguments(ap)
    args = ap.parse_args([])
    for k, v in kw.items():
        setattr(args, k, v)
    rep = service_load.run(args)
    print(f"  {rep['mode']:11s} robots {rep['robots']:3d} {rep['store']:6s} workers {rep['workers']} idle {rep['idle_sessions']:5d}: "
          f"{rep['nodes_per_s']:6.1f} nodes/s  p50 {rep['p50_ms']:7.1f}  p99 {rep['p99_ms']:7.1f} ms  errors {rep['errors']}  "
          f"RSS {rep['rss_mb']:.0f} MB", flush=True)
    return rep


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundle", default="models/default")
    ap.add_argument("--homes", default="data/gated/test_d10")
    ap.add_argument("--robots", default="1,4,16,64")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--idle-sessions", type=int, default=10000)
    ap.add_argument("--out", default="runs/bench", help="folder for scaling.json and scaling.png (make bench: docs/bench)")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    common = dict(bundle=args.bundle, homes=args.homes, seconds=args.seconds)
    grid = [("memory", 1), ("redis", 1), ("redis", 2)]
    rows = []
    print(f"scaling on {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}:", flush=True)
    for store, workers in grid:
        for k in (int(x) for x in args.robots.split(",")):
            rows.append(load(robots=k, store=store, workers=workers, **common))
    fleet = [load(robots=16, rate=2.0, store=s, **common) for s in ("memory", "redis")]
    idle = [load(robots=16, rate=2.0, store="memory", idle_sessions=args.idle_sessions, **common)] if args.idle_sessions else []
    report = {"closed_loop": rows, "open_loop": fleet, "idle": idle, "cpu_count": os.cpu_count()}
    (out / "scaling.json").write_text(json.dumps(report, indent=1) + "\n")

    print("\n| store | workers | robots | nodes/s | p50 ms | p99 ms | errors | RSS MB |\n|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['store']} | {r['workers']} | {r['robots']} | {r['nodes_per_s']:.1f} | {r['p50_ms']:.1f} | {r['p99_ms']:.1f} | {r['errors']} | {r['rss_mb']:.0f} |")
    print("\n| open loop | idle sessions | nodes/s | p50 ms | p95 ms | p99 ms | errors | RSS MB | KB per idle session |\n|---|---|---|---|---|---|---|---|---|")
    for r in fleet + idle:
        per = f"{r['rss_per_idle_session_kb']:.1f}" if r["rss_per_idle_session_kb"] is not None else "-"
        print(f"| 16 robots x 2 nodes/s, {r['store']} | {r['idle_sessions']} | {r['nodes_per_s']:.1f} | {r['p50_ms']:.1f} | {r['p95_ms']:.1f} | "
              f"{r['p99_ms']:.1f} | {r['errors']} | {r['rss_mb']:.0f} | {per} |")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    for store, workers in grid:
        rs = [r for r in rows if r["store"] == store and r["workers"] == workers]
        lab = f"{store} store, {workers} worker{'s' if workers > 1 else ''}"
        a1.plot([r["robots"] for r in rs], [r["nodes_per_s"] for r in rs], "-o", label=lab)
        a2.plot([r["robots"] for r in rs], [r["p99_ms"] for r in rs], "-o", label=lab)
    a1.set(title="Closed loop: labelled nodes per second", xlabel="robots", ylabel="nodes/s", xscale="log")
    a2.set(title="Closed loop: request latency p99", xlabel="robots", ylabel="p99 ms", xscale="log", yscale="log")
    for a in (a1, a2):
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "scaling.png", dpi=110)
    print(f"\nwrote {out / 'scaling.json'} and {out / 'scaling.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
