"""A light open-loop load generator for ``scenepolicy serve``: one asyncio process, one kept-alive
raw HTTP/1.1 connection per robot, every frame read from disk before the run (pre-encoded bodies),
no SDK and no threads, so the generator's own CPU is small and is reported beside the figures.

K robots walk seeded paths of the benchmark homes (bench/default_homes.py) as bench/service_load.py's
do: robot k of K has node n due at ``start + (n + k / K) / rate``; a node is its initial frame on
``POST /v1/robots/{id}/nodes`` and then each view the service asks for (``angle_deg`` turned into
the home's rotated frame). Latency is per request, from its send to the end of its answer; a node
sent late (its schedule passed) counts its lag. Reports nodes/s, p50/p95/p99 per request kind and
over all, errors by status and code, the generator's CPU seconds (``getrusage``) and the server's
(``/proc/PID/stat``) over the run.

    .venv/bin/python bench/open_loop.py --robots 16 --rate 2 --seconds 30 [--bundle models/default]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import resource
import sys
import time
from pathlib import Path
from urllib.parse import urlencode

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from default_homes import add_home_arguments, bench_homes, shown  # noqa: E402
from service_load import pct, start_server, stop_server  # noqa: E402

VIEW_STEP_DEG = 30
MAX_VIEWS = 3


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (its threads included) from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Conn:
    """One kept-alive HTTP/1.1 connection: POST a body, read the whole answer."""

    def __init__(self, port: int):
        self.port = port
        self.reader = self.writer = None

    async def post(self, target: str, body: bytes) -> tuple[int, dict]:
        for attempt in range(2):
            if self.writer is None:
                self.reader, self.writer = await asyncio.open_connection("127.0.0.1", self.port)
            try:
                self.writer.write(f"POST {target} HTTP/1.1\r\nHost: x\r\nContent-Type: image/jpeg\r\n"
                                  f"Content-Length: {len(body)}\r\n\r\n".encode() + body)
                head = await self.reader.readuntil(b"\r\n\r\n")
                lines = head.decode("latin-1").split("\r\n")
                headers = {k.strip().lower(): v.strip() for k, v in (ln.split(":", 1) for ln in lines[1:] if ":" in ln)}
                data = await self.reader.readexactly(int(headers.get("content-length", "0")))
                if "close" in headers.get("connection", "").lower():
                    self.close()
                return int(lines[0].split()[1]), json.loads(data) if data else {}
            except (ConnectionError, asyncio.IncompleteReadError):
                self.close()
                if attempt:
                    raise
        raise AssertionError("unreachable")

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
        self.reader = self.writer = None


class Stats:
    def __init__(self):
        self.lat: dict[str, list[float]] = {"node": [], "view": []}
        self.errors: dict[str, int] = {}
        self.lag: list[float] = []
        self.nodes = 0


async def robot(port: int, rid: str, frames, rate: float, t0: float, t_end: float, phase: float, stats: Stats) -> None:
    conn = Conn(port)
    n = 0
    try:
        while time.monotonic() < t_end:
            due = t0 + (n + phase) / rate
            wait = due - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)
            else:
                stats.lag.append(-wait * 1000)
            step = frames[n % len(frames)]
            params = {"node_id": f"n{n}", "pose": step["pose"], "abandon_pending": "true"}
            if n % len(frames) == 0:
                params["new_path"] = "true"
            t = time.perf_counter()
            status, answer = await conn.post(f"/v1/robots/{rid}/nodes?{urlencode(params)}", step["look"][0])
            stats.lat["node"].append((time.perf_counter() - t) * 1000)
            hops = 0
            for _ in range(MAX_VIEWS):
                if status != 200 or answer.get("status") != "awaiting_view":
                    break
                hops += int(answer["angle_deg"]) // VIEW_STEP_DEG
                body = step["look"].get(hops) or step["look"][0]
                t = time.perf_counter()
                status, answer = await conn.post(f"/v1/robots/{rid}/nodes/{answer['node_id']}/view", body)
                stats.lat["view"].append((time.perf_counter() - t) * 1000)
            if status == 200:
                stats.nodes += 1
            else:
                code = f"{status}:{answer.get('error')}"
                stats.errors[code] = stats.errors.get(code, 0) + 1
            n += 1
    finally:
        conn.close()


def frames_of(home, path) -> list[dict]:
    """Each step of the path with its frames read: the initial one and every rotation a view may ask for."""
    out = []
    for p, k in path:
        look = {h: home.image_path(home.rotated((p, k), h)).read_bytes() for h in range(-MAX_VIEWS * 2, MAX_VIEWS * 2 + 1)}
        pos = home.points[p].position
        out.append({"pose": f"{float(pos[0]):.3f},{float(pos[1]):.3f},{30.0 * k:.1f}", "look": look})
    return out


async def load(port: int, walkers, rate: float, seconds: float, stats: Stats) -> float:
    t0 = time.monotonic()
    k = len(walkers)
    await asyncio.gather(*(robot(port, rid, frames, rate, t0, t0 + seconds, i / k, stats)
                           for i, (rid, frames) in enumerate(walkers)))
    return time.monotonic() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundle", default="models/default")
    ap.add_argument("--robots", type=int, default=16)
    ap.add_argument("--rate", type=float, default=2.0, help="nodes/s per robot")
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--log-dir", default="runs/bench/logs")
    ap.add_argument("--json", action="store_true")
    add_home_arguments(ap)
    args = ap.parse_args(argv)
    from scenepolicy.data.avd import load_homes
    from scenepolicy.data.paths import generate_paths, home_seed

    homes_dir = bench_homes(args.homes, "bench/open_loop.py").folder
    homes = load_homes(homes_dir)
    walkers = []
    for r in range(args.robots):
        h = homes[r % len(homes)]
        path = generate_paths(h, 1, home_seed(100 + r, h.name), 12, 12)[0]
        walkers.append((f"robot-{r}", frames_of(h, path)))
    log_dir = Path(args.log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    server, redis = start_server(args.bundle, "memory", 1, log_dir, args.robots + 100, ())
    try:
        stats = Stats()
        cpu0, srv0 = resource.getrusage(resource.RUSAGE_SELF), cpu_s(server.proc.pid)
        wall = asyncio.run(load(server.port, walkers, args.rate, args.seconds, stats))
        cpu1, srv1 = resource.getrusage(resource.RUSAGE_SELF), cpu_s(server.proc.pid)
    finally:
        stop_server(server, redis)
    gen_cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    every = stats.lat["node"] + stats.lat["view"]
    report = {
        "robots": args.robots, "rate_per_robot": args.rate, "seconds": round(wall, 1), "nodes": stats.nodes,
        "nodes_per_s": round(stats.nodes / wall, 1), "requests": len(every),
        "p50_ms": pct(every, 50), "p95_ms": pct(every, 95), "p99_ms": pct(every, 99),
        "per_kind": {k: {"n": len(v), "p50_ms": pct(v, 50), "p99_ms": pct(v, 99)} for k, v in stats.lat.items()},
        "errors": stats.errors, "late_nodes": len(stats.lag), "lag_p99_ms": pct(stats.lag, 99),
        "generator_cpu_s": round(gen_cpu, 2), "generator_cpu_share": round(gen_cpu / wall, 3),
        "server_cpu_s": round(srv1 - srv0, 2), "server_cpu_share": round((srv1 - srv0) / wall, 3),
        "load_average_at_start": os.getloadavg()[0], "bundle": args.bundle, "homes": shown(homes_dir),
    }
    if args.json:
        print(json.dumps(report, indent=2))
        return 0

    def ms(x):
        return "-" if x is None else f"{x:.1f}"

    print(f"open loop, {args.robots} robots x {args.rate:g} nodes/s, {wall:.1f} s ({report['homes']}, {args.bundle}):")
    print(f"  {stats.nodes} nodes ({report['nodes_per_s']} nodes/s), {len(every)} requests: p50 {ms(report['p50_ms'])} ms, "
          f"p95 {ms(report['p95_ms'])} ms, p99 {ms(report['p99_ms'])} ms; errors {stats.errors or 0}")
    for k, v in report["per_kind"].items():
        print(f"  {k}: {v['n']} requests, p50 {ms(v['p50_ms'])} ms, p99 {ms(v['p99_ms'])} ms")
    print(f"  late nodes {len(stats.lag)} (lag p99 {ms(report['lag_p99_ms'])} ms)")
    print(f"  generator CPU {gen_cpu:.2f} s ({100 * gen_cpu / wall:.1f} % of one core); server CPU {srv1 - srv0:.2f} s "
          f"({100 * (srv1 - srv0) / wall:.1f} % of one core); load average at the end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
