"""The SDK is typed for its users: the distribution ships ``py.typed``, ``__all__`` is a literal
list, the SDK passes ``mypy --strict``, and an example written the way the SDK README shows
(clients/python/examples/label_nodes.py: Client and AsyncClient, label_node with typed callbacks,
the typed answers and errors, a deadline and a retry hook) passes ``mypy --strict
--disallow-any-expr`` against the installed package (no call's type is ``Any``) and runs against
a live server. Two controls prove the check has teeth: without ``py.typed`` and with a mistyped
call, mypy fails."""

from __future__ import annotations

import ast
import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import requires

import scenepolicy_client as sc

REPO = Path(__file__).resolve().parents[1]
SDK = REPO / "clients" / "python"
EXAMPLE = SDK / "examples" / "label_nodes.py"
MYPY_STRICT = ["--strict", "--disallow-any-expr", "--no-error-summary", "--hide-error-context"]


def _need_mypy() -> None:
    requires.module("mypy", requires.DEV_EXTRA)


def mypy(args: list[str], cwd: Path, pythonpath: Path | None = None) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "MYPYPATH")}
    if pythonpath is not None:  # entries of sys.path are installed packages to mypy: py.typed is needed
        env["PYTHONPATH"] = str(pythonpath)
    return subprocess.run([sys.executable, "-m", "mypy", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300)


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The SDK distribution installed (not editable) into a folder of its own, as pip installs it
    for a user: only what the package data ships is there."""
    root = tmp_path_factory.mktemp("sdk")
    src = root / "src"
    shutil.copytree(SDK, src, ignore=shutil.ignore_patterns("*.egg-info", "__pycache__", "build", "examples"))
    site = root / "site"
    cmd = [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-compile", "--disable-pip-version-check",
           "--target", str(site), str(src)]
    if importlib.util.find_spec("setuptools") is not None:
        cmd.insert(4, "--no-build-isolation")  # offline: the venv's setuptools builds it
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    return site


def test_distribution_ships_py_typed(installed):
    pkg = installed / "scenepolicy_client"
    assert (pkg / "py.typed").is_file(), sorted(p.name for p in pkg.iterdir())
    assert (Path(sc.__file__).parent / "py.typed").is_file()
    assert 'scenepolicy_client = ["py.typed"]' in (SDK / "pyproject.toml").read_text()


def test_all_is_a_literal_list_of_what_the_package_exports():
    tree = ast.parse((Path(sc.__file__)).read_text())
    values = [n.value for n in tree.body if isinstance(n, ast.Assign)
              and any(isinstance(t, ast.Name) and t.id == "__all__" for t in n.targets)]
    assert len(values) == 1 and not any(isinstance(n, ast.AugAssign) for n in tree.body)
    names = ast.literal_eval(values[0])  # a computed list (a comprehension, a sum) raises here
    assert isinstance(names, list) and names == list(sc.__all__) and len(set(names)) == len(names)
    for name in names:
        assert hasattr(sc, name), name
    imported = {a.asname or a.name for n in tree.body if isinstance(n, ast.ImportFrom) for a in n.names}
    assert imported <= set(names), imported - set(names)  # everything imported is exported
    errors = ast.parse((Path(sc.__file__).parent / "errors.py").read_text())
    for n in errors.body:
        if isinstance(n, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "__all__" for t in n.targets):
            assert set(ast.literal_eval(n.value)) <= set(names)


def test_sdk_passes_mypy_strict(tmp_path):
    _need_mypy()
    r = mypy(["--strict", "--cache-dir", str(tmp_path / "cache"), "-p", "scenepolicy_client"], cwd=SDK)
    assert r.returncode == 0, r.stdout + r.stderr


# every image form and pose form the README lists, and the models built by hand, type-check
FORMS = """
import io
from pathlib import Path

import numpy as np
from PIL import Image

from scenepolicy_client import Client, ImageLike, Pose, PoseLike

arr = np.zeros((4, 4, 3), dtype=np.uint8)
pil = Image.new("RGB", (4, 4))
images: list[ImageLike] = [b"..", bytearray(b".."), memoryview(b".."), "a.jpg", Path("a.jpg"), io.BytesIO(b".."),
                           arr, pil]
poses: list[PoseLike] = [Pose(x=1.0, y=2.0), (1.0, 2.0), (1.0, 2.0, 90.0), [1.0, 2.0], {"x": 1.0, "y": 2.0}, None]


def send(c: Client) -> None:
    with open("a.jpg", "rb") as f:
        c.node("r", f, pose=poses[0], deadline=1.0)
"""


def test_readme_style_example_is_typed_without_any(installed, tmp_path):
    _need_mypy()
    forms = tmp_path / "forms.py"
    forms.write_text(FORMS)
    r = mypy([*MYPY_STRICT, "--cache-dir", str(tmp_path / "cache"), str(EXAMPLE), str(forms)], cwd=tmp_path,
             pythonpath=installed)
    assert r.returncode == 0 and r.stdout.strip() == "", r.stdout + r.stderr


def test_the_check_fails_without_py_typed(installed, tmp_path):
    """The bug this guards against: without the marker every SDK call is Any to mypy."""
    _need_mypy()
    site = tmp_path / "site"
    shutil.copytree(installed, site)
    (site / "scenepolicy_client" / "py.typed").unlink()
    r = mypy([*MYPY_STRICT, "--cache-dir", str(tmp_path / "cache"), str(EXAMPLE)], cwd=tmp_path, pythonpath=site)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "missing library stubs or py.typed marker" in r.stdout, r.stdout


def test_the_check_fails_on_mistyped_calls(installed, tmp_path):
    _need_mypy()
    bad = tmp_path / "bad.py"
    bad.write_text(
        "from scenepolicy_client import AsyncClient, Client, Labelled, SessionLimit\n"
        "def capture() -> int:\n"
        "    return 1\n"
        "def rotate(deg: float) -> None: ...\n"
        "with Client('http://127.0.0.1:1', deadline='soon') as c:\n"  # a deadline is seconds
        "    labels: list[int] = c.labels()\n"  # list[str]
        "    node: Labelled = c.label_node('r', capture, rotate)\n"  # capture gives no image
        "    after: float = SessionLimit('full').retry_after\n"  # float | None
        "async def go(a: AsyncClient) -> None:\n"
        "    n: Labelled = a.label_node('r', capture, rotate)\n"  # not awaited
        "Client().node('r', 42)\n"  # not an image
    )
    r = mypy([*MYPY_STRICT, "--cache-dir", str(tmp_path / "cache"), str(bad)], cwd=tmp_path, pythonpath=installed)
    assert r.returncode == 1
    lines = {int(line.split(":")[1]) for line in r.stdout.splitlines() if ": error:" in line}
    assert lines == {5, 6, 7, 8, 10, 11}, r.stdout


def test_the_example_runs_against_a_live_server(server, home):
    r = subprocess.run([sys.executable, str(EXAMPLE), server.url, str(home.image_path((0, 0)))],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "ready True" in r.stdout and "ended" in r.stdout
