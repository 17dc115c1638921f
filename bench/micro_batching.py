"""What micro-batching frames across robots could buy: frames/s of the bundle's image graphs at
batch 1 against batches of 2, 4, 8 and 16, on all cores, in one run.

    python bench/micro_batching.py [--bundle models/default] [--seconds 4] [--json]

A micro-batcher in the service would hold each arriving frame up to a window, run the frames of
every robot that arrived meanwhile as one batch, and hand each answer back. On a CPU it can only
win what one batched call saves over the same frames run one by one, so this measures that bound
directly, for the two graphs that run on frames: the gate backbone (every frame) and the
classifier backbone (the views the policy asks for).

Both sides use every core the way the service does: ``--workers`` threads (default: the cores)
each call their own ONNX Runtime session with one intra-op thread and spinning off (the service's
default: one thread per session, ``cores // threads`` inference calls at once). Batch 1 is the
service today; batch B is what a perfect micro-batcher with B frames per window would run. The
batch's latency is the wait every frame of it adds on top of the window. The inputs are fixed
random images of the graph's input size: a graph's cost does not depend on the pixel values.

Prints a table and writes JSON (``--json`` prints the JSON alone instead of the table): per graph and batch size, frames/s,
the speedup over batch 1 and the latency of one batched call.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import threading
import time
from pathlib import Path

import numpy as np

from bench_main import run_main
from scenepolicy.bundle import load_bundle

BATCHES = "1,2,4,8,16"


def batch_sizes(text: str) -> list[int]:
    """``--batches``: positive sizes, comma-separated, batch 1 first (every speedup is over batch 1)."""
    try:
        sizes = [int(b) for b in text.split(",")]
    except ValueError:
        sizes = []
    if not sizes or sizes[0] != 1 or min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: give positive batch sizes, comma-separated, 1 first (e.g. {BATCHES})")
    return sizes


def session(path: Path):
    from scenepolicy.onnx_session import open_session

    return open_session(path, threads=1)


def frames_per_second(sessions, feed_name: str, batch: np.ndarray, seconds: float) -> tuple[float, float]:
    """Each session in its own thread runs ``batch`` until ``seconds`` pass: (frames/s, median ms per call)."""
    calls: list[list[float]] = [[] for _ in sessions]
    ready = threading.Barrier(len(sessions) + 1)
    stop = [float("inf")]  # set once every worker is warm

    def work(i: int) -> None:
        s = sessions[i]
        s.run(None, {feed_name: batch})  # warm-up, not counted
        ready.wait()
        while not calls[i] or time.perf_counter() < stop[0]:  # at least one timed call each
            t0 = time.perf_counter()
            s.run(None, {feed_name: batch})
            calls[i].append(time.perf_counter() - t0)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(len(sessions))]
    for t in threads:
        t.start()
    ready.wait()
    t0 = time.perf_counter()
    stop[0] = t0 + seconds
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    n_calls = sum(len(c) for c in calls)
    return n_calls * len(batch) / wall, 1000.0 * float(np.median([x for c in calls for x in c]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundle", default="models/default", type=Path)
    ap.add_argument("--seconds", type=float, default=4.0, help="timed seconds per graph and batch size (default 4)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                    help="concurrent single-thread sessions, as the service's inference slots (default: the cores)")
    ap.add_argument("--rounds", type=int, default=2, help="passes over all batch sizes, interleaved (default 2; the best is kept)")
    ap.add_argument("--batches", type=batch_sizes, default=BATCHES, help=f"batch sizes, comma-separated, 1 first (default {BATCHES})")
    ap.add_argument("--out", type=Path, default=Path("runs/bench/micro_batching.json"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    batches = args.batches
    bundle = load_bundle(args.bundle)
    load = os.getloadavg()[0]
    graphs = {"gate backbone": "gate_backbone", "classifier backbone": "backbone"}
    rng = np.random.default_rng(0)
    table: dict[str, dict[int, dict[str, float]]] = {}
    for title, role in graphs.items():
        path = bundle.graph_path(role)
        sessions = [session(path) for _ in range(args.workers)]
        feed = sessions[0].get_inputs()[0]
        size = feed.shape[-1]
        images = rng.standard_normal((max(batches), 3, size, size)).astype(np.float32)
        best: dict[int, dict[str, float]] = {}
        for _ in range(args.rounds):  # interleaved rounds: drift of the machine hits every batch size alike
            for b in batches:
                fps, ms = frames_per_second(sessions, feed.name, images[:b], args.seconds)
                if b not in best or fps > best[b]["frames_per_s"]:
                    best[b] = {"frames_per_s": fps, "ms_per_call": ms}
        for b in batches:
            best[b]["speedup"] = best[b]["frames_per_s"] / best[1]["frames_per_s"]
        table[f"{title} ({path.name}, {size} px)"] = best

    result = {"bundle": str(args.bundle), "version": bundle.version, "workers": args.workers, "threads_per_session": 1,
              "cpu_count": os.cpu_count(), "machine": platform.processor() or platform.machine(),
              "seconds": args.seconds, "rounds": args.rounds, "load_average_before": round(load, 2),
              "graphs": {g: {str(b): v for b, v in rows.items()} for g, rows in table.items()},
              "best_speedup": max(v["speedup"] for rows in table.values() for v in rows.values())}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"micro-batching bound on {args.workers} worker(s) x 1 thread, {os.cpu_count()} cores, bundle {bundle.version}, "
          f"load average {load:.2f} before the run")
    for g, rows in table.items():
        print(f"\n{g}\n  batch  frames/s  speedup  ms per call")
        for b, v in rows.items():
            print(f"  {b:>5}  {v['frames_per_s']:8.1f}  {v['speedup']:7.2f}  {v['ms_per_call']:11.1f}")
    return 0


if __name__ == "__main__":
    run_main(main, __file__)
