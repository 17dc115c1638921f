"""Smoke test of a running service (the container of scripts/image_test.sh):

    python scripts/image_smoke.py http://127.0.0.1:PORT --bundle models/default

Posts two paths of real JPEG frames (rendered here: a room-like picture per node, a turned view
when the service asks to rotate) and checks every answer: its form (decision, angle, label among
the bundle's labels, probabilities summing to 1, Q values), and that it equals the answer of the
same bundle served in-process from this checkout (same decision, label, and Q values and
probabilities within 1e-4, or --tolerance for an image on another onnxruntime build: its kernels,
int8 ones above all, round differently), so the image serves the model of the checkout. Then reads the map,
and checks that /docs and /redoc load their scripts from the service itself (no other host).
Prints one line per node and exits 1 with a one-line reason on the first mismatch.
"""

from __future__ import annotations

import argparse
import io
import json
import statistics
import sys
import time
import urllib.error
import urllib.request
import uuid
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

TOL = 1e-4      # the same onnxruntime release as the checkout's


def frame(seed: int, size: tuple[int, int] = (320, 240)) -> bytes:
    """A JPEG of a room-like scene: floor, wall, a door, furniture boxes, a framed picture."""
    rng = np.random.default_rng(seed)
    w, h = size
    img = Image.new("RGB", size, tuple(int(v) for v in rng.integers(120, 230, 3)))
    d = ImageDraw.Draw(img)
    horizon = int(h * rng.uniform(0.55, 0.7))
    d.rectangle([0, horizon, w, h], fill=tuple(int(v) for v in rng.integers(40, 160, 3)))
    for _ in range(int(rng.integers(2, 5))):
        x0 = int(rng.integers(0, w - 60)); bw = int(rng.integers(30, 120)); bh = int(rng.integers(20, 90))
        d.rectangle([x0, horizon - bh // 2, x0 + bw, horizon + bh // 2], fill=tuple(int(v) for v in rng.integers(0, 255, 3)))
    x0 = int(rng.integers(0, w - 70))
    d.rectangle([x0, int(h * 0.15), x0 + 60, horizon], outline=(60, 40, 20), width=4)
    noise = rng.normal(0, 6, (h, w, 3))
    arr = np.clip(np.asarray(img, np.float32) + noise, 0, 255).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(arr).save(buf, format="JPEG", quality=90)
    return buf.getvalue()


def _multipart(fields: dict[str, str], image: bytes) -> tuple[bytes, str]:
    boundary = uuid.uuid4().hex
    parts = []
    for k, v in fields.items():
        parts.append(f'--{boundary}\r\nContent-Disposition: form-data; name="{k}"\r\n\r\n{v}\r\n'.encode())
    parts.append(f'--{boundary}\r\nContent-Disposition: form-data; name="image"; filename="view.jpg"\r\n'
                 "Content-Type: image/jpeg\r\n\r\n".encode() + image + b"\r\n")
    parts.append(f"--{boundary}--\r\n".encode())
    return b"".join(parts), f"multipart/form-data; boundary={boundary}"


class Remote:
    def __init__(self, url: str):
        self.url = url.rstrip("/")

    def request(self, method: str, path: str, fields: dict | None = None, image: bytes | None = None) -> tuple[int, dict]:
        data, headers = None, {}
        if image is not None:
            data, ctype = _multipart(fields or {}, image)
            headers["Content-Type"] = ctype
        req = urllib.request.Request(self.url + path, data=data, method=method, headers=headers)
        try:
            with urllib.request.urlopen(req, timeout=60) as r:
                return r.status, json.loads(r.read())
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read() or b"{}")


class Local:
    """The same bundle served in-process (FastAPI's test client), the reference answers."""

    def __init__(self, bundle: Path):
        import warnings

        with warnings.catch_warnings():  # starlette's note on its httpx-based test client
            warnings.simplefilter("ignore")
            from fastapi.testclient import TestClient

        from scenepolicy.service.app import create_app
        from scenepolicy.service.settings import Settings

        self.client = TestClient(create_app(Settings(bundle=bundle, threads=1)))

    def request(self, method: str, path: str, fields: dict | None = None, image: bytes | None = None) -> tuple[int, dict]:
        files = {"image": ("view.jpg", image, "image/jpeg")} if image is not None else None
        r = self.client.request(method, path, data=fields, files=files)
        return r.status_code, r.json()


def _check_form(ans: dict, labels: list[str], where: str) -> None:
    if ans.get("decision") not in ("inherit", "recognize", "rotate"):
        raise AssertionError(f"{where}: decision {ans.get('decision')!r}")
    if ans["decision"] == "rotate" and ans.get("angle_deg") not in (-60, -30, 30, 60):
        raise AssertionError(f"{where}: rotate by {ans.get('angle_deg')!r} degrees")
    if ans.get("status") == "awaiting_view":
        if ans["decision"] != "rotate":
            raise AssertionError(f"{where}: awaiting a view after {ans['decision']!r}")
        return
    if ans.get("status") != "done":
        raise AssertionError(f"{where}: status {ans.get('status')!r}")
    if ans.get("label") not in labels:
        raise AssertionError(f"{where}: label {ans.get('label')!r} not among {labels}")
    probs = ans.get("probs") or {}
    total = sum(probs.values()) if isinstance(probs, dict) else sum(probs)
    if abs(total - 1.0) > 1e-3:
        raise AssertionError(f"{where}: probabilities sum to {total}")
    if not (0.0 <= float(ans.get("score", -1)) <= 1.0):
        raise AssertionError(f"{where}: score {ans.get('score')!r}")


def _same(a: dict, b: dict, where: str, tol: float) -> float:
    """Raises on a difference; returns the largest difference of Q values and probabilities."""
    largest = 0.0
    for key in ("decision", "angle_deg", "label", "recognized", "index"):
        if a.get(key) != b.get(key):
            raise AssertionError(f"{where}: {key} is {a.get(key)!r} in the image, {b.get(key)!r} from the checkout")
    for key in ("q", "probs"):
        va, vb = a.get(key), b.get(key)
        if isinstance(va, dict):
            va, vb = [va[k] for k in sorted(va)], [vb[k] for k in sorted(vb)]
        if (va is None) != (vb is None):
            raise AssertionError(f"{where}: {key} is {va} in the image, {vb} from the checkout")
        if va is not None:
            diff = float(np.max(np.abs(np.subtract(va, vb))))
            if diff > tol:
                raise AssertionError(f"{where}: {key} differs from the checkout's by {diff:.2g} (> {tol:g}): {va} vs {vb}")
            largest = max(largest, diff)
    return largest


def _docs_offline(url: str) -> None:
    """The documentation pages and every file they load, from the service alone."""
    import re

    for page in ("/docs", "/redoc"):
        with urllib.request.urlopen(url.rstrip("/") + page, timeout=30) as r:
            html = r.read().decode()
        if "://" in html:
            raise AssertionError(f"GET {page} references another host: {html[html.index('://') - 30:][:80]!r}")
        refs = re.findall(r"""(?:src|href)=["'](/[^"']+)["']""", html)
        if not any(ref.endswith(".js") for ref in refs):
            raise AssertionError(f"GET {page} loads no script of its own (refs {refs})")
        for ref in refs:
            with urllib.request.urlopen(url.rstrip("/") + ref, timeout=30) as r:
                if r.status != 200 or len(r.read()) < 1000:
                    raise AssertionError(f"GET {ref} (for {page}) answered {r.status}")
    print("documentation pages: /docs and /redoc served with their own scripts")


def run(url: str, bundle: Path, nodes: int = 6, tol: float = TOL) -> int:
    remote, local = Remote(url), Local(bundle)
    status, info = remote.request("GET", "/v1/labels")
    if status != 200:
        raise AssertionError(f"GET /v1/labels answered {status}: {info}")
    labels = info["labels"]
    robot = "image-smoke"
    decisions, round_trips_ms, largest = [], [], 0.0
    for i in range(nodes):
        fields = {"robot_id": robot, "node_id": f"n{i}", "new_path": "true" if i in (0, nodes // 2) else "false"}
        img = frame(100 + i // 2)   # pairs of equal frames: a path that stays in a room now and then
        answers = []
        for side in (remote, local):
            t0 = time.perf_counter()
            st, ans = side.request("POST", "/v1/node", fields, img)
            if side is remote:
                round_trips_ms.append((time.perf_counter() - t0) * 1e3)
            if st != 200:
                raise AssertionError(f"POST /v1/node (node {i}) answered {st}: {ans}")
            if ans["decision"] == "rotate":
                st, ans2 = side.request("POST", f"/v1/node/n{i}/view", {"robot_id": robot}, frame(1000 + i))
                if st != 200:
                    raise AssertionError(f"POST /v1/node/n{i}/view answered {st}: {ans2}")
                answers.append((ans, ans2))
            else:
                answers.append((ans, None))
        (r1, r2), (l1, l2) = answers
        _check_form(r1, labels, f"node {i}")
        largest = max(largest, _same(r1, l1, f"node {i}", tol))
        if r2 is not None:
            _check_form(r2, labels, f"node {i} view")
            largest = max(largest, _same(r2, l2, f"node {i} view", tol))
        final = r2 or r1
        decisions.append(r1["decision"])
        print(f"node {i}: {r1['decision']}{' %+d' % r1['angle_deg'] if r1['decision'] == 'rotate' else ''} -> "
              f"{final['label']} ({final['score']:.3f}); same as the checkout's service")
    if decisions[0] == "inherit" or decisions[nodes // 2] == "inherit":
        raise AssertionError("the first node of a path inherited")
    st, m = remote.request("GET", f"/v1/robots/{robot}/map")
    if st != 200 or len(m.get("nodes", [])) != nodes:
        raise AssertionError(f"GET map answered {st} with {len(m.get('nodes', []))} nodes, expected {nodes}")
    _docs_offline(url)
    print(f"largest difference of Q values and probabilities from the checkout's: {largest:.2g} (tolerance {tol:g})")
    print(f"latency of POST /v1/node (round trip from this machine): median {statistics.median(round_trips_ms):.0f} ms, "
          f"max {max(round_trips_ms):.0f} ms over {nodes} nodes")
    print(f"smoke test passed: {nodes} nodes ({', '.join(decisions)}), map of {nodes} nodes")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("url")
    ap.add_argument("--bundle", type=Path, default=Path("models/default"))
    ap.add_argument("--nodes", type=int, default=6)
    ap.add_argument("--tolerance", type=float, default=TOL,
                    help=f"largest difference of Q values and probabilities (default {TOL:g}: the checkout's onnxruntime)")
    args = ap.parse_args()
    try:
        return run(args.url, args.bundle, args.nodes, args.tolerance)
    except AssertionError as e:
        print(f"image_smoke.py: {e}", file=sys.stderr)
        return 1
    except (urllib.error.URLError, OSError) as e:
        print(f"image_smoke.py: {args.url} cannot be reached ({e})", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
