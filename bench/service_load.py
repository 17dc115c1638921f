"""Load generator for ``scenepolicy serve`` on loopback: K robots, each walking its own seeded path
of a generated home through the real HTTP protocol (initial frames and the rotated views the
service asks for), bounded in count and time. It starts the server (and a redis-server for
``--store redis``) and stops them.

    python bench/service_load.py --robots 16 --seconds 30                 # closed loop
    python bench/service_load.py --robots 16 --rate 2 --seconds 30        # open loop, 2 nodes/s per robot
    python bench/service_load.py --robots 4 --idle-sessions 2000 --json   # with idle sessions present

Closed loop: each robot sends its next node as soon as it has its answer (maximum throughput).
Open loop: robot k of K has node n due at ``start + (n + k / K) / rate`` (schedules spread over
one period; a late answer does not delay the next node's schedule, as with a fleet; the lag is
reported). Reports labelled nodes/s, latency
p50/p95/p99 per request kind, errors by status, and the server's peak RSS (sampled from /proc).
Without ``--homes``: the pipeline's test homes after ``make models``, else one generated test home
(bench/default_homes.py says which, in one stderr line). ``--json`` prints the report as JSON alone.

Beside the load (``bench/serving_limits.py``; ``--no-limits`` leaves it out): the server's CPU per
labelled node over the load window, a py-spy profile of it then (its flame graph to
``--flame-graph``), the compute limit (decode + models in-process) and the HTTP limit (the same
requests against the no-model routes of ``--bench-endpoints``) on the same frames and decisions,
the served rate as a ratio of each, and the latency by request kind and stage
(``bench/latency_breakdown.py``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench_main import json_only, run_main  # noqa: E402
from default_homes import add_home_arguments, bench_homes, shown  # noqa: E402
from latency_breakdown import Samples  # noqa: E402
from serving_limits import LoadWindow, add_limit_arguments, measure_limits, print_limits  # noqa: E402
from scenepolicy.clients.local_server import RedisServer, ServerProcess, redis_binary  # noqa: E402
from scenepolicy.errors import UserError  # noqa: E402

REDIS_MISSING = "--store redis needs redis-server, which is not installed (apt-get install redis-server)"


def rss_mb(pid: int) -> float:
    """Resident memory of a process and its children (uvicorn workers), MB."""
    total = 0.0
    pids = [pid]
    try:
        pids += [int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        pass
    for p in pids:
        try:
            for line in Path(f"/proc/{p}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1]) / 1024
        except OSError:
            pass
    return total


def start_server(bundle: str, store: str, workers: int, log_dir: Path, max_sessions: int,
                 extra: tuple[str, ...] = ()) -> tuple[ServerProcess, RedisServer | None]:
    """The server (and, for ``--store redis``, a redis-server beside it), ready."""
    redis = None
    url = "memory"
    if store == "redis":
        if redis_binary() is None:
            raise UserError(REDIS_MISSING)
        redis = RedisServer(tempfile.mkdtemp(prefix="bench-redis-")).start()
        url = redis.url
    server = ServerProcess(bundle, log_dir, store=url, omp_threads=None, ready_timeout=120,
                           args=("--workers", str(workers), "--max-sessions", str(max_sessions), "--log-level", "warning", *extra))
    try:
        server.start()
    except RuntimeError as e:
        if redis is not None:
            redis.stop()
        raise UserError(f"{str(e).splitlines()[0]} (its log: {server.log_path})") from None
    return server, redis


def stop_server(server: ServerProcess, redis: RedisServer | None) -> None:
    server.stop()
    if redis is not None:
        redis.stop()
        shutil.rmtree(redis.workdir, ignore_errors=True)


class Stats:
    def __init__(self):
        self.lock = threading.Lock()
        self.lat = {"node": [], "view": []}
        self.errors: dict[str, int] = {}
        self.nodes = 0
        self.lag: list[float] = []
        self.samples = Samples()  # the answers' stages, for the breakdown by kind and stage

    def add(self, kind: str, ms: float, status: int, code: str | None, answer: dict | None = None) -> None:
        if status == 200 and answer is not None:
            self.samples.add(kind, ms, answer)
        with self.lock:
            if status == 200:
                self.lat[kind].append(ms)
            else:
                key = f"{status} {code or ''}".strip()
                self.errors[key] = self.errors.get(key, 0) + 1


def robot(url: str, rid: str, home, path, rate: float, t_end: float, t0: float, stats: Stats, max_nodes: int,
          phase: float = 0.0) -> None:
    """One robot's thread: its nodes walked with the walkers' client and retry policy
    (``scenepolicy.clients.walker``); every answer that is not a label is counted by status and code."""
    from scenepolicy.clients.walker import walk_node_sync, walker_sync_client
    from scenepolicy_client import ScenePolicyError

    frames: dict = {}

    def image(ref) -> bytes:
        if ref not in frames:
            frames[ref] = home.image_path(ref).read_bytes()
        return frames[ref]

    def retried(event) -> None:  # an answer that was retried is an error the benchmark reports
        stats.add(event.path.rsplit("/", 1)[-1], 0.0, event.status or 0, event.reason)

    with walker_sync_client(url, timeout=30.0, on_retry=retried) as client:
        n = 0
        while n == 0 or (time.monotonic() < t_end and n < max_nodes):  # one node at least, however late the thread starts
            if rate > 0:
                due = t0 + (n + phase) / rate
                wait = due - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                else:
                    with stats.lock:
                        stats.lag.append(-wait * 1000)
            p, k = path[n % len(path)]
            pose = (float(home.points[p].position[0]), float(home.points[p].position[1]), 30.0 * k)
            try:
                walk = walk_node_sync(client, rid, f"n{n}", lambda hops: image(home.rotated((p, k), hops)),
                                      new_path=n % len(path) == 0, pose=pose)
            except ScenePolicyError as e:
                stats.add("node", 0.0, e.status or 0, e.code)
            else:
                for exchange in walk.exchanges:
                    stats.add(exchange.kind, exchange.ms, 200, None, exchange.answer.model_dump())
                if walk.answer is not None:
                    with stats.lock:
                        stats.nodes += 1
            n += 1


def idle_sessions(url: str, n: int, img: bytes, threads: int = 4) -> float:
    """Create ``n`` sessions of one node each (they then sit idle); returns seconds taken."""
    import httpx

    t0 = time.perf_counter()

    def work(start: int) -> None:
        with httpx.Client(base_url=url, timeout=60.0) as c:
            for i in range(start, n, threads):
                r = c.post("/v1/node", data={"robot_id": f"idle-{i}", "node_id": "n0"}, files={"image": ("f.jpg", img, "image/jpeg")})
                while r.status_code == 200 and r.json().get("status") == "awaiting_view":
                    r = c.post("/v1/node/n0/view", data={"robot_id": f"idle-{i}"}, files={"image": ("f.jpg", img, "image/jpeg")})

    ts = [threading.Thread(target=work, args=(s,)) for s in range(threads)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    return time.perf_counter() - t0


def pct(xs: list[float], q: float) -> float | None:
    return float(np.percentile(xs, q)) if xs else None


def ms(x: float | None) -> str:
    """A latency for a table: one decimal, or "-" when no request of its kind was answered."""
    return "-" if x is None else f"{x:.1f}"


def run(args, homes_dir: Path) -> dict:
    """One load run on the homes of ``homes_dir`` (``bench_homes`` picks them)."""
    from scenepolicy.bundle import load_bundle
    from scenepolicy.data.avd import load_homes
    from scenepolicy.data.paths import generate_paths, home_seed

    load_bundle(args.bundle)  # a missing or broken bundle is one line here, not a server that dies starting
    homes = load_homes(homes_dir)
    log_dir = Path(args.log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    server, redis = start_server(args.bundle, args.store, args.workers, log_dir, args.idle_sessions + args.robots + 100,
                                 ("--bench-endpoints",) if args.limits else ())
    try:
        rss_start = rss_mb(server.proc.pid)
        idle_s = None
        if args.idle_sessions:
            idle_s = idle_sessions(server.url, args.idle_sessions, homes[0].image_path((0, 0)).read_bytes())
        rss_idle = rss_mb(server.proc.pid)
        stats = Stats()
        peak = [rss_idle]
        window = LoadWindow(server.proc.pid, args, log_dir).start()  # the server's CPU (and profile) from here
        t0 = time.monotonic()
        t_end = t0 + args.seconds
        threads = []
        walkers = []  # (robot id, home, path) of every robot, for the limits measured on the same frames
        for r in range(args.robots):
            h = homes[r % len(homes)]
            path = generate_paths(h, 1, home_seed(100 + r, h.name), 12, 12)[0]
            walkers.append((f"robot-{r}", h, path))
            # robots' schedules are spread over one period, as a fleet's are (not all at once)
            threads.append(threading.Thread(target=robot, args=(server.url, f"robot-{r}", h, path, args.rate, t_end, t0, stats,
                                                                args.max_nodes, r / args.robots)))
        for t in threads:
            t.start()
        while any(t.is_alive() for t in threads):
            peak.append(rss_mb(server.proc.pid))
            time.sleep(0.5)
        wall = time.monotonic() - t0
        window.stop()
        limits = measure_limits(args, server, window, walkers, stats.nodes, stats.samples, stats.nodes / wall)
    finally:
        stop_server(server, redis)
    every = stats.lat["node"] + stats.lat["view"]
    return {
        "mode": "open loop" if args.rate > 0 else "closed loop", "robots": args.robots, "rate_per_robot": args.rate,
        "store": args.store, "workers": args.workers, "seconds": wall, "nodes": stats.nodes,
        "nodes_per_s": stats.nodes / wall, "requests": len(every) + sum(stats.errors.values()),
        "p50_ms": pct(every, 50), "p95_ms": pct(every, 95), "p99_ms": pct(every, 99),
        "per_kind": {k: {"n": len(v), "p50_ms": pct(v, 50), "p95_ms": pct(v, 95), "p99_ms": pct(v, 99)} for k, v in stats.lat.items()},
        "errors": sum(stats.errors.values()), "errors_by_code": stats.errors,
        "schedule_lag_p99_ms": pct(stats.lag, 99), "late_nodes": len(stats.lag),
        "rss_mb": max(peak), "rss_start_mb": rss_start, "idle_sessions": args.idle_sessions, "idle_setup_s": idle_s,
        "rss_per_idle_session_kb": (rss_idle - rss_start) * 1024 / args.idle_sessions if args.idle_sessions else None,
        "bundle": args.bundle, "homes": shown(homes_dir), "cpu_count": os.cpu_count(), **limits,
    }


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--bundle", default="models/default")
    add_home_arguments(ap)
    ap.add_argument("--robots", type=int, default=16)
    ap.add_argument("--rate", type=float, default=0.0, help="nodes/s per robot (open loop); 0 = closed loop (default)")
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--max-nodes", type=int, default=100_000, help="nodes per robot at most")
    ap.add_argument("--store", choices=("memory", "redis"), default="memory")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--idle-sessions", type=int, default=0, help="sessions created (one node each) before the run")
    ap.add_argument("--log-dir", default="runs/bench/logs")
    ap.add_argument("--json", action="store_true")
    add_limit_arguments(ap)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(ap)
    ap.set_defaults(limits=True)  # this script measures the limits unless told not to; bench/scaling.py's points do not
    args = ap.parse_args()
    with json_only(args.json):
        rep = run(args, bench_homes(args.homes, "bench/service_load.py").folder)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(rep, indent=1) + "\n")
    if args.json:
        print(json.dumps(rep, indent=1))
        return 0
    print(f"{rep['mode']}, {rep['robots']} robots, {rep['store']} store, {rep['workers']} worker(s): {rep['nodes_per_s']:.1f} nodes/s, "
          f"p50 {ms(rep['p50_ms'])} ms, p99 {ms(rep['p99_ms'])} ms, errors {rep['errors']}, peak RSS {rep['rss_mb']:.0f} MB")
    print_limits(rep)
    return 0


if __name__ == "__main__":
    run_main(main, __file__)
