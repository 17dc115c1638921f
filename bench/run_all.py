"""``make bench``: every benchmark in turn, each step's time as it ends and the total at the end.

    python bench/run_all.py [--out runs/bench]

Steps: node cost by stage, the micro-batching bound, the service's scaling grid (JSON and PNG
under ``--out``), the closed-loop point with the limits beside it (the compute and HTTP limits, the
server's CPU per node and its profile: ``serving_limits.json`` and ``server_flame.svg``), then the
open-loop fleet point on the memory store (with its limits, latency by kind and stage and profile)
and on the Redis store. Each script
starts the servers it needs (a redis-server for the Redis store); without redis-server the Redis
step is left out and one line says so. A step that fails stops the run with its exit status.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

from scenepolicy.clients.local_server import redis_binary

BENCH = Path(__file__).resolve().parent
FLEET = ["--robots", "16", "--rate", "2", "--seconds", "30"]
CLOSED_LOOP = ["--robots", "16", "--seconds", "30"]


def steps(out: Path) -> list[tuple[str, list[str]]]:
    """(title, script and arguments) of every step, in order."""
    return [
        ("node cost", ["node_cost.py", "--out", str(out / "node_cost.json")]),
        ("micro-batching", ["micro_batching.py", "--out", str(out / "micro_batching.json")]),
        ("scaling", ["scaling.py", "--out", str(out)]),
        ("serving limits, closed loop", ["service_load.py", *CLOSED_LOOP, "--flame-graph", str(out / "server_flame.svg"),
                                         "--out", str(out / "serving_limits.json")]),
        ("fleet, memory store", ["service_load.py", *FLEET, "--store", "memory", "--flame-graph",
                                 str(out / "server_flame_open_loop.svg"), "--out", str(out / "fleet_memory.json")]),
        ("fleet, redis store", ["service_load.py", *FLEET, "--store", "redis", "--no-limits", "--out", str(out / "fleet_redis.json")]),
    ]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/bench"),
                    help="folder of the JSON and PNG files (default runs/bench; docs/bench holds the published ones)")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    times: list[tuple[str, float]] = []
    for title, (script, *script_args) in steps(args.out):
        if "redis" in script_args and redis_binary() is None:
            print(f"bench: {title} left out: redis-server is not installed (apt-get install redis-server)", flush=True)
            continue
        print(f"\n== bench: {title}: bench/{script} {' '.join(script_args)}", flush=True)
        t0 = time.perf_counter()
        code = subprocess.call([sys.executable, str(BENCH / script), *script_args])
        times.append((title, time.perf_counter() - t0))
        print(f"== bench: {title}: {times[-1][1]:.0f} s", flush=True)
        if code != 0:
            print(f"bench: {title} failed (exit {code}) after {time.perf_counter() - start:.0f} s in all", flush=True)
            return code
    print("\nbench: " + ", ".join(f"{title} {s:.0f} s" for title, s in times)
          + f"; total {time.perf_counter() - start:.0f} s ({(time.perf_counter() - start) / 60:.1f} min)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
