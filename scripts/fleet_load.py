"""Load generator for a scenepolicy fleet: K robots walk paths of AVD-format homes through one URL
(the load balancer) with the real protocol, then each robot's map is compared with what it walked.

    python scripts/fleet_load.py --server http://127.0.0.1:8080 --data runs/cache/fleet/homes \\
        --robots 16 --paths 3 [--api-key-file F] [--fault 0.3='docker kill X' ...] [--json out.json]

Each robot walks its own paths (``scenepolicy.data.paths.generate_paths`` of the homes, seeded); at each
node it sends ``POST /v1/node`` (robot_id, node_id, image; ``new_path`` on a path's first node)
and, while the answer says ``status: awaiting_view`` with ``angle_deg``, "turns" by reading the
rotated view of the same scan point and sends it to ``POST /v1/node/{node_id}/view``, until
``done``: the walker of ``scenepolicy.clients.walker`` on the SDK's ``AsyncClient``, with its
retry policy (connection errors, timeouts and 502/503/504 answers retried with the same node_id
and image bytes, a Retry-After of up to 10 s waited for) until ``--patience`` seconds per request;
every answer's status is counted (503s by error code), so a run shows what a client saw.

``--fault FRACTION=COMMAND`` (repeatable) runs COMMAND in a shell once that fraction of all nodes
is done (in order, one at a time, while the robots keep walking): e.g. ``docker kill`` of a
replica, ``docker start``, ``docker restart`` of Redis.

At the end every robot's map (``GET /v1/robots/{id}/map``) is compared with the node ids it
walked: lost (walked, not in the map), duplicated (in the map more than once), unexpected (in the
map, never walked), and whether the order matches. Printed as one JSON object (and to --json).
Exit 0 when the run completed (every node answered), whatever the figures: the caller decides
what counts as a pass (scripts/fleet_test.sh).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import subprocess
import sys
import threading
import time
import uuid
from collections import Counter
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from scenepolicy.clients.walker import (UNTIL_DEADLINE, WatchedTransport, error_code, walk_node,  # noqa: E402
                                        walker_client)
from scenepolicy_client import ScenePolicyError, UnknownRobot  # noqa: E402


class Fatal(Exception):
    """The run cannot go on (an answer the protocol does not allow here)."""


class Stats:
    def __init__(self) -> None:
        self.statuses: Counter = Counter()       # "200", "503:store_unavailable", "502", ...
        self.transport: Counter = Counter()      # connection errors by exception type
        self.served_by: Counter = Counter()      # replica (X-Served-By from the balancer) -> requests
        self.served_after: Counter = Counter()   # the same, for requests after the last fault ended
        self.faults_over = False
        self.robot_replicas: dict[str, set] = {}
        self.replays = 0                         # answers with Idempotent-Replay: true
        self.reported_lost: Counter = Counter()  # 4xx codes that say a session is gone (404/410 after a wipe)
        self.latencies: list[float] = []         # seconds per successful request (incl. its retries)
        self.retries = 0
        self.done_nodes = 0

    def server_errors(self) -> dict[str, int]:
        """5xx answers other than 503 (the documented ones): must be none."""
        return {k: v for k, v in self.statuses.items() if k[0] == "5" and not k.startswith("503")}


def watched(stats: Stats, robot_id: str) -> WatchedTransport:
    """The robot's transport: every answer counted by status (and error code), by the replica that
    served it (X-Served-By of the balancer), and as an idempotent replay; transport errors by type."""

    def answered(resp: httpx.Response, seconds: float) -> None:
        key = str(resp.status_code)
        if resp.status_code >= 400:
            key += ":" + error_code(resp)
        stats.statuses[key] += 1
        served = resp.headers.get("x-served-by")
        if served:
            stats.served_by[served] += 1
            if stats.faults_over:
                stats.served_after[served] += 1
            stats.robot_replicas.setdefault(robot_id, set()).add(served)
        if resp.is_success and resp.headers.get("idempotent-replay") == "true":
            stats.replays += 1

    def failed(exc: httpx.TransportError) -> None:
        stats.transport[type(exc).__name__] += 1

    return WatchedTransport(answered, failed)


async def walk(args, stats: Stats, robot_id: str, paths, home, token: str) -> list[str]:
    """One robot's paths (``scenepolicy.clients.walker``, retried until ``--patience`` seconds per
    request); returns the node ids it walked, in order."""

    def retried(event) -> None:
        stats.retries += 1

    walked: list[str] = []
    new_path_next = False
    async with walker_client(args.server, retries=UNTIL_DEADLINE, patience=args.patience, timeout=args.timeout,
                             api_key=args.api_key, transport=watched(stats, robot_id), on_retry=retried) as client:
        for i, path in enumerate(paths):
            for t, ref in enumerate(path):
                nid = f"{token}.p{i}.n{t}"

                def look(hops: int, ref=ref) -> bytes:
                    return home.image_path(home.rotated(ref, hops)).read_bytes()

                try:
                    node = await walk_node(client, robot_id, nid, look, new_path=t == 0 or new_path_next)
                except ScenePolicyError as e:
                    raise Fatal(f"node {nid} of robot {robot_id}: {type(e).__name__}: {e}") from None
                if node.lost:  # a session gone (expired or lost), or a pending node gone with it
                    stats.reported_lost[node.lost] += 1
                new_path_next = node.answer is None and node.session_gone
                stats.latencies.extend(e.ms / 1e3 for e in node.exchanges)
                walked.append(nid)
                stats.done_nodes += 1
    return walked


async def get_map(client, stats: Stats, robot_id: str) -> dict:
    try:
        return (await client.map(robot_id)).model_dump()
    except ScenePolicyError as e:
        if e.status is None:
            raise Fatal(f"map of robot {robot_id} not readable: {e}") from None
        stats.statuses[f"{e.status}:{e.code}"] += 1
        return {"nodes": [], "error": f"HTTP {e.status} {e.code}"}


def compare(walked: list[str], nodes: list[dict]) -> dict:
    ids = [n["node_id"] for n in nodes]
    seen = Counter(ids)
    want = set(walked)
    return {
        "walked": len(walked),
        "in_map": len(ids),
        "lost": sum(1 for n in walked if n not in seen),
        "duplicated": sum(c - 1 for c in seen.values() if c > 1),
        "unexpected": sum(1 for n in seen if n not in want),
        "order_ok": [n for n in ids if n in want] == [n for n in walked if n in seen],
    }


def run_faults(faults: list[tuple[float, str]], stats: Stats, total: int, log: list, stop: threading.Event) -> None:
    for frac, cmd in faults:
        while stats.done_nodes < frac * total and not stop.is_set():
            time.sleep(0.05)
        if stop.is_set():
            log.append({"at": frac, "command": cmd, "skipped": "the replay ended first"})
            return
        t0 = time.time()
        p = subprocess.run(cmd, shell=True, capture_output=True, text=True, timeout=180)
        log.append({"at": frac, "nodes_done": stats.done_nodes, "command": cmd, "rc": p.returncode,
                    "seconds": round(time.time() - t0, 2), "output": (p.stdout + p.stderr).strip()[-300:]})
        print(f"fleet_load: fault at {stats.done_nodes}/{total} nodes: {cmd} -> rc {p.returncode} "
              f"({time.time() - t0:.1f} s)", file=sys.stderr, flush=True)
    stats.faults_over = bool(faults)


def plan(data: Path, robots: int, paths_per_robot: int, seed: int):
    from scenepolicy.data.avd import load_homes
    from scenepolicy.data.paths import generate_paths, home_seed

    homes = load_homes(data)
    if not homes:
        raise SystemExit(f"fleet_load: {data}: no AVD-format home (render one: scenepolicy sim generate --out {data})")
    out = []
    for k in range(robots):
        home = homes[k % len(homes)]
        paths = generate_paths(home, paths_per_robot, home_seed(seed + k, home.name))
        out.append((home, [[(int(p), int(v)) for p, v in path] for path in paths]))
    return out


async def main_async(args) -> dict:
    args.api_key = Path(args.api_key_file).read_text().strip() if args.api_key_file else None
    headers = {"X-API-Key": args.api_key} if args.api_key else {}
    work = plan(args.data, args.robots, args.paths, args.seed)
    total = sum(len(p) for _, paths in work for p in paths)
    token = args.run_id or uuid.uuid4().hex[:8]
    robot_ids = [f"{args.robot_prefix}-{token}-{k}" for k in range(args.robots)]
    stats = Stats()
    faults = []
    for f in args.fault:
        frac, _, cmd = f.partition("=")
        faults.append((float(frac), cmd))
    # readiness is read raw: it counts the replicas that answered (X-Served-By)
    async with httpx.AsyncClient(base_url=args.server, headers=headers, timeout=args.timeout) as client:
        deadline = time.monotonic() + args.wait
        ready_by: set = set()
        while True:
            try:
                r = await client.get("/readyz")
                if r.status_code == 200:
                    ready_by.add(r.headers.get("x-served-by", "?"))
                    if len(ready_by) >= args.wait_replicas:
                        break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                raise SystemExit(f"fleet_load: {args.server}: {len(ready_by)} replica(s) ready after {args.wait:.0f} s, "
                                 f"expected {args.wait_replicas}")
            await asyncio.sleep(0.2)
    fault_log: list = []
    stop = threading.Event()
    th = threading.Thread(target=run_faults, args=(faults, stats, total, fault_log, stop), daemon=True)
    th.start()
    t0 = time.perf_counter()
    try:
        walked = await asyncio.gather(*(walk(args, stats, rid, paths, home, f"{token}-{k}")
                                        for k, (rid, (home, paths)) in enumerate(zip(robot_ids, work))))
    finally:
        wall = time.perf_counter() - t0
        stop.set()
        th.join(timeout=200)
    # the maps are read (and the sessions ended) apart from the counted requests of the walk
    async with walker_client(args.server, retries=UNTIL_DEADLINE, patience=args.patience, timeout=args.timeout,
                             api_key=args.api_key) as client:
        maps = await asyncio.gather(*(get_map(client, stats, rid) for rid in robot_ids))
        per_robot = {rid: compare(w, m.get("nodes", [])) for rid, w, m in zip(robot_ids, walked, maps)}
        if not args.keep_sessions:
            for rid in robot_ids:
                try:
                    await client.end(rid)
                except (UnknownRobot, ScenePolicyError):
                    pass
    lat = sorted(stats.latencies)
    pct = lambda q: round(1000 * lat[min(len(lat) - 1, int(q * len(lat)))], 1) if lat else None  # noqa: E731
    requests = sum(v for k, v in stats.statuses.items() if k.startswith("200"))
    return {
        "server": args.server,
        "robots": args.robots,
        "nodes": total,
        "nodes_done": stats.done_nodes,
        "wall_s": round(wall, 2),
        "nodes_per_s": round(stats.done_nodes / wall, 2) if wall > 0 else None,
        "requests_per_s": round(requests / wall, 2) if wall > 0 else None,
        "latency_ms": {"p50": pct(0.5), "p90": pct(0.9), "p99": pct(0.99)},
        "lost": sum(r["lost"] for r in per_robot.values()),
        "duplicated": sum(r["duplicated"] for r in per_robot.values()),
        "unexpected": sum(r["unexpected"] for r in per_robot.values()),
        "order_ok": all(r["order_ok"] for r in per_robot.values()),
        "robots_with_loss": sum(1 for r in per_robot.values() if r["lost"]),
        "statuses": dict(sorted(stats.statuses.items())),
        "server_errors": stats.server_errors(),
        "transport_errors": dict(stats.transport),
        "retries": stats.retries,
        "idempotent_replays": stats.replays,
        "reported_lost": dict(stats.reported_lost),
        "served_by": dict(sorted(stats.served_by.items())),
        "served_after_faults": dict(sorted(stats.served_after.items())),
        "min_replicas_per_robot": min((len(v) for v in stats.robot_replicas.values()), default=0),
        # robots whose session more than one replica served: the balancer may keep a robot's
        # keep-alive connection on one replica, but the robots of a killed replica must move
        "robots_on_several_replicas": sum(len(v) >= 2 for v in stats.robot_replicas.values()),
        "faults": fault_log,
        "per_robot": per_robot,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--server", required=True, help="base URL (the load balancer)")
    ap.add_argument("--data", required=True, type=Path, help="AVD-format home(s) (scenepolicy sim generate --out DIR)")
    ap.add_argument("--robots", type=int, default=16)
    ap.add_argument("--paths", type=int, default=3, help="paths per robot (default 3)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--api-key-file", default=None, help="file holding the API key (sent as X-API-Key)")
    ap.add_argument("--robot-prefix", default="fleet")
    ap.add_argument("--run-id", default=None,
                    help="robot ids are PREFIX-RUNID-K (default a random run id, so runs never share sessions)")
    ap.add_argument("--fault", action="append", default=[], metavar="FRACTION=COMMAND")
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds per request")
    ap.add_argument("--patience", type=float, default=120.0, help="seconds of retries per request before giving up")
    ap.add_argument("--wait", type=float, default=120.0, help="seconds to wait for /readyz at the start")
    ap.add_argument("--wait-replicas", type=int, default=1,
                    help="start once /readyz was answered 200 by this many replicas (X-Served-By of the balancer)")
    ap.add_argument("--keep-sessions", action="store_true")
    ap.add_argument("--json", type=Path, default=None, help="also write the report here")
    args = ap.parse_args(argv)
    if args.robots < 1 or args.paths < 1:
        ap.error("--robots and --paths must be at least 1")
    logging.getLogger("scenepolicy_client").setLevel(logging.ERROR)  # retries are counted in the report, not logged
    try:
        report = asyncio.run(main_async(args))
    except Fatal as e:
        print(f"fleet_load: {e}", file=sys.stderr)
        return 1
    text = json.dumps(report, indent=None)
    if args.json:
        args.json.write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
