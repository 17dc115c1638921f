"""`make soak`: a bounded soak of the service with faults injected on a schedule.

Starts a redis-server (loopback, append-only persistence) and two `scenepolicy serve` processes
sharing it, then drives ROBOTS robots through the SDK at a steady rate (each a thread: one node
every 1/RATE s, the view when the policy rotates), alternating between the two servers. Faults on
a schedule: SIGKILL of a server (restarted), hostile clients at the caps on a server (2,000 idle
connections, twice its max_connections, 24 uploads stalled 1 byte short of the 8 MB body limit,
two 8,000-scan JPEG bombs in flight and 60 connections that never read their answers, for 10 s), Redis hung (SIGSTOP) for a few seconds, Redis killed and restarted with its data
(AOF), and once, near the end, Redis restarted with its data wiped (a restart without persistence:
every robot must be told session_lost, then starts a new path). After each fault every robot must
get an answer again within RECOVER_S seconds ("survived").

Prints: requests, answers by status and error code, transport errors, faults survived, nodes
acknowledged, nodes lost (acknowledged but missing from the robot's map; sessions reported lost
are counted apart), nodes duplicated, latency, and the robots' requests answered during the
hostile phases and how many of them late (over LATE_S). Exit status 1 when a node was lost or
duplicated, a fault was not survived, a lost session went unreported, or a server answered 500.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import os
import random
import signal
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
sys.path.insert(0, str(ROOT))

from hostile_load import Bombs, IdleFlood, close_all, raise_open_files, stalled_uploads, unread_answers  # noqa: E402
from scenepolicy.clients.local_server import RedisServer, ServerProcess, redis_binary  # noqa: E402
from scenepolicy.clients.sample_images import candidates  # noqa: E402
from scenepolicy.clients.walker import WatchedTransport, error_code, walk_node, walker_client  # noqa: E402

import scenepolicy_client as sc  # noqa: E402


LATE_S = 2.0  # a robot's answer slower than this during a hostile phase is "served late"


class Stats:
    def __init__(self):
        self.lock = threading.Lock()
        self.answers = collections.Counter()
        self.latency: list[float] = []
        self.answered_at: list[tuple[float, float]] = []  # (monotonic time of the answer, seconds)

    def answer(self, resp, seconds):
        code = f":{error_code(resp)}" if resp.status_code >= 400 else ""
        self.add(f"{resp.status_code}{code}", seconds)

    def transport_error(self, exc):
        self.add("transport_error:" + type(exc).__name__, None)

    def add(self, key, seconds):
        with self.lock:
            self.answers[key] += 1
            if seconds is not None:
                self.latency.append(seconds)
                self.answered_at.append((time.monotonic(), seconds))

    def during(self, windows) -> list[float]:
        """Latencies of the answers that arrived in any of the (start, end) windows."""
        with self.lock:
            return [s for t, s in self.answered_at if any(a <= t <= b for a, b in windows)]


class Robot(threading.Thread):
    def __init__(self, name, urls, stats, rate, images, stop):
        super().__init__(daemon=True)
        self.name_, self.urls, self.stats, self.period, self.images, self.stop = name, urls, stats, 1.0 / rate, images, stop
        self.acked: list[str] = []  # node ids the service acknowledged in the current session
        self.lost_sessions = 0
        self.lost_nodes_reported = 0
        self.failures: list[str] = []
        self.last_ok = time.monotonic()
        self.n = 0
        self.new_path = True
        self.rng = random.Random(name)

    def client(self, url):
        # no overall deadline: the walkers' retries carry the robot over the scheduled faults
        return walker_client(url, timeout=8.0, transport=WatchedTransport(self.stats.answer, self.stats.transport_error))

    def run(self):
        asyncio.run(self.walk())

    async def walk(self):
        clients = [self.client(u) for u in self.urls]
        sessions: dict[str, str] = {}
        while not self.stop.is_set():
            t0 = time.monotonic()
            c = clients[self.n % len(clients)]
            c._core.sessions.update(sessions)  # one robot, whichever server it reaches
            nid = f"{self.name_}-{self.n}"
            img = self.images[self.rng.randrange(len(self.images))]

            def look(hops, first=img):
                return first if hops == 0 else self.images[self.rng.randrange(len(self.images))]

            try:
                walk = await walk_node(c, self.name_, nid, look, new_path=self.new_path, abandon_pending=True)
            except sc.ScenePolicyError as e:
                self.failures.append(f"{nid}: {e.code}: {str(e)[:200]}")
                self.n += 1  # a fresh node id: the failed one may or may not be stored
                self.new_path = False
            else:
                if walk.session_gone:
                    self.lost_sessions += 1
                    self.lost_nodes_reported += len(self.acked)
                    self.acked = []
                if walk.answer is not None:
                    self.acked.append(nid)
                    self.new_path = False
                    self.last_ok = time.monotonic()
                    self.n += 1
                elif walk.session_gone:  # the node's view went with the session: the node again, on a new path
                    self.new_path = True
                else:
                    self.failures.append(f"{nid}: {walk.lost}: the service no longer knew the node awaiting its view")
                    self.n += 1
                    self.new_path = False
            sessions.update(c._core.sessions)
            if self.name_ not in c._core.sessions:
                sessions.pop(self.name_, None)
            await asyncio.sleep(max(0.0, self.period - (time.monotonic() - t0)))
        for cl in clients:
            await cl.aclose()


def check_maps(url, robots) -> tuple[int, int, int, bool]:
    """(acknowledged, lost, duplicated, every map readable): each robot's acknowledged nodes of its
    current session against its map (acknowledgements read before the map, so a node acknowledged
    meanwhile is not miscounted)."""
    acked = lost = dup = 0
    ok = True
    with httpx.Client(timeout=10) as h:
        for r in robots:
            mine = list(r.acked)
            try:
                for _ in range(20):
                    m = h.get(f"{url}/v1/robots/{r.name_}/map")
                    if m.status_code != 503:
                        break
                    time.sleep(0.25)
                body = m.json()
                ids = [n["node_id"] for n in body["nodes"]] + ([body["pending"]["node_id"]] if body["pending"] else [])
            except (httpx.HTTPError, KeyError, ValueError, TypeError):
                ok, ids = False, []
            acked += len(mine)
            lost += len(set(mine) - set(ids))
            dup += len(ids) - len(set(ids))
    return acked, lost, dup, ok


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=float(os.environ.get("SOAK_SECONDS", 600)))
    ap.add_argument("--robots", type=int, default=6)
    ap.add_argument("--rate", type=float, default=2.0, help="nodes per second per robot")
    ap.add_argument("--fault-every", type=float, default=45.0, help="seconds between faults")
    ap.add_argument("--recover-s", type=float, default=15.0)
    ap.add_argument("--bundle", help="bundle folder (default: a tiny bundle made here)")
    args = ap.parse_args(argv)
    if redis_binary() is None:
        print("soak: redis-server not installed (apt-get install redis-server)")
        return 2
    raise_open_files()  # the hostile phase's idle connections
    work = Path(tempfile.mkdtemp(prefix="soak-"))
    bundle = args.bundle
    if bundle is None:
        from scenepolicy.export.tiny_bundle import make_tiny_bundle

        bundle = make_tiny_bundle(work / "bundle", kind="shared_backbone", seed=8)
    redis = RedisServer(work, aof=True).start()
    servers = [ServerProcess(bundle, work / f"logs{i}", store=redis.url, env={"SCENEPOLICY_LOG_LEVEL": "warning"}).start()
               for i in range(2)]
    stats, stop = Stats(), threading.Event()
    images = candidates(n_noise=10)
    robots = [Robot(f"soak{i}", [s.url for s in servers], stats, args.rate, images, stop) for i in range(args.robots)]
    t_start = time.monotonic()
    for r in robots:
        r.start()

    def kill_server(i):
        def f():
            servers[i].stop(kill=True)
            time.sleep(0.5)
            servers[i].start()
        return f

    def hang_redis():
        os.kill(redis.proc.pid, signal.SIGSTOP)
        time.sleep(4.0)
        os.kill(redis.proc.pid, signal.SIGCONT)

    hostile_windows: list[tuple[float, float]] = []

    def hostile_clients():
        """Idle connections at twice server A's max_connections, stalled uploads at the body limit, two
        decode bombs in flight and answers never read, 10 s."""
        from scenepolicy.clients.attack_frames import many_scan_jpeg

        t0 = time.monotonic()
        flood = IdleFlood(servers[0].port, 2000, 10.0).start()
        stalled = stalled_uploads(servers[0].port, 24, 8 * 1024 * 1024, robot_prefix="soak-stall")
        bombs = [Bombs(servers[0].port, many_scan_jpeg(8000), robot=f"soak-bomber-{i}") for i in range(2)]
        for b in bombs:
            b.start()
        unread = unread_answers(servers[0].port, 60)
        time.sleep(10.0)
        for b in bombs:
            b.end()
        close_all(stalled)
        close_all(unread)
        flood.join(30)
        hostile_windows.append((t0, time.monotonic() + args.recover_s))

    def restart_redis():
        redis.kill()
        time.sleep(1.0)
        redis.start()

    def wipe_redis():
        redis.kill()
        for f in work.glob("appendonly*"):
            if f.is_dir():
                for g in f.iterdir():
                    g.unlink()
            else:
                f.unlink()
        redis.start()

    schedule = [("kill -9 server A", kill_server(0)), ("hostile clients at the caps on server A", hostile_clients),
                ("redis SIGSTOP 4 s", hang_redis), ("kill -9 server B", kill_server(1)),
                ("redis kill + restart (AOF)", restart_redis)]
    faults: list[tuple[str, bool, float]] = []
    n_faults = max(1, int(args.seconds // args.fault_every) - 1)
    plan = [schedule[k % len(schedule)] for k in range(n_faults)]
    if args.seconds >= 4 * args.fault_every:
        plan[-1] = ("redis restart without its data", wipe_redis)
    lost_before_wipe = None
    pre = (0, 0, 0, True)
    for k, (name, fn) in enumerate(plan):
        target = t_start + (k + 1) * args.fault_every
        time.sleep(max(0.0, target - time.monotonic()))
        if name.startswith("redis restart without"):
            lost_before_wipe = sum(r.lost_sessions for r in robots)
            pre = check_maps(servers[0].url, robots)  # the nodes of the sessions about to be wiped
            print(f"  before the wipe: {pre[0]} nodes acknowledged, {pre[1]} lost, {pre[2]} duplicated", flush=True)
        t_fault = time.monotonic()
        fn()
        deadline = t_fault + args.recover_s + 5
        while time.monotonic() < deadline and not all(r.last_ok > t_fault for r in robots):
            time.sleep(0.1)
        ok = all(r.last_ok > t_fault for r in robots)
        recovered = max(r.last_ok for r in robots) - t_fault if ok else float("nan")
        faults.append((name, ok, max(0.0, min(recovered, args.recover_s + 5))))
        print(f"  fault {k + 1}: {name}: {'survived' if ok else 'NOT survived'} (every robot answered again "
              f"within {max(r.last_ok for r in robots) - t_fault:.1f} s of the fault's start)", flush=True)
    time.sleep(max(0.0, t_start + args.seconds - time.monotonic()))
    stop.set()
    for r in robots:
        r.join(30)
    acked, lost, dup, maps_ok = check_maps(servers[0].url, robots)
    if lost_before_wipe is not None:
        acked, lost, dup, maps_ok = acked + pre[0], lost + pre[1], dup + pre[2], maps_ok and pre[3]
    for s in servers:
        s.stop()
    redis.stop()
    wall = time.monotonic() - t_start
    total = sum(stats.answers.values())
    lat = sorted(stats.latency)
    unreported = 0
    if lost_before_wipe is not None:
        unreported = sum(1 for r in robots if r.lost_sessions == 0)
    failures = [f for r in robots for f in r.failures]
    print(f"soak: {wall:.0f} s, {args.robots} robots at {args.rate:g} nodes/s each, 2 servers, redis with AOF")
    print(f"requests: {total} HTTP answers+errors ({total / wall:.1f}/s)")
    for key, n in sorted(stats.answers.items(), key=lambda kv: (-kv[1], kv[0])):
        print(f"  {key}: {n}")
    if lat:
        print(f"latency: p50 {statistics.median(lat) * 1000:.0f} ms, p99 {lat[int(0.99 * (len(lat) - 1))] * 1000:.0f} ms, "
              f"max {lat[-1] * 1000:.0f} ms")
    survived = sum(1 for _, ok, _ in faults if ok)
    print(f"faults survived: {survived}/{len(faults)}")
    print(f"nodes acknowledged (checked against the maps before the wipe and at the end): {acked}; "
          f"nodes lost: {lost}; nodes duplicated: {dup}")
    print(f"sessions reported lost (session_lost): {sum(r.lost_sessions for r in robots)}, "
          f"{sum(r.lost_nodes_reported for r in robots)} nodes with them; robots not told of a wiped store: {unreported}")
    if hostile_windows:
        during = stats.during(hostile_windows)
        late = sum(1 for x in during if x > LATE_S)
        print(f"hostile phases: {len(hostile_windows)}; robots' answers during them (and {args.recover_s:g} s after): "
              f"{len(during)}, served late (over {LATE_S:g} s): {late}, slowest {max(during, default=0) * 1000:.0f} ms")
    print(f"requests that failed after the client's retries: {len(failures)}")
    for f in failures[:10]:
        print("  " + f)
    bad = lost or dup or survived < len(faults) or unreported or not maps_ok or any(
        k.startswith("500") for k in stats.answers)
    print("soak: FAILED" if bad else "soak: passed")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
