"""What runs on a Jetson (JetPack 6: Ubuntu 22.04, Python 3.10) and on ROS 2 Humble (Python 3.10)
must not need 3.11: the service, the torch-free core, the SDK and the ROS 2 bridge. vermin
checks the language features, modules and members each file needs; where a 3.10 interpreter is
installed, it also compiles every file."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import requires

ROOT = Path(__file__).resolve().parents[1]
TREES = ["service", "scenepolicy", "clients/python/scenepolicy_client", "clients/ros2/scenepolicy_ros2"]


def _vermin() -> str | None:
    exe = Path(sys.executable).with_name("vermin")
    return str(exe) if exe.exists() else shutil.which("vermin")


def _run_vermin(paths: list[str], cwd: Path) -> subprocess.CompletedProcess:
    vermin = requires.tool(_vermin(), "vermin", f"part of the dev extra: {requires.DEV_EXTRA}")
    return subprocess.run([vermin, "-t=3.10-", "--violations", "--no-tips", "--eval-annotations", *paths],
                          cwd=cwd, capture_output=True, text=True)


def test_served_and_robot_side_code_needs_at_most_python_3_10():
    r = _run_vermin(TREES, ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    n = sum(1 for t in TREES for _ in (ROOT / t).rglob("*.py"))
    assert n >= 30 and f"Analyzing {n} files" in r.stdout, r.stdout


def test_vermin_catches_3_11_only_code(tmp_path):
    (tmp_path / "a.py").write_text("import tomllib\n")
    (tmp_path / "b.py").write_text("from typing import Self\n")
    (tmp_path / "c.py").write_text("try:\n    pass\nexcept* ValueError:\n    pass\n")
    r = _run_vermin(["."], tmp_path)
    assert r.returncode != 0
    assert all(f"{n}.py" in r.stdout for n in "abc"), r.stdout


def _python310() -> str | None:
    """A python3.10 that runs (a pyenv shim without 3.10 selected does not)."""
    import glob
    import os

    for exe in [shutil.which("python3.10"), *sorted(glob.glob(os.path.expanduser("~/.pyenv/versions/3.10*/bin/python3.10")))]:
        if exe and subprocess.run([exe, "-c", "import sys; assert sys.version_info[:2] == (3, 10)"],
                                  capture_output=True).returncode == 0:
            return exe
    return None


PY310 = _python310()


# A platform limit, not a missing install: .ci/run installs no python3.10 (Debian 12 packages none), so CI
# skips this one too and relies on vermin above; a machine with 3.10 (a Jetson, pyenv) runs it.
@pytest.mark.skipif(PY310 is None, reason="no python3.10 interpreter on this machine (a platform limit; CI has none "
                    "either and checks 3.10 with vermin)")
def test_python_3_10_compiles_every_file():
    files = [str(p) for t in TREES for p in sorted((ROOT / t).rglob("*.py"))]
    code = "import sys\nfor f in sys.argv[1:]:\n    compile(open(f, encoding='utf-8').read(), f, 'exec')\n"
    r = subprocess.run([PY310, "-c", code, *files], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
