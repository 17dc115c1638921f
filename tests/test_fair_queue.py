"""One fair queue in front of the compute, against a real ``scenepolicy serve`` with two API keys:
48 large frames of one key in flight (more than anyio's 40 worker threads) leave the other key's
small frames and the side routes (/metrics, a map, /healthz) answered within a second, since frame
requests wait on the event loop (``fairshare.FairQueue``) and only those with a place hold a
thread. The open-loop figures are bench/service_load.py's (BENCHMARKS.md)."""

from __future__ import annotations

import json
import statistics
import threading
import time

import httpx

from scenepolicy.clients.sample_images import candidates
from test_hostile_clients import _large_png

IMAGE = candidates()[7]
FLEET, OTHER = "fleet-key-0123456789", "other-key-9876543210"
BOUND_S = 1.0


def test_another_keys_large_frames_in_flight_leave_small_frames_and_side_routes_served(shared_bundle, serve, tmp_path):
    keys = tmp_path / "keys.json"
    keys.write_text(json.dumps({FLEET: "*", OTHER: "*"}))
    server = serve(shared_bundle, env={"SCENEPOLICY_KEYS_FILE": str(keys)})
    big = _large_png()
    stop = threading.Event()
    started = threading.Barrier(49)

    def flood(i: int) -> None:
        with httpx.Client(timeout=120, headers={"X-API-Key": FLEET}) as c:
            started.wait()
            while not stop.is_set():
                c.post(f"{server.url}/v1/robots/big-{i}/nodes", params={"abandon_pending": "true"}, content=big,
                       headers={"content-type": "image/png"})

    threads = [threading.Thread(target=flood, args=(i,), daemon=True) for i in range(48)]
    for t in threads:
        t.start()
    small, side = [], []
    try:
        started.wait()
        time.sleep(3.0)  # 48 large frames in flight
        with httpx.Client(timeout=30, headers={"X-API-Key": OTHER}) as c:
            for k in range(10):
                t0 = time.perf_counter()
                r = c.post(f"{server.url}/v1/robots/small-victim/nodes", params={"abandon_pending": "true"},
                           content=IMAGE, headers={"content-type": "image/png"})
                small.append(time.perf_counter() - t0)
                assert r.status_code == 200, r.text
                for path in ("/metrics", "/v1/robots/small-victim/map", "/healthz"):
                    t0 = time.perf_counter()
                    assert c.get(server.url + path).status_code == 200, path
                    side.append(time.perf_counter() - t0)
        waiting = [ln for ln in httpx.get(server.url + "/metrics", headers={"X-API-Key": OTHER}).text.splitlines()
                   if ln.startswith('scenepolicy_slots_waiting{slots="frames"}')]
    finally:
        stop.set()
        for t in threads:
            t.join(120)
    print(f"small frames: median {statistics.median(small) * 1000:.0f} ms, slowest {max(small) * 1000:.0f} ms; "
          f"side routes: slowest {max(side) * 1000:.0f} ms")
    assert statistics.median(small) < BOUND_S, small
    assert max(side) < BOUND_S, side
    assert waiting and float(waiting[0].split()[-1]) > 0, waiting  # the large frames queued on the event loop
