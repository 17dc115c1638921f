"""Prints the numbers RELIABILITY.md quotes: time and peak memory of the image paths that used to
amplify (4096x1 PNG, 4096x4096 16-bit PNG, 16 of those at once through the service), and the
bytes written to Redis per node and the time per node request as a robot's map grows to 5,000 nodes.

    .venv/bin/python scripts/reliability_report.py   (starts its own redis-server on loopback)
"""

from __future__ import annotations

import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from peak_memory import measure  # noqa: E402

from scenepolicy.clients.local_server import RedisServer, redis_binary  # noqa: E402
from scenepolicy.clients.sample_images import candidates, png_bytes  # noqa: E402


def main() -> int:
    import redis
    from fastapi.testclient import TestClient

    from scenepolicy.export.tiny_bundle import make_tiny_bundle
    from scenepolicy.service.app import create_app
    from scenepolicy.service.settings import Settings

    work = Path(tempfile.mkdtemp(prefix="relreport-"))
    bundle = make_tiny_bundle(work / "b", kind="shared_backbone", seed=8)
    wide = png_bytes(Image.new("RGB", (4096, 1), (200, 10, 10)))
    deep = png_bytes(Image.fromarray(np.full((4096, 4096), 40000, np.uint16)))
    with TestClient(create_app(Settings(bundle=bundle))) as c:
        def send(robot, data):
            return c.post("/v1/node", params={"robot_id": robot}, content=data, headers={"content-type": "image/png"})

        send("warm", candidates(n_noise=1)[0])
        r, t, mib = measure(send, "wide", wide)
        print(f"4096x1 PNG ({len(wide)} bytes): HTTP {r.status_code}, {t * 1000:.0f} ms, peak +{mib:.0f} MiB")
        r, t, mib = measure(send, "deep", deep)
        print(f"4096x4096 16-bit PNG ({len(deep)} bytes): HTTP {r.status_code}, {t * 1000:.0f} ms, peak +{mib:.0f} MiB")

        def sixteen():
            with ThreadPoolExecutor(16) as ex:
                return list(ex.map(lambda i: send(f"deep{i}", deep).status_code, range(16)))
        codes, t, mib = measure(sixteen)
        print(f"16 of those at once: HTTP {sorted(set(codes))}, {t:.1f} s, peak +{mib:.0f} MiB")
    if redis_binary() is None:
        print("redis-server not installed: map growth not measured")
        return 0
    rs = RedisServer(work).start()
    try:
        rc = redis.Redis.from_url(rs.url)
        images = candidates(n_noise=6)
        with TestClient(create_app(Settings(bundle=bundle, store=rs.url, max_map_nodes=5000))) as c:
            core = c.app.state.core
            n = 0
            print("map size | bytes sent to Redis per node | ms per node request (median; tiny model)")
            for target in (100, 1000, 2500, 5000):
                while n < target - 20:
                    core.node("grow", images[n % len(images)], f"g{n}", None, False, True)
                    n += 1
                before = int(rc.info("stats")["total_net_input_bytes"])
                took = []
                for _ in range(20):
                    t0 = time.perf_counter()
                    core.node("grow", images[n % len(images)], f"g{n}", None, False, True)
                    took.append((time.perf_counter() - t0) * 1000)
                    n += 1
                per = (int(rc.info("stats")["total_net_input_bytes"]) - before) / 20
                print(f"{n:8d} | {per:28.0f} | {np.median(took):.1f}")
    finally:
        rs.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
