"""The hostile-client attacks at the service's default caps, on loopback: one `scenepolicy serve`
(memory store, default settings) and, in turn, 20,000 idle connections, 1,000 slowloris
connections (one header byte every 5 s) and 24 raw uploads that stall 1 byte short of a declared
8 MB. During each, /healthz and a well-behaved robot's node are sent every 0.2 s on fresh
connections. Prints per attack: the slowest /healthz and node while the attack's connections are
being opened and once they are open, failures, the server's RSS before and at its peak, how the
attack's connections ended, and the log lines about open files.

Then the attacks on decode cost, memory, unread answers, uploads at the cap, descriptors and the
compute queue, each with its figure and target:

- decode bombs: 8,000-scan progressive JPEGs (two in flight, sent and hung up, again and again) and
  7 MB of empty COM markers, while a robot sends a 40x40 frame every 0.1 s: its p99 (< 100 ms);
  a bomb sent as a view of a robot with no session: its answer's time;
- the worst frame's memory: 8 robots sending 4096x4096 RGBA PNGs at once: the server's peak RSS
  (< 512 MiB, the Kubernetes limit);
- unread answers: 110 connections each pipelining four GETs of Swagger UI's 1.5 MB script with a
  4 KB receive window, on a server with ``--max-connections 100``: /healthz on new connections
  (every one 200) and the server's open files after the send timeout;
- trickling uploads: 1,010 uploads sending a byte every 5 s, reconnecting when closed, on the same
  server: /healthz on new connections (every one 200);
- descriptors: 20,000 idle connections against a server under ``ulimit -n 4096``: tracebacks and
  "Too many open files" lines in its log (none);
- the fair queue: another API key's 48 large frames in flight: a small frame's p99 (< 100 ms);
- Content-Length with chunked: answered 400 and closed, the smuggled request never answered.

Exit status 1 when /healthz took 1 s or more once the connections were open, a request of a robot
failed, the log has "Too many open files", or a figure misses its target.

    .venv/bin/python scripts/hostile_probe.py [--idle 20000] [--bundle DIR] [--only NAME,...]
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
sys.path.insert(0, str(ROOT))

from hostile_load import (IdleFlood, Slowloris, answers, close_all, closed_by_server, raise_open_files,  # noqa: E402
                          rss_mb, stalled_uploads)
from scenepolicy.clients.local_server import ServerProcess  # noqa: E402
from scenepolicy.clients.sample_images import candidates  # noqa: E402

from scenepolicy.clients.attack_frames import com_flood, large_png, many_scan_jpeg, rgba_png  # noqa: E402

HEALTHZ_BOUND_S = 1.0
P99_TARGET_MS = 100.0
MEMORY_LIMIT_MB = 512.0


def open_files(pid: int) -> int:
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return 0


class Watch(threading.Thread):
    """/healthz and one robot's node every 0.2 s on fresh connections, and the server's RSS."""

    def __init__(self, server: ServerProcess, robot: str):
        super().__init__(daemon=True)
        self.server, self.robot = server, robot
        self.stop = threading.Event()
        self.healthz: list[tuple[float, float]] = []  # (when it was sent, seconds)
        self.nodes: list[tuple[float, float]] = []
        self.steady_from = float("inf")  # when the attack's connections were all open
        self.failures: list[str] = []
        self.rss_peak = 0.0
        self.files_peak = 0  # the server's open descriptors
        self.image = candidates()[5]

    def _timed(self, fn) -> tuple[float, float] | None:
        t0 = time.perf_counter()
        try:
            r = fn()
        except httpx.HTTPError as e:
            self.failures.append(type(e).__name__)
            return None
        if r.status_code != 200:
            self.failures.append(str(r.status_code))
            return None
        return t0, time.perf_counter() - t0

    def run(self) -> None:
        url = self.server.url
        while not self.stop.wait(0.2):
            self.rss_peak = max(self.rss_peak, rss_mb(self.server.proc.pid))
            self.files_peak = max(self.files_peak, open_files(self.server.proc.pid))
            t = self._timed(lambda: httpx.get(url + "/healthz", timeout=5))
            if t is not None:
                self.healthz.append(t)
            t = self._timed(lambda: httpx.post(f"{url}/v1/robots/{self.robot}/nodes", params={"abandon_pending": "true"},
                                               content=self.image, headers={"content-type": "image/png"}, timeout=10))
            if t is not None:
                self.nodes.append(t)

    def report(self, name: str, rss0: float, ended: str) -> bool:
        """Prints the attack's line; the bound holds for /healthz once the attack's connections are open
        (while they are being opened, a request waits in the kernel's accept queue behind them)."""
        self.stop.set()
        self.join(10)

        def ms(samples, steady: bool) -> str:
            chosen = [s for t, s in samples if (t >= self.steady_from) == steady]
            return f"{len(chosen)} answered, slowest {max(chosen) * 1000:.0f} ms" if chosen else "none sent"

        print(f"{name}: /healthz while opening {ms(self.healthz, False)}, once open {ms(self.healthz, True)}; "
              f"robot nodes while opening {ms(self.nodes, False)}, once open {ms(self.nodes, True)}; "
              f"failures {len(self.failures)} {sorted(set(self.failures))}; "
              f"server RSS {rss0:.0f} MB before, peak {self.rss_peak:.0f} MB; server's open files at most "
              f"{self.files_peak}; {ended}", flush=True)
        steady = [s for t, s in self.healthz if t >= self.steady_from]
        return bool(steady) and max(steady) < HEALTHZ_BOUND_S and not self.failures


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--idle", type=int, default=20000, help="idle connections")
    ap.add_argument("--hold-s", type=float, default=15.0, help="seconds the idle connections are held")
    ap.add_argument("--slowloris", type=int, default=1000)
    ap.add_argument("--stalled", type=int, default=24)
    ap.add_argument("--bundle", help="bundle folder (default: a tiny bundle made here)")
    ap.add_argument("--only", default="", help="comma-separated: caps,bombs,memory,unread,trickle,descriptors,fair,smuggle")
    args = ap.parse_args(argv)
    only = {x for x in args.only.split(",") if x}
    print(f"open-files limit of this process: {raise_open_files()}", flush=True)
    work = Path(tempfile.mkdtemp(prefix="hostile-"))
    bundle = args.bundle
    if bundle is None:
        from scenepolicy.export.tiny_bundle import make_tiny_bundle

        bundle = make_tiny_bundle(work / "bundle", kind="shared_backbone", seed=8)
    ok = True
    for name, attack in (("bombs", decode_bombs), ("memory", worst_frame_memory), ("unread", unread_answers),
                         ("trickle", trickling_uploads), ("descriptors", descriptors), ("fair", fair_queue),
                         ("smuggle", smuggling)):
        if not only or name in only:
            ok &= attack(bundle, work)
    if only and "caps" not in only:
        print("hostile probe: passed" if ok else "hostile probe: FAILED")
        return 0 if ok else 1
    with ServerProcess(bundle, work / "logs") as server:
        pid = server.proc.pid
        limits = Path(f"/proc/{pid}/limits").read_text().splitlines()
        print("server: " + next((ln for ln in limits if ln.startswith("Max open files")), "?").strip(), flush=True)

        rss0, watch = rss_mb(pid), Watch(server, "well-behaved-1")
        watch.start()
        flood = IdleFlood(server.port, args.idle, args.hold_s).start()
        while flood.opened.value < args.idle and any(p.is_alive() for p in flood.procs):
            time.sleep(0.05)
        watch.steady_from = time.perf_counter()
        opened = flood.join(args.hold_s + 120)
        ok &= watch.report(f"{args.idle} idle connections held {args.hold_s:g} s", rss0, f"{opened} opened")

        rss0, watch = rss_mb(pid), Watch(server, "well-behaved-2")
        watch.start()
        loris = Slowloris(server.port, args.slowloris, every_s=5.0)
        watch.steady_from = time.perf_counter()
        loris.start()
        closed = closed_by_server(loris.socks, 25.0)
        loris.end()
        ok &= watch.report(f"{args.slowloris} slowloris connections (1 byte / 5 s)", rss0,
                           f"{closed} of {len(loris.socks)} closed by the server within 25 s")

        rss0, watch = rss_mb(pid), Watch(server, "well-behaved-3")
        watch.start()
        t0 = time.monotonic()
        socks = stalled_uploads(server.port, args.stalled, 8 * 1024 * 1024)
        watch.steady_from = time.perf_counter()
        got = answers(socks, 60.0)
        took = time.monotonic() - t0
        close_all(socks)
        n408 = sum(a.startswith(b"HTTP/1.1 408") for a in got)
        n503 = sum(a.startswith(b"HTTP/1.1 503") and b"bodies_over_budget" in a for a in got)
        time.sleep(1.0)
        ok &= watch.report(f"{args.stalled} uploads stalled 1 byte short of 8 MB", rss0,
                           f"{n408} answered 408 and {n503} 503 bodies_over_budget (closed to keep the bodies' budget) "
                           f"within {took:.0f} s; RSS after {rss_mb(pid):.0f} MB")
        log = server.log_tail(50_000_000)
    files = log.count("Too many open files")
    print(f"server log: {len(log.encode()) / 1e6:.2f} MB, {files} lines with 'Too many open files', "
          f"{log.count('Traceback')} tracebacks")
    ok &= files == 0
    print("hostile probe: passed" if ok else "hostile probe: FAILED")
    return 0 if ok else 1


# ---- the attacks on decode cost, memory, unread answers, the cap, descriptors and the queue ----------
SMALL = None


def _small() -> bytes:
    global SMALL
    if SMALL is None:
        SMALL = candidates()[7]
    return SMALL


def _p(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(q / 100 * (len(xs) - 1))))] if xs else float("nan")


class Robot(threading.Thread):
    """A robot sending a small frame every ``every_s`` on a kept-alive connection; its latencies (s)."""

    def __init__(self, url: str, robot: str, every_s: float = 0.1, headers: dict | None = None):
        super().__init__(daemon=True)
        self.url, self.robot, self.every_s, self.headers = url, robot, every_s, headers or {}
        self.stop = threading.Event()
        self.times: list[float] = []
        self.failures: list[str] = []

    def run(self) -> None:
        with httpx.Client(timeout=30, headers=self.headers) as c:
            while not self.stop.wait(self.every_s):
                t0 = time.perf_counter()
                try:
                    r = c.post(f"{self.url}/v1/robots/{self.robot}/nodes", params={"abandon_pending": "true"},
                               content=_small(), headers={"content-type": "image/png"})
                except httpx.HTTPError as e:
                    self.failures.append(type(e).__name__)
                    continue
                if r.status_code != 200:
                    self.failures.append(str(r.status_code))
                    continue
                self.times.append(time.perf_counter() - t0)

    def end(self) -> tuple[float, float, int]:
        self.stop.set()
        self.join(60)
        return _p(self.times, 50) * 1000, _p(self.times, 99) * 1000, len(self.times)


def decode_bombs(bundle, work: Path) -> bool:
    bomb, flood = many_scan_jpeg(8000), com_flood(7 << 20)
    with ServerProcess(bundle, work / "logs-bombs") as server:
        victim = Robot(server.url, "bomb-victim")
        victim.start()
        t_end, sent = time.monotonic() + 15, [0]

        def bomber(i: int) -> None:  # one bomb in flight: sent, hung up once it is answered or after 1 s
            while time.monotonic() < t_end:
                with socket.create_connection(("127.0.0.1", server.port), timeout=10) as s:
                    s.sendall(f"POST /v1/robots/bomber-{i}/nodes HTTP/1.1\r\nHost: x\r\nContent-Type: image/jpeg\r\n"
                              f"Content-Length: {len(bomb)}\r\n\r\n".encode() + bomb)
                    s.settimeout(1.0)
                    try:
                        s.recv(4096)
                    except OSError:
                        pass
                sent[0] += 1

        bombers = [threading.Thread(target=bomber, args=(i,)) for i in range(2)]
        for t in bombers:
            t.start()
        for t in bombers:
            t.join()
        sent = sent[0]
        p50, p99, n = victim.end()
        t0 = time.perf_counter()
        r = httpx.post(f"{server.url}/v1/robots/bomber/nodes", content=flood, headers={"content-type": "image/jpeg"}, timeout=60)
        flood_ms = (time.perf_counter() - t0) * 1000
        t0 = time.perf_counter()
        v = httpx.post(f"{server.url}/v1/robots/no-session/nodes/n1/view", content=bomb,
                       headers={"content-type": "image/jpeg"}, timeout=60)
        view_ms = (time.perf_counter() - t0) * 1000
        tracebacks = server.log_tail(5_000_000).count("Traceback")
    print(f"decode bombs: {sent} 8,000-scan JPEGs ({len(bomb) // 1024} KiB) sent and hung up, two in flight for 15 s: "
          f"another robot's 40x40 frame p50 {p50:.0f} ms, p99 {p99:.0f} ms over {n} frames (target p99 < "
          f"{P99_TARGET_MS:.0f} ms), failures {len(victim.failures)}; 7 MB COM flood answered {r.status_code} "
          f"{r.json().get('error')} in {flood_ms:.0f} ms; the bomb as a view of a robot with no session answered "
          f"{v.status_code} {v.json().get('error')} in {view_ms:.0f} ms; {tracebacks} tracebacks", flush=True)
    return p99 < P99_TARGET_MS and not victim.failures and r.status_code == 422 and v.status_code == 404 and not tracebacks


def worst_frame_memory(bundle, work: Path) -> bool:
    frame = rgba_png()
    with ServerProcess(bundle, work / "logs-memory") as server:
        pid = server.proc.pid
        rss0, peak, stop = rss_mb(pid), [0.0], threading.Event()

        def sample() -> None:
            while not stop.wait(0.02):
                peak[0] = max(peak[0], rss_mb(pid))

        threading.Thread(target=sample, daemon=True).start()
        codes = []

        def send(i: int) -> None:
            for _ in range(2):
                codes.append(httpx.post(f"{server.url}/v1/robots/rgba-{i}/nodes", content=frame, timeout=120,
                                        params={"abandon_pending": "true"}, headers={"content-type": "image/png"}).status_code)

        threads = [threading.Thread(target=send, args=(i,)) for i in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        stop.set()
        hwm = next((int(ln.split()[1]) / 1024 for ln in Path(f"/proc/{pid}/status").read_text().splitlines()
                    if ln.startswith("VmHWM:")), 0.0)
    print(f"worst frame: 8 robots x 2 4096x4096 RGBA PNGs ({len(frame) // 1024} KiB each) at once: answers "
          f"{sorted(set(codes))}; server RSS {rss0:.0f} MB before, peak {max(peak[0], hwm):.0f} MB (target < "
          f"{MEMORY_LIMIT_MB:.0f} MiB)", flush=True)
    return set(codes) == {200} and max(peak[0], hwm) < MEMORY_LIMIT_MB


def _healthz_during(url: str, seconds: float, every_s: float = 0.25) -> tuple[dict, float]:
    codes: dict = {}
    slowest = 0.0
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        t0 = time.perf_counter()
        try:
            code = str(httpx.get(url + "/healthz", timeout=5).status_code)
        except httpx.HTTPError as e:
            code = type(e).__name__
        slowest = max(slowest, time.perf_counter() - t0)
        codes[code] = codes.get(code, 0) + 1
        time.sleep(every_s)
    return codes, slowest


def unread_answers(bundle, work: Path) -> bool:
    env = {"SCENEPOLICY_MAX_CONNECTIONS": "100"}
    with ServerProcess(bundle, work / "logs-unread", env=env) as server:
        base = open_files(server.proc.pid)
        socks = []
        for _ in range(110):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            try:
                s.connect(("127.0.0.1", server.port))
                s.sendall(b"GET /docs/assets/swagger-ui-bundle.js HTTP/1.1\r\nHost: x\r\n\r\n" * 4)
                socks.append(s)
            except OSError:
                s.close()
        t0 = time.monotonic()
        first, _ = _healthz_during(server.url, 3.0)  # while the server writes their answers (busy: 503 is right)
        codes, slowest = _healthz_during(server.url, 15.0)
        time.sleep(max(0.0, t0 + 25.0 - time.monotonic()))
        files = open_files(server.proc.pid)
        close_all(socks)
    print(f"unread answers: 110 connections pipelining 4 GETs of a 1.5 MB script, 4 KB receive window, never read, "
          f"--max-connections 100: /healthz on new connections in the first 3 s {first}, then for 15 s {codes}, "
          f"slowest {slowest * 1000:.0f} ms; server's open files {base} before, {files} 25 s after (send timeout 10 s)",
          flush=True)
    return set(codes) == {"200"} and files <= base + 10


def trickling_uploads(bundle, work: Path) -> bool:
    raise_open_files()
    with ServerProcess(bundle, work / "logs-trickle") as server:
        stop = threading.Event()

        def trickle(i: int) -> None:
            while not stop.is_set():
                try:
                    s = socket.create_connection(("127.0.0.1", server.port), timeout=10)
                    s.sendall(f"POST /v1/robots/trickle-{i}/nodes HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\n"
                              f"Content-Length: 100000\r\n\r\n".encode())
                    while not stop.wait(5.0):
                        s.sendall(b"\0")
                except OSError:
                    time.sleep(0.2)  # closed by the server: reconnect
                finally:
                    try:
                        s.close()
                    except (OSError, UnboundLocalError):
                        pass

        threads = [threading.Thread(target=trickle, args=(i,), daemon=True) for i in range(1010)]
        for t in threads:
            t.start()
        time.sleep(5.0)
        codes, slowest = _healthz_during(server.url, 30.0)
        victim = Robot(server.url, "trickle-victim", every_s=0.5)
        victim.start()
        time.sleep(5.0)
        p50, p99, n = victim.end()
        stop.set()
    print(f"trickling uploads: 1,010 uploads sending a byte every 5 s, reconnecting when closed, cap 1000: /healthz "
          f"on new connections for 30 s {codes}, slowest {slowest * 1000:.0f} ms; a robot's nodes {n} answered, "
          f"failures {len(victim.failures)}", flush=True)
    return set(codes) == {"200"} and not victim.failures


def descriptors(bundle, work: Path) -> bool:
    program = ("prlimit", "--nofile=4096:4096", sys.executable, "-m", "scenepolicy.cli")
    with ServerProcess(bundle, work / "logs-fd", program=program) as server:
        limits = next((ln for ln in Path(f"/proc/{server.proc.pid}/limits").read_text().splitlines()
                       if ln.startswith("Max open files")), "?")
        flood = IdleFlood(server.port, 20000, 15.0).start()
        codes, slowest = _healthz_during(server.url, 15.0)
        opened = flood.join(120)
        log = server.log_tail(50_000_000)
    tracebacks, files = log.count("Traceback"), log.count("Too many open files")
    paused = log.count("accepting connections paused")
    print(f"descriptors: 20,000 idle connections ({opened} opened) against a server under ulimit -n 4096 "
          f"({' '.join(limits.split()[3:5])}): /healthz {codes}, slowest {slowest * 1000:.0f} ms; log: {tracebacks} "
          f"tracebacks, {files} lines 'Too many open files', {paused} summed lines of paused accepts", flush=True)
    return tracebacks == 0 and files == 0


def fair_queue(bundle, work: Path) -> bool:
    import json

    keys = work / "keys.json"
    keys.write_text(json.dumps({"fleet-key-0123456789": "*", "other-key-9876543210": "*"}))
    big = large_png()
    with ServerProcess(bundle, work / "logs-fair", env={"SCENEPOLICY_KEYS_FILE": str(keys)}) as server:
        stop = threading.Event()

        def flood(i: int) -> None:
            with httpx.Client(timeout=120, headers={"X-API-Key": "fleet-key-0123456789"}) as c:
                while not stop.is_set():
                    c.post(f"{server.url}/v1/robots/big-{i}/nodes", params={"abandon_pending": "true"}, content=big,
                           headers={"content-type": "image/png"})

        threads = [threading.Thread(target=flood, args=(i,), daemon=True) for i in range(48)]
        for t in threads:
            t.start()
        time.sleep(3.0)
        victim = Robot(server.url, "small-other-key", every_s=0.2, headers={"X-API-Key": "other-key-9876543210"})
        victim.start()
        time.sleep(20.0)
        p50, p99, n = victim.end()
        t0 = time.perf_counter()
        m = httpx.get(server.url + "/metrics", headers={"X-API-Key": "other-key-9876543210"}, timeout=30)
        metrics_ms = (time.perf_counter() - t0) * 1000
        stop.set()
        for t in threads:
            t.join(120)
    print(f"fair queue: another key's 48 4096x4096 PNGs in flight: a small frame p50 {p50:.0f} ms, p99 {p99:.0f} ms over "
          f"{n} frames (target p99 < {P99_TARGET_MS:.0f} ms), failures {len(victim.failures)}; /metrics answered "
          f"{m.status_code} in {metrics_ms:.0f} ms", flush=True)
    return p99 < P99_TARGET_MS and not victim.failures


def smuggling(bundle, work: Path) -> bool:
    with ServerProcess(bundle, work / "logs-smuggle") as server:
        with socket.create_connection(("127.0.0.1", server.port), timeout=5) as s:
            s.sendall(b"POST /v1/robots/smuggler/nodes HTTP/1.1\r\nHost: x\r\nContent-Type: image/png\r\n"
                      b"Content-Length: 5\r\nTransfer-Encoding: chunked\r\n\r\n0\r\n\r\n"
                      b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
            got = b""
            try:
                while chunk := s.recv(65536):
                    got += chunk
            except OSError:
                pass
    answers = got.count(b"HTTP/1.1 ")
    first = got.split(b"\r\n", 1)[0].decode(errors="replace")
    print(f"Content-Length with chunked: {answers} answer(s), the first {first!r}, "
          f"then the connection closed", flush=True)
    return answers == 1 and got.startswith(b"HTTP/1.1 400")


if __name__ == "__main__":
    sys.exit(main())
