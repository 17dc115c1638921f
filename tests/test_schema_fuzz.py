"""Schemathesis (``st run``) against the app's own OpenAPI schema, over real HTTP (``scenepolicy
serve`` on a free loopback port): every route, every built-in check (``--checks all``), all four
phases (examples, coverage, fuzzing, stateful), positive and negative data; once without API keys
(the schema declares them optional) and once with a keys file (the schema requires them, so
``ignored_auth`` checks that every route refuses a request without one). 0 failures expected.
Settings: tests/schemathesis.toml; image strategies: tests/schemathesis_hooks.py. ``st`` runs in
a temporary folder, so its state (.schemathesis, .hypothesis) never lands in the checkout."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

import requires

requires.module("schemathesis", requires.DEV_EXTRA)
TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
ST = shutil.which("st", path=str(Path(sys.executable).parent)) or shutil.which("st")


def run_st(url: str, work: Path, seed: int, examples: int, *extra: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, SCHEMATHESIS_HOOKS="schemathesis_hooks",
               PYTHONPATH=str(TESTS) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    # every check but ST302 (a resource "just created" by a node request not found by the next
    # call): the inferred links carry the node id only, while the robot id of the follow-up request
    # is drawn anew, so it often names another robot, for which 404 is the right answer. Views and
    # maps of a robot's own nodes are covered by test_reliability.py and the session state machine.
    cmd = [ST, "--config-file", str(TESTS / "schemathesis.toml"), "run", f"{url}/openapi.json", "--checks", "all",
           "--exclude-checks", "ensure_resource_availability",
           "-n", str(examples), "--seed", str(seed), "--no-color", "--request-timeout", "20", *extra]
    return subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True, timeout=600)


def files_written_since(start: float) -> list[str]:
    """Files of the checkout (but its virtual environment and git's own) changed after ``start``."""
    skip = {".venv", ".git", "__pycache__", ".pytest_cache"}
    return [str(p.relative_to(ROOT)) for p in ROOT.rglob("*")
            if not skip & set(p.relative_to(ROOT).parts) and p.is_file() and p.stat().st_mtime > start]


def summary(out: str) -> str:
    lines = [ln for ln in out.splitlines() if ln.strip()]
    return "\n".join(lines[-12:])


@pytest.mark.parametrize("auth", [False, True], ids=["no-keys", "keys"])
def test_schemathesis_all_checks_zero_failures(shared_bundle, tmp_path, auth, serve):
    assert ST, "schemathesis CLI (st) not installed: pip install -e '.[dev]'"
    env, extra = {"SCENEPOLICY_MAX_SESSIONS": "1000000"}, []
    if auth:
        keys = tmp_path / "keys.json"
        keys.write_text(json.dumps({"fuzz-key-123456": "*", "narrow-key-654321": ["only-this"]}))
        env["SCENEPOLICY_KEYS_FILE"] = str(keys)
        extra = ["-H", "X-API-Key: fuzz-key-123456"]
    server = serve(shared_bundle, env=env)
    work = tmp_path / "st"
    work.mkdir()
    start = time.time()
    res = run_st(server.url, work, 7, 40, *extra)
    log = server.log_tail(20000)
    out = res.stdout + res.stderr
    assert res.returncode == 0, out[-6000:]
    m = re.search(r"(\d+) generated, (\d+) passed", out)
    assert m and int(m.group(1)) > 300 and m.group(1) == m.group(2), summary(out)
    assert "failure" not in out.split("SUMMARY")[-1].lower(), summary(out)
    assert "Traceback" not in log, log[-3000:]
    assert files_written_since(start) == []
