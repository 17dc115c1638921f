"""The hostile-client attacks at the service's default caps, on loopback: one `scenepolicy serve`
(memory store, default settings) and, in turn, 20,000 idle connections, 1,000 slowloris
connections (one header byte every 5 s) and 24 raw uploads that stall 1 byte short of a declared
8 MB. During each, /healthz and a well-behaved robot's node are sent every 0.2 s on fresh
connections. Prints per attack: the slowest /healthz and node while the attack's connections are
being opened and once they are open, failures, the server's RSS before and at its peak, how the
attack's connections ended, and the log lines about open files. Exit status 1 when /healthz took
1 s or more once the connections were open, a request of the robot failed, or the log has "Too
many open files".

    .venv/bin/python scripts/hostile_probe.py [--idle 20000] [--bundle DIR]
"""

from __future__ import annotations

import argparse
import os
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

HEALTHZ_BOUND_S = 1.0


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
    args = ap.parse_args(argv)
    print(f"open-files limit of this process: {raise_open_files()}", flush=True)
    work = Path(tempfile.mkdtemp(prefix="hostile-"))
    bundle = args.bundle
    if bundle is None:
        from scenepolicy.export.tiny_bundle import make_tiny_bundle

        bundle = make_tiny_bundle(work / "bundle", kind="shared_backbone", seed=8)
    ok = True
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
        time.sleep(1.0)
        ok &= watch.report(f"{args.stalled} uploads stalled 1 byte short of 8 MB", rss0,
                           f"{n408} answered 408 within {took:.0f} s; RSS after {rss_mb(pid):.0f} MB")
        log = server.log_tail(50_000_000)
    files = log.count("Too many open files")
    print(f"server log: {len(log.encode()) / 1e6:.2f} MB, {files} lines with 'Too many open files', "
          f"{log.count('Traceback')} tracebacks")
    ok &= files == 0
    print("hostile probe: passed" if ok else "hostile probe: FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
