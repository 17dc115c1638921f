"""Commands write only where they are told (``--out``) or under ``runs/`` (git-ignored; its
``runs/cache/`` holds rendered homes and per-view arrays), never into the folder they are run from: a clone's tree stays clean.

``sim paths`` runs for real in an empty working folder; every command of the CLI, ``scripts/`` and
``bench/`` is read (its argument parser and its functions' parameters) for default output paths."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

from avd_fixture import write_avd_folder

ROOT = Path(__file__).resolve().parents[1]
# the folders a command may write into unasked: both git-ignored at the root (.gitignore)
UNASKED_OK = ("runs/",)
# options and parameters that name something a command writes
OUTPUT_OPTIONS = {"--out", "--cache", "--cache-dir", "--log-dir", "--picture", "--keep", "--work", "--trt-cache-dir"}
OUTPUT_PARAMETERS = {"out", "out_dir", "png", "render_path", "cache_dir", "log_dir"}
SOURCES = ["scenepolicy", "sim", "training", "export", "service", "clients", "scripts", "bench"]


def files_under(folder: Path) -> set[str]:
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()}


def scenepolicy(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1", MPLBACKEND="Agg")
    return subprocess.run([sys.executable, "-m", "scenepolicy.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def home(tmp_path_factory) -> Path:
    return write_avd_folder(tmp_path_factory.mktemp("homes") / "Home_001_1")


def test_sim_paths_writes_under_runs_by_default(home, tmp_path):
    work = tmp_path / "clone"
    work.mkdir()
    r = scenepolicy("sim", "paths", "--data", str(home), "--paths", "20", cwd=work)
    assert r.returncode == 0, r.stderr
    written = files_under(work)
    assert written, "sim paths wrote no picture"
    assert all(f.startswith("runs/") for f in written), written
    assert f"saved {sorted(written)[0]}" in r.stdout


def test_sim_paths_writes_only_under_its_out(home, tmp_path):
    work, out = tmp_path / "clone", tmp_path / "elsewhere" / "stats.png"
    work.mkdir()
    r = scenepolicy("sim", "paths", "--data", str(home), "--paths", "20", "--out", str(out), cwd=work)
    assert r.returncode == 0, r.stderr
    assert files_under(work) == set()
    assert files_under(tmp_path / "elsewhere") == {"stats.png"}


def _string(node: ast.expr | None) -> str | None:
    return node.value if isinstance(node, ast.Constant) and isinstance(node.value, str) else None


def output_defaults(path: Path):
    """(where, default) of every output option's and output parameter's string default in a file."""
    tree = ast.parse(path.read_text(), str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "add_argument":
            names = {_string(a) for a in node.args}
            if names & OUTPUT_OPTIONS:
                for kw in node.keywords:
                    default = _string(kw.value) if kw.arg == "default" else None
                    if default is not None:
                        yield f"{path.relative_to(ROOT)}:{node.lineno} {sorted(n for n in names if n)}", default
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            args = node.args.args + node.args.kwonlyargs
            defaults = [None] * (len(node.args.args) - len(node.args.defaults)) + node.args.defaults + node.args.kw_defaults
            for arg, default in zip(args, defaults):
                if arg.arg in OUTPUT_PARAMETERS and _string(default) is not None:
                    yield f"{path.relative_to(ROOT)}:{node.lineno} {node.name}({arg.arg})", _string(default)


def test_every_default_output_path_is_under_runs():
    found, outside = [], []
    for folder in SOURCES:
        for path in sorted((ROOT / folder).rglob("*.py")):
            for where, default in output_defaults(path):
                found.append(where)
                if not default.startswith(UNASKED_OK):
                    outside.append(f"{where}: default {default!r}")
    assert len(found) >= 10, found  # the scan sees the commands' output options
    assert not outside, "\n".join(outside)
