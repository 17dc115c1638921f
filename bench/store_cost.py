"""What the session store costs Redis per request: ``scenepolicy serve`` on loopback with a real
Redis (``--store redis``) or a local Redis Cluster of 3 primaries and 3 replicas (``--store
cluster``), robots walking through the HTTP protocol with Places5 photos (each node's photo, then
the views the service asks for, then the robot's map), one request at a time.

    python bench/store_cost.py                      # single Redis, 6 robots x 25 nodes
    python bench/store_cost.py --store cluster --json

Two passes over the same request mix, on different robots:

1. Commands per request kind (first node of a session, continuing node, view, map): every primary
   is watched with MONITOR, and after each request the bench sends ``ECHO`` to every primary as a
   marker, so each request's commands are counted exactly. ``client`` counts the commands the
   service sent (its round trips, a pipeline counted per command), ``in scripts`` those its Lua
   scripts ran: both occupy Redis's one thread. The totals are checked against ``INFO
   commandstats`` (after ``CONFIG RESETSTAT``).
2. Without MONITOR (it costs Redis time itself): the primaries' CPU seconds (``INFO cpu``), network
   bytes in and out (``INFO stats``, replication to the replicas included) and append-only file
   growth (``INFO persistence``, ``appendfsync everysec``) per request and per labelled node, and the
   memory of one robot's keys (``MEMORY USAGE``) projected to a map of ``max_map_nodes`` nodes.

Photos: places5/val (``PLACES5`` or the checkout's data/places5; ``make places5`` builds it).
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import shutil
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench_main import run_main  # noqa: E402
from scenepolicy.clients.local_cluster import LocalCluster  # noqa: E402
from scenepolicy.clients.local_server import RedisServer, ServerProcess, redis_binary  # noqa: E402
from scenepolicy.data.places import require_places  # noqa: E402
from scenepolicy.errors import UserError  # noqa: E402

JPEG = {"Content-Type": "image/jpeg"}
KINDS = ("first node", "node", "view", "map")
MARK = "store-cost-mark"
# commands of the bench and of Redis's own bookkeeping (REPLCONF: replicas acknowledging), not the service's
NOT_THE_SERVICE = {"info", "config", "echo", "monitor", "cluster", "command", "ping", "memory", "scan", "client", "type", "replconf"}


class Monitor(threading.Thread):
    """MONITOR on one Redis node: the commands seen between two markers, as (client, in scripts)."""

    def __init__(self, port: int):
        super().__init__(daemon=True)
        self.sock = socket.create_connection(("127.0.0.1", port))
        self.sock.sendall(b"MONITOR\r\n")
        self.file = self.sock.makefile("rb")
        assert self.file.readline().startswith(b"+OK")
        self.segments: queue.Queue = queue.Queue()
        self.client = self.scripts = 0

    def run(self) -> None:
        try:
            self._count()
        except (OSError, ValueError):  # closed by close()
            pass

    def _count(self) -> None:
        for line in self.file:
            head, _, rest = line.partition(b"] ")
            words = rest.split(b" ", 2)
            name = words[0].strip(b'"\r\n').lower().decode(errors="replace")
            if name == "echo" and MARK.encode() in rest:
                self.segments.put((self.client, self.scripts))
                self.client = self.scripts = 0
            elif name.split("|")[0] not in NOT_THE_SERVICE:
                if b" lua" in head:
                    self.scripts += 1
                else:
                    self.client += 1

    def close(self) -> None:
        """Ends the MONITOR (the socket stays open while its file object lives, so both are shut)."""
        self.sock.shutdown(socket.SHUT_RDWR)
        self.file.close()
        self.sock.close()


class Redises:
    """The store under test: one redis-server, or a local cluster (its primaries measured)."""

    def __init__(self, kind: str, workdir: Path):
        if redis_binary() is None:
            raise UserError("redis-server is not installed: apt-get install redis-server")
        self.kind = kind
        if kind == "cluster":
            self.cluster = LocalCluster(workdir).start()
            self.url = self.cluster.url
            self.ports = self.cluster.primary_ports()
        else:
            self.single = RedisServer(workdir, args=("--appendonly", "yes", "--appendfsync", "everysec")).start()
            self.url = self.single.url
            self.ports = [self.single.port]

    def clients(self):
        import redis

        return [redis.Redis(host="127.0.0.1", port=p) for p in self.ports]

    def stop(self) -> None:
        if self.kind == "cluster":
            self.cluster.stop()
        else:
            self.single.stop()


def photos() -> list[bytes]:
    files = sorted(require_places("val").rglob("*.jpg"))
    if not files:
        raise UserError("places5/val holds no photos: run make places5")
    return [f.read_bytes() for f in files]


def walk(url: str, robots: list[str], nodes: int, images: list[bytes], after_request) -> dict:
    """Each robot's nodes in turn (robot-major round robin), its views, and its map at the end."""
    import httpx

    done = {"nodes": 0, "requests": 0, "errors": 0}
    with httpx.Client(base_url=url, timeout=30.0) as c:
        k = 0
        for n in range(nodes):
            for rid in robots:
                k += 1
                r = c.post(f"/v1/robots/{rid}/nodes", params={"node_id": f"n{n}"}, content=images[k % len(images)],
                           headers=JPEG)
                after_request("first node" if n == 0 else "node", r)
                body = r.json()
                for turn in range(8):
                    if r.status_code != 200 or body.get("status") != "awaiting_view":
                        break
                    k += 1
                    r = c.post(f"/v1/robots/{rid}/nodes/n{n}/view", content=images[k % len(images)], headers=JPEG)
                    after_request("view", r)
                    body = r.json()
                if r.status_code == 200 and body.get("status") == "done":
                    done["nodes"] += 1
        for rid in robots:
            after_request("map", c.get(f"/v1/robots/{rid}/map"))
    return done


def info_sum(clients, section: str, fields: tuple[str, ...]) -> dict[str, float]:
    out = dict.fromkeys(fields, 0.0)
    for c in clients:
        info = c.info(section)
        for f in fields:
            out[f] += float(info.get(f, 0))
    return out


def commandstats_total(clients) -> int:
    total = 0
    for c in clients:
        for name, row in c.info("commandstats").items():
            if name.removeprefix("cmdstat_").split("|")[0] not in NOT_THE_SERVICE:
                total += int(row["calls"])
    return total


def robot_memory(clients, robot: str, max_map_nodes: int) -> dict:
    """Bytes of one robot's keys, and projected to a map of ``max_map_nodes`` nodes."""
    fixed = per_node = 0.0
    nodes = 0
    for c in clients:
        for key in c.scan_iter(match=f"*{robot}*", count=1000):
            size = c.memory_usage(key, samples=0) or 0
            kind = c.type(key).decode()
            if kind in ("list", "zset"):
                length = c.llen(key) if kind == "list" else c.zcard(key)
                nodes = max(nodes, length)
                per_node += size / max(1, length)
            else:
                fixed += size
    return {"map_nodes": nodes, "state_bytes": round(fixed), "bytes_per_map_node": round(per_node),
            "bytes_at_max_map": round(fixed + per_node * max_map_nodes), "max_map_nodes": max_map_nodes}


def run(args) -> dict:
    if not (Path(args.bundle) / "manifest.json").is_file():
        raise UserError(f"no bundle at {args.bundle} (no manifest.json): pass --bundle, or run make models")
    images = photos()
    work = Path(tempfile.mkdtemp(prefix="store-cost-"))
    store = Redises(args.store, work / "redis")
    server = ServerProcess(args.bundle, work, store=store.url, omp_threads=None, ready_timeout=120,
                           args=("--log-level", "warning", "--max-map-nodes", str(args.max_map_nodes),
                                 "--max-stored-answers", str(args.max_stored_answers)))
    try:
        server.start()
    except RuntimeError as e:
        store.stop()
        raise UserError(f"{str(e).splitlines()[0]} (its log: {server.log_path})") from None
    clients = store.clients()
    try:
        # pass 1: commands per request kind
        monitors = [Monitor(p) for p in store.ports]
        for m in monitors:
            m.start()
        for c in clients:
            c.config_resetstat()
        per_kind = {k: {"requests": 0, "client": 0, "in_scripts": 0} for k in KINDS}
        statuses: dict[str, int] = {}

        def count(kind: str, response) -> None:
            statuses[str(response.status_code)] = statuses.get(str(response.status_code), 0) + 1
            for c in clients:
                c.echo(MARK)
            row = per_kind[kind]
            row["requests"] += 1
            for m in monitors:
                client, scripts = m.segments.get(timeout=30)
                row["client"] += client
                row["in_scripts"] += scripts

        robots = [f"cost-{i}" for i in range(args.robots)]
        t = time.perf_counter()
        done = walk(server.url, robots, args.nodes, images, count)
        pass1_s = time.perf_counter() - t
        stats_total = commandstats_total(clients)
        for m in monitors:
            m.close()
        monitored = sum(r["client"] + r["in_scripts"] for r in per_kind.values())
        for row in per_kind.values():
            n = max(1, row["requests"])
            row["per_request"] = round((row["client"] + row["in_scripts"]) / n, 2)
            row["client_per_request"] = round(row["client"] / n, 2)

        # pass 2: CPU, network, AOF and memory, without MONITOR
        time.sleep(0.5)
        fields = ("used_cpu_sys", "used_cpu_user")
        net = ("total_net_input_bytes", "total_net_output_bytes")
        before = {**info_sum(clients, "cpu", fields), **info_sum(clients, "stats", net),
                  **info_sum(clients, "persistence", ("aof_current_size",))}
        requests = {"n": 0}

        def tally(kind: str, response) -> None:
            requests["n"] += 1
            statuses[str(response.status_code)] = statuses.get(str(response.status_code), 0) + 1

        robots2 = [f"load-{i}" for i in range(args.robots)]
        t = time.perf_counter()
        done2 = walk(server.url, robots2, args.nodes, images, tally)
        pass2_s = time.perf_counter() - t
        time.sleep(1.2)  # the append-only file is written every second
        after = {**info_sum(clients, "cpu", fields), **info_sum(clients, "stats", net),
                 **info_sum(clients, "persistence", ("aof_current_size",))}
        cpu_s = sum(after[f] - before[f] for f in fields)
        n_req, n_nodes = max(1, requests["n"]), max(1, done2["nodes"])
        memory = robot_memory(clients, robots2[0], args.max_map_nodes)
    finally:
        for c in clients:
            c.close()
        server.stop()
        store.stop()
        shutil.rmtree(work, ignore_errors=True)
    total_requests = sum(r["requests"] for r in per_kind.values())
    return {
        "store": args.store, "primaries": len(store.ports), "robots": args.robots, "nodes_per_robot": args.nodes,
        "max_stored_answers": args.max_stored_answers,
        "statuses": statuses,
        "pass1": {"requests": total_requests, "labelled_nodes": done["nodes"], "seconds": round(pass1_s, 1),
                  "commands": monitored, "commandstats_total": stats_total,
                  "commands_per_request": round(monitored / max(1, total_requests), 2),
                  "commands_per_node": round(monitored / max(1, done["nodes"]), 2), "per_kind": per_kind},
        "pass2": {"requests": requests["n"], "labelled_nodes": done2["nodes"], "seconds": round(pass2_s, 1),
                  "redis_cpu_ms_per_request": round(1000 * cpu_s / n_req, 4),
                  "redis_cpu_ms_per_node": round(1000 * cpu_s / n_nodes, 4),
                  "nodes_per_s_per_primary_core": round(n_nodes / cpu_s) if cpu_s > 0 else None,
                  "net_in_bytes_per_node": round((after["total_net_input_bytes"] - before["total_net_input_bytes"]) / n_nodes),
                  "net_out_bytes_per_node": round((after["total_net_output_bytes"] - before["total_net_output_bytes"]) / n_nodes),
                  "aof_bytes_per_node": round((after["aof_current_size"] - before["aof_current_size"]) / n_nodes)},
        "memory_per_robot": memory,
    }


SERVING_LIMITS = REPO / "docs" / "bench" / "serving_limits.json"


def measured_nodes_per_core(path: Path = SERVING_LIMITS) -> float:
    """Labelled nodes/s per service core: 1000 over the server's CPU ms per labelled node that
    ``bench/service_load.py --out`` measured over its load window (closed loop, 16 robots)."""
    try:
        ms = float(json.loads(path.read_text())["server_cpu_ms_per_node"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise UserError(f"{path}: no server_cpu_ms_per_node ({e}); run bench/service_load.py --out {path} "
                        "or pass --service-nodes-per-core") from None
    return round(1000.0 / ms, 1)


def plan(res: dict, service_nodes_per_core: float, shard_memory_gib: float, cpu_headroom: float) -> list[dict]:
    """Fleets of 10,000 to 1,000,000 robots at one node every 2 s, from this run's per-node figures."""
    p2, mem = res["pass2"], res["memory_per_robot"]
    rows = []
    for robots in (10_000, 100_000, 1_000_000):
        nodes_s = robots / 2
        memory = robots * mem["bytes_at_max_map"]
        by_cpu = math.ceil(nodes_s / (p2["nodes_per_s_per_primary_core"] * cpu_headroom))
        by_memory = math.ceil(memory / (shard_memory_gib * 2**30))
        rows.append({"robots": robots, "nodes_per_s": nodes_s,
                     "service_cores": math.ceil(nodes_s / service_nodes_per_core),
                     "shards_by_cpu": by_cpu, "shards_by_memory": by_memory, "shards": max(3, by_cpu, by_memory),
                     "memory_gib": round(memory / 2**30, 1),
                     "aof_mb_s": round(nodes_s * p2["aof_bytes_per_node"] / 1e6, 1),
                     "network_mb_s": round(nodes_s * (p2["net_in_bytes_per_node"] + p2["net_out_bytes_per_node"]) / 1e6, 1)})
    return rows


def report(res: dict) -> str:
    p1, p2, mem = res["pass1"], res["pass2"], res["memory_per_robot"]
    lines = [f"store {res['store']} ({res['primaries']} primar{'y' if res['primaries'] == 1 else 'ies'}), "
             f"{res['robots']} robots x {res['nodes_per_robot']} nodes, statuses {res['statuses']}",
             f"pass 1: {p1['requests']} requests, {p1['labelled_nodes']} labelled nodes, {p1['commands']} Redis commands "
             f"(INFO commandstats: {p1['commandstats_total']}): {p1['commands_per_request']} per request, "
             f"{p1['commands_per_node']} per labelled node",
             "| request kind | requests | commands per request | sent by the service | run inside scripts |",
             "|---|---|---|---|---|"]
    for kind, row in p1["per_kind"].items():
        n = max(1, row["requests"])
        lines.append(f"| {kind} | {row['requests']} | {row['per_request']} | {row['client'] / n:.2f} | "
                     f"{row['in_scripts'] / n:.2f} |")
    lines += [f"pass 2: {p2['requests']} requests, {p2['labelled_nodes']} labelled nodes in {p2['seconds']} s: Redis "
              f"primary CPU {p2['redis_cpu_ms_per_node']} ms per labelled node ({p2['nodes_per_s_per_primary_core']} "
              f"nodes/s per primary core), network in {p2['net_in_bytes_per_node']} B / out "
              f"{p2['net_out_bytes_per_node']} B per node, append-only file {p2['aof_bytes_per_node']} B per node",
              f"memory of one robot: {mem['state_bytes']} B state + {mem['bytes_per_map_node']} B per map node "
              f"({mem['map_nodes']} nodes now) = {mem['bytes_at_max_map']} B at {mem['max_map_nodes']} nodes"]
    if "plan" in res:
        a = res["plan_inputs"]
        lines += [f"plan: one node every 2 s per robot; {a['service_nodes_per_core']} nodes/s per service core; a shard "
                  f"(primary + replica) run at {a['cpu_headroom']:.0%} of the primary core above and holding "
                  f"{a['shard_memory_gib']} GiB; max_stored_answers {res['max_stored_answers']}",
                  "| robots | nodes/s | service cores | shards (by CPU / by memory) | Redis nodes | memory GiB "
                  "(primaries) | AOF MB/s (primaries) | store network MB/s |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in res["plan"]:
            lines.append(f"| {r['robots']:,} | {r['nodes_per_s']:,.0f} | {r['service_cores']:,} | {r['shards']:,} "
                         f"({r['shards_by_cpu']:,} / {r['shards_by_memory']:,}) | {2 * r['shards']:,} | "
                         f"{r['memory_gib']:,} | {r['aof_mb_s']:,} | {r['network_mb_s']:,} |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--store", choices=("redis", "cluster"), default="redis")
    ap.add_argument("--robots", type=int, default=6)
    ap.add_argument("--nodes", type=int, default=25, help="nodes per robot")
    ap.add_argument("--bundle", default=str(REPO / "models/default"))
    ap.add_argument("--max-map-nodes", type=int, default=5000, help="the service's --max-map-nodes (memory projection)")
    ap.add_argument("--max-stored-answers", type=int, default=64, help="the service's --max-stored-answers")
    ap.add_argument("--plan", action="store_true", help="add the capacity plan for 10,000 to 1,000,000 robots")
    ap.add_argument("--service-nodes-per-core", type=float, default=None,
                    help="labelled nodes/s one service core serves (default: 1000 over the server's CPU ms per "
                         f"labelled node in {SERVING_LIMITS.relative_to(REPO)}, which bench/service_load.py writes)")
    ap.add_argument("--shard-memory-gib", type=float, default=24.0, help="session memory one primary holds")
    ap.add_argument("--cpu-headroom", type=float, default=0.5, help="share of a primary's core the plan uses")
    ap.add_argument("--json", action="store_true", help="print the result as JSON alone")
    args = ap.parse_args()
    if args.plan and args.service_nodes_per_core is None:
        args.service_nodes_per_core = measured_nodes_per_core()
    res = run(args)
    if args.plan:
        res["plan_inputs"] = {"service_nodes_per_core": args.service_nodes_per_core,
                              "shard_memory_gib": args.shard_memory_gib, "cpu_headroom": args.cpu_headroom}
        res["plan"] = plan(res, args.service_nodes_per_core, args.shard_memory_gib, args.cpu_headroom)
    print(json.dumps(res, indent=1) if args.json else report(res))
    return 0


if __name__ == "__main__":
    run_main(main, __file__)
