"""What the fleet page's reads cost the service: ``scenepolicy serve`` on loopback (memory store), one
robot with a map of ``--nodes`` nodes (default 5,000, the default ``max_map_nodes``) and ``--robots``
more robots (default 1,000) walked in through the HTTP API, then:

1. the big map: ``GET /v1/robots/{id}/map`` whole, against ``GET .../map/nodes`` in pages of 2,000
   (the page's first load) and its tail poll (``after_index`` = the last index: what the page asks
   every second);
2. the listing: ``GET /v1/robots?limit=200`` pages over every robot, cold (the first listing) and warm;
3. whether the reads stall robots: a robot walking nodes one after another, its answer time alone
   and while ``--viewers`` clients poll the listing and the big map's tail as fast as they can (no
   pause: far above the page's one map poll a second and one listing poll every 2 s), with
   ``/healthz`` timed meanwhile.

    python bench/fleet_reads.py                       # 5,000-node map, 1,000 robots, 16 viewers
    python bench/fleet_reads.py --nodes 500 --robots 50 --json

The figures go to ``--out`` (default runs/bench/fleet_reads.json) with the machine named.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import platform
import signal
import statistics
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bench_main import json_only, run_main  # noqa: E402
from scenepolicy.clients.local_server import ServerProcess  # noqa: E402
from scenepolicy.errors import UserError  # noqa: E402

BIG = "big-map"
WALKER = "walker"


def jpeg(seed: int) -> bytes:
    import numpy as np
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray((np.random.default_rng(seed).random((96, 128, 3)) * 255).astype(np.uint8)).save(buf, "JPEG")
    return buf.getvalue()


def machine() -> dict:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"host": platform.node(), "cpu": cpu, "cpu_count": os.cpu_count(), "python": platform.python_version(),
            "load_average_before": round(os.getloadavg()[0], 2)}


def ms_stats(samples: list[float]) -> dict:
    s = sorted(samples)
    q = lambda p: round(s[min(len(s) - 1, int(p * len(s)))] * 1000, 2)  # noqa: E731
    return {"n": len(s), "p50_ms": q(0.5), "p99_ms": q(0.99), "max_ms": round(s[-1] * 1000, 2)}


def node(client, robot: str, i: int, image: bytes, new_path: bool = False) -> float:
    t0 = time.perf_counter()
    r = client.post(f"/v1/robots/{robot}/nodes", content=image, headers={"content-type": "image/jpeg"},
                    params={"node_id": f"n{i}", "pose": f"{(i % 40) * 0.5},{(i // 40) * 0.5},0", "new_path": str(new_path).lower(),
                            "abandon_pending": "true"})
    if r.status_code != 200:
        raise UserError(f"{robot} node {i}: HTTP {r.status_code} {r.text[:200]}")
    return time.perf_counter() - t0


def timed_get(client, path: str, **params) -> tuple[float, int, dict | None]:
    t0 = time.perf_counter()
    r = client.get(path, params=params)
    dt = time.perf_counter() - t0
    if r.status_code != 200:
        raise UserError(f"GET {path}: HTTP {r.status_code} {r.text[:200]}")
    body = r.json() if r.headers.get("content-type", "").startswith("application/json") else None
    return dt, len(r.content), body


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bundle", default=str(REPO / "models" / "default"))
    ap.add_argument("--nodes", type=int, default=5000, help="nodes of the big map")
    ap.add_argument("--robots", type=int, default=1000, help="other robots, 2 nodes each")
    ap.add_argument("--viewers", type=int, default=16, help="clients polling as fast as they can in step 3")
    ap.add_argument("--seconds", type=float, default=20.0, help="length of each half of step 3")
    ap.add_argument("--out", default=str(REPO / "runs" / "bench" / "fleet_reads.json"))
    ap.add_argument("--json", action="store_true", help="print the JSON alone")
    args = ap.parse_args()
    signal.signal(signal.SIGTERM, signal.default_int_handler)  # a `kill` stops the server too
    bundle = Path(args.bundle)
    if not (bundle / "manifest.json").is_file():
        raise UserError(f"no model bundle at {bundle} (make models, or --bundle)")
    import httpx

    report: dict = {"machine": machine(), "nodes": args.nodes, "robots": args.robots, "viewers": args.viewers,
                    "store": "memory", "bundle": str(bundle)}
    with json_only(args.json):
        server = ServerProcess(bundle, env={"SCENEPOLICY_LOG_LEVEL": "warning",
                                            "SCENEPOLICY_MAX_MAP_NODES": str(max(10, args.nodes))},
                               args=("--threads", "1"), ready_timeout=120)
        with server, httpx.Client(base_url=server.url, timeout=60) as c:
            images = [jpeg(s) for s in range(8)]
            t0 = time.perf_counter()
            for i in range(args.nodes):
                node(c, BIG, i, images[i % 8], new_path=(i % 50 == 0))
            fill_big = time.perf_counter() - t0

            def fill(k: int) -> None:
                with httpx.Client(base_url=server.url, timeout=60) as ck:
                    for j in range(2):
                        node(ck, f"robot-{k:05d}", j, images[(k + j) % 8], new_path=(j == 0))

            t0 = time.perf_counter()
            with ThreadPoolExecutor(8) as pool:
                list(pool.map(fill, range(args.robots)))
            report["fill_s"] = {"big_map": round(fill_big, 1), "robots": round(time.perf_counter() - t0, 1)}
            print(f"filled: {args.nodes}-node map in {fill_big:.0f} s, {args.robots} robots in {report['fill_s']['robots']:.0f} s",
                  file=sys.stderr)

            # 1. the big map
            whole = [timed_get(c, f"/v1/robots/{BIG}/map") for _ in range(5)]
            svg = [timed_get(c, f"/v1/robots/{BIG}/map.svg") for _ in range(3)]
            loads = []
            for _ in range(5):
                after, n_req, size, t0, got = -1, 0, 0, time.perf_counter(), 0
                while True:
                    _, b, page = timed_get(c, f"/v1/robots/{BIG}/map/nodes", after_index=after, limit=2000)
                    n_req, size, got = n_req + 1, size + b, got + len(page["nodes"])
                    if not page["more"]:
                        break
                    after = page["nodes"][-1]["index"]
                loads.append((time.perf_counter() - t0, n_req, size, got))
            last = loads[-1]
            page = timed_get(c, f"/v1/robots/{BIG}/map/nodes", after_index=-1, limit=1)[2]
            last_index = page["last_index"]
            tail = [timed_get(c, f"/v1/robots/{BIG}/map/nodes", after_index=last_index) for _ in range(50)]
            report["big_map"] = {
                "nodes_in_map": page["nodes_in_map"],
                "map_json": {**ms_stats([t for t, _, _ in whole]), "bytes": whole[0][1]},
                "map_svg": {**ms_stats([t for t, _, _ in svg]), "bytes": svg[0][1]},
                "map_nodes_first_load": {**ms_stats([t for t, *_ in loads]), "requests": last[1], "bytes": last[2], "nodes": last[3]},
                "map_nodes_tail_poll": {**ms_stats([t for t, _, _ in tail]), "bytes": tail[0][1]},
            }

            # 2. the listing
            def listing() -> tuple[float, int, int]:
                t0, after, pages, size = time.perf_counter(), None, 0, 0
                while True:
                    params = {"limit": 200, **({"after": after} if after else {})}
                    _, b, body = timed_get(c, "/v1/robots", **params)
                    pages, size = pages + 1, size + b
                    after = body["next"]
                    if not after:
                        return time.perf_counter() - t0, pages, size
            cold = listing()
            warm = [listing() for _ in range(5)]
            first_page = [timed_get(c, "/v1/robots", limit=200)[0] for _ in range(20)]
            report["listing"] = {"robots": args.robots + 1, "cold_all_pages_s": round(cold[0], 3), "pages": cold[1],
                                 "bytes_all_pages": cold[2], "warm_all_pages": ms_stats([w[0] for w in warm]),
                                 "warm_first_page_200": ms_stats(first_page)}

            # 3. a walking robot, alone and beside viewers polling as fast as they can
            def walk(seconds: float, start: int) -> list[float]:
                out, i, end = [], start, time.monotonic() + seconds
                with httpx.Client(base_url=server.url, timeout=60) as cw:
                    while time.monotonic() < end:
                        out.append(node(cw, WALKER, i, images[i % 8], new_path=(i == 0)))
                        i += 1
                return out

            def health(stop: threading.Event, out: list[float]) -> None:
                with httpx.Client(base_url=server.url, timeout=60) as ch:
                    while not stop.is_set():
                        out.append(timed_get(ch, "/healthz")[0])
                        time.sleep(0.05)

            alone_health: list[float] = []
            stop = threading.Event()
            th = threading.Thread(target=health, args=(stop, alone_health))
            th.start()
            alone = walk(args.seconds, 0)
            stop.set()
            th.join()

            reads = {"n": 0, "errors": 0}
            lock = threading.Lock()

            def viewer(stop: threading.Event) -> None:
                with httpx.Client(base_url=server.url, timeout=60) as cv:
                    while not stop.is_set():
                        for path, params in (("/v1/robots", {"limit": 200}), (f"/v1/robots/{BIG}/map/nodes", {"after_index": max(-1, last_index - 50)})):
                            r = cv.get(path, params=params)
                            with lock:
                                reads["n"] += 1
                                reads["errors"] += r.status_code != 200

            stop = threading.Event()
            busy_health: list[float] = []
            threads = [threading.Thread(target=viewer, args=(stop,)) for _ in range(args.viewers)]
            threads.append(threading.Thread(target=health, args=(stop, busy_health)))
            for t in threads:
                t.start()
            time.sleep(1.0)
            busy = walk(args.seconds, len(alone))
            stop.set()
            for t in threads:
                t.join()
            report["stall"] = {
                "walker_alone": ms_stats(alone), "walker_with_viewers": ms_stats(busy),
                "healthz_alone": ms_stats(alone_health), "healthz_with_viewers": ms_stats(busy_health),
                "viewer_reads_per_s": round(reads["n"] / (args.seconds + 1.0), 1), "viewer_errors": reads["errors"],
                "seconds": args.seconds,
            }
    report["machine"]["load_average_after"] = round(os.getloadavg()[0], 2)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")
    if args.json:
        print(json.dumps(report))
        return 0
    b, li, st = report["big_map"], report["listing"], report["stall"]
    m = report["machine"]
    print(f"fleet reads on {m['cpu']} ({m['cpu_count']} cores, {m['host']}), memory store:")
    print(f"  {b['nodes_in_map']}-node map: GET map {b['map_json']['p50_ms']} ms ({b['map_json']['bytes']} B), map.svg "
          f"{b['map_svg']['p50_ms']} ms; map/nodes first load {b['map_nodes_first_load']['p50_ms']} ms in "
          f"{b['map_nodes_first_load']['requests']} requests; tail poll p50 {b['map_nodes_tail_poll']['p50_ms']} ms / p99 "
          f"{b['map_nodes_tail_poll']['p99_ms']} ms ({b['map_nodes_tail_poll']['bytes']} B)")
    print(f"  {li['robots']} robots: listing cold {li['cold_all_pages_s'] * 1000:.0f} ms over {li['pages']} pages, warm "
          f"{li['warm_all_pages']['p50_ms']} ms; one page of 200 warm p50 {li['warm_first_page_200']['p50_ms']} ms")
    print(f"  walker node p50/p99 alone {st['walker_alone']['p50_ms']}/{st['walker_alone']['p99_ms']} ms, with {args.viewers} "
          f"viewers ({st['viewer_reads_per_s']} reads/s) {st['walker_with_viewers']['p50_ms']}/{st['walker_with_viewers']['p99_ms']} ms; "
          f"/healthz p99 {st['healthz_alone']['p99_ms']} -> {st['healthz_with_viewers']['p99_ms']} ms")
    print(f"  written to {out}")
    return 0


if __name__ == "__main__":
    run_main(main, __file__)
