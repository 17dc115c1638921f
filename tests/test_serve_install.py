"""The serving install: ``pip install '.[serve]'`` from the checkout, in a fresh virtual environment,
installs the service without torch; ``scenepolicy serve`` in it serves a bundle (the README's
"Serving install"). Commands that need what it leaves out say so in one line.

The slow test copies the checkout's sources to a temporary folder first, so pip's build files
never land in the checkout, and installs from the package index pip is configured with."""

from __future__ import annotations

import io
import os
import shutil
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest
from PIL import Image

from scenepolicy.clients.local_server import ServerProcess

ROOT = Path(__file__).resolve().parents[1]
# what pip needs to build the project (setup.py maps the folders present): the package folders and
# the metadata; bundles, docs, tests and local outputs stay behind
SOURCES = ("pyproject.toml", "setup.py", "README.md", "scenepolicy", "sim", "training", "export", "service", "clients")
BUILD_LEFTOVERS = shutil.ignore_patterns("__pycache__", "*.egg-info", "build", "python", "ros2")
INSTALL_TIMEOUT_S = 170


def one_line_missing_package(r: subprocess.CompletedProcess, package: str) -> None:
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    err = r.stderr.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    assert repr(package) in err and "scenepolicy[train]" in err, err


def test_a_command_needing_a_missing_package_says_so_in_one_line():
    """As on a serving install: torch absent (None in sys.modules makes its import fail)."""
    code = "import sys; sys.modules['torch'] = None; from scenepolicy.cli import main; sys.exit(main(sys.argv[1:]))"
    for argv in (["train", "--help"], ["train", "policy", "--help"]):
        r = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=120,
                           env=dict(os.environ, OMP_NUM_THREADS="1"))
        one_line_missing_package(r, "torch")


def png(seed: int) -> bytes:
    buf = io.BytesIO()
    Image.fromarray((np.random.default_rng(seed).random((48, 48, 3)) * 255).astype(np.uint8)).save(buf, "PNG")
    return buf.getvalue()


@pytest.mark.slow
def test_serve_extra_installs_the_service_without_torch(shared_bundle, tmp_path, monkeypatch):
    monkeypatch.delenv("PYTHONPATH", raising=False)  # the new environment must not see the checkout
    src = tmp_path / "src"
    src.mkdir()
    for name in SOURCES:
        path = ROOT / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=BUILD_LEFTOVERS)
        else:
            shutil.copy2(path, src / name)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    python, scenepolicy = venv / "bin" / "python", venv / "bin" / "scenepolicy"
    r = subprocess.run([str(python), "-m", "pip", "install", "-q", f"{src}[serve]"], capture_output=True, text=True,
                       timeout=INSTALL_TIMEOUT_S, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]

    def run(*argv: str) -> subprocess.CompletedProcess:
        return subprocess.run([str(python), "-I", *argv], capture_output=True, text=True, timeout=120, cwd=tmp_path)

    r = run("-c", "import torch")
    assert r.returncode == 1 and "No module named 'torch'" in r.stderr, r.stderr
    r = run("-c", "import scenepolicy, scenepolicy.service.app, onnxruntime; print(scenepolicy.__file__)")
    assert r.returncode == 0, r.stderr
    assert Path(r.stdout.strip()).is_relative_to(venv), r.stdout  # the install's, not the checkout's
    one_line_missing_package(subprocess.run([str(scenepolicy), "train", "--help"], capture_output=True, text=True,
                                            timeout=60, cwd=tmp_path), "torch")

    with ServerProcess(shared_bundle, tmp_path / "logs", program=(str(scenepolicy),)) as server:
        assert httpx.get(server.url + "/healthz").json() == {"status": "ok"}
        answer = httpx.post(server.url + "/v1/node", params={"robot_id": "robot-1"},
                            files={"image": ("view.png", png(0), "image/png")}).json()
        assert answer["robot_id"] == "robot-1" and answer["node_id"] and answer["decision"] in ("inherit", "rotate")
        assert answer["bundle"]["name"] == "tiny"
        page = httpx.get(server.url + "/ui")  # the fleet page's files are package data
        assert page.status_code == 200 and "scenepolicy fleet" in page.text and "<!--SCRIPT-->" not in page.text
