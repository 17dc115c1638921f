"""Scaling table of the service (``bench/service_load.py`` in a grid): labelled nodes/s and p99
latency against robots (closed loop), for 1 and 2 server workers, memory and Redis stores; the
open-loop fleet point (16 robots at 2 nodes/s); and a run with idle sessions present. Prints the
tables, writes JSON and a PNG of throughput and p99 against robots.

    python bench/scaling.py [--robots 1,4,16,64] [--seconds 20] [--idle-sessions 10000] [--grid memory:1,redis:1,redis:2] [--out runs/bench]

Without ``--homes``: the pipeline's test homes after ``make models``, else one generated test home
(bench/default_homes.py says which, in one stderr line). Without redis-server, the Redis points are
left out and one stderr line says so.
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
from bench_main import run_main  # noqa: E402
from default_homes import add_home_arguments, bench_homes  # noqa: E402
from scenepolicy.clients.local_server import redis_binary  # noqa: E402
from service_load import ms  # noqa: E402

GRID = "memory:1,redis:1,redis:2"


def grid_points(text: str) -> list[tuple[str, int]]:
    """``--grid``: STORE:WORKERS pairs, comma-separated (store memory or redis)."""
    points = []
    for item in text.split(","):
        store, _, workers = item.partition(":")
        if store not in ("memory", "redis") or not workers.isdigit() or int(workers) < 1:
            raise argparse.ArgumentTypeError(f"{item!r}: give STORE:WORKERS pairs, store memory or redis (e.g. {GRID})")
        points.append((store, int(workers)))
    return points


def robot_counts(text: str) -> list[int]:
    """``--robots``: positive counts, comma-separated."""
    counts = [int(x) for x in text.split(",") if x.isdigit()]
    if len(counts) != len(text.split(",")) or min(counts, default=0) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: give positive robot counts, comma-separated (e.g. 1,4,16,64)")
    return counts


def load(homes_dir: Path, **kw) -> dict:
    ap = argparse.ArgumentParser()
    service_load.add_arguments(ap)
    args = ap.parse_args([])
    for k, v in kw.items():
        setattr(args, k, v)
    rep = service_load.run(args, homes_dir)
    print(f"  {rep['mode']:11s} robots {rep['robots']:3d} {rep['store']:6s} workers {rep['workers']} idle {rep['idle_sessions']:5d}: "
          f"{rep['nodes_per_s']:6.1f} nodes/s  p50 {ms(rep['p50_ms']):>7s}  p99 {ms(rep['p99_ms']):>7s} ms  errors {rep['errors']}  "
          f"RSS {rep['rss_mb']:.0f} MB", flush=True)
    return rep


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundle", default="models/default")
    add_home_arguments(ap)
    ap.add_argument("--robots", type=robot_counts, default="1,4,16,64", help="closed-loop robot counts, comma-separated")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--idle-sessions", type=int, default=10000, help="sessions present in the last point (0: no such point)")
    ap.add_argument("--grid", type=grid_points, default=GRID,
                    help=f"closed-loop store:workers points (default {GRID}); the open-loop points use the same stores")
    ap.add_argument("--out", default="runs/bench", help="folder of scaling.json and scaling.png (default runs/bench; docs/bench holds the published ones)")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    grid = args.grid
    if redis_binary() is None and any(store == "redis" for store, _ in grid):
        print("bench/scaling.py: redis-server is not installed (apt-get install redis-server): the Redis points are left out",
              file=sys.stderr, flush=True)
        grid = [(store, workers) for store, workers in grid if store != "redis"]
    homes = bench_homes(args.homes, "bench/scaling.py").folder
    common = dict(bundle=args.bundle, seconds=args.seconds)
    rows = []
    print(f"scaling on {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}:", flush=True)
    for store, workers in grid:
        for k in args.robots:
            rows.append(load(homes, robots=k, store=store, workers=workers, **common))
    stores = list(dict.fromkeys(store for store, _ in grid))
    fleet = [load(homes, robots=16, rate=2.0, store=s, **common) for s in stores]
    idle = [load(homes, robots=16, rate=2.0, store="memory", idle_sessions=args.idle_sessions, **common)] if args.idle_sessions else []
    report = {"closed_loop": rows, "open_loop": fleet, "idle": idle, "cpu_count": os.cpu_count()}
    (out / "scaling.json").write_text(json.dumps(report, indent=1) + "\n")

    print("\n| store | workers | robots | nodes/s | p50 ms | p99 ms | errors | RSS MB |\n|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['store']} | {r['workers']} | {r['robots']} | {r['nodes_per_s']:.1f} | {ms(r['p50_ms'])} | {ms(r['p99_ms'])} | {r['errors']} | {r['rss_mb']:.0f} |")
    print("\n| open loop | idle sessions | nodes/s | p50 ms | p95 ms | p99 ms | errors | RSS MB | KB per idle session |\n|---|---|---|---|---|---|---|---|---|")
    for r in fleet + idle:
        per = f"{r['rss_per_idle_session_kb']:.1f}" if r["rss_per_idle_session_kb"] is not None else "-"
        print(f"| 16 robots x 2 nodes/s, {r['store']} | {r['idle_sessions']} | {r['nodes_per_s']:.1f} | {ms(r['p50_ms'])} | {ms(r['p95_ms'])} | "
              f"{ms(r['p99_ms'])} | {r['errors']} | {r['rss_mb']:.0f} | {per} |")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    for store, workers in grid:
        rs = [r for r in rows if r["store"] == store and r["workers"] == workers]
        lab = f"{store} store, {workers} worker{'s' if workers > 1 else ''}"
        a1.plot([r["robots"] for r in rs], [r["nodes_per_s"] for r in rs], "-o", label=lab)
        a2.plot([r["robots"] for r in rs], [float("nan") if r["p99_ms"] is None else r["p99_ms"] for r in rs], "-o", label=lab)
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
    run_main(main, __file__)
