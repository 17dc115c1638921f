"""The image's smoke test (scripts/image_smoke.py) against a server process instead of a
container: it passes when the server serves the checkout's bundle, and fails, in one line, when
it serves another model. (`make image-test` runs it against the image.)"""

from __future__ import annotations

import io
import subprocess
import sys
from pathlib import Path

from PIL import Image

from scenepolicy.clients.local_server import free_port

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import image_smoke  # noqa: E402

BUNDLE = ROOT / "models" / "default"


def test_frames_are_real_jpegs():
    a, b = image_smoke.frame(1), image_smoke.frame(2)
    assert a[:3] == b"\xff\xd8\xff" and a != b and image_smoke.frame(1) == a
    assert Image.open(io.BytesIO(a)).size == (320, 240)


def test_smoke_passes_on_the_checkouts_bundle_and_fails_on_another(shared_bundle, serve):
    good = serve(BUNDLE)
    r = subprocess.run([sys.executable, "scripts/image_smoke.py", good.url, "--bundle", str(BUNDLE), "--nodes", "4"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    good.stop()
    assert r.returncode == 0, r.stdout + r.stderr
    assert "smoke test passed: 4 nodes" in r.stdout and r.stdout.count("same as the checkout's service") == 4

    other = serve(shared_bundle)     # a different model behind the URL
    r = subprocess.run([sys.executable, "scripts/image_smoke.py", other.url, "--bundle", str(BUNDLE), "--nodes", "2"],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 1
    err = r.stderr.strip().splitlines()
    assert err and err[-1].startswith("image_smoke.py: ") and ("from the checkout" in err[-1] or "not among" in err[-1]), r.stderr


def test_smoke_reports_an_unreachable_service():
    r = subprocess.run([sys.executable, "scripts/image_smoke.py", f"http://127.0.0.1:{free_port()}"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 1 and "cannot be reached" in r.stderr.strip().splitlines()[-1]
