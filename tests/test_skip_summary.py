"""Skips that speak: pytest runs, in a child process, on small test files written here, with the
project's skip-line plugin (tests/skip_summary.py) and tests/requires.py."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parent

SKIPPING = '''
import pytest
import requires

def test_passes():
    pass

def test_no_tool():
    requires.tool(None, "frobnicate", "apt-get install frobnicate")

def test_no_tool_again():
    requires.tool(None, "frobnicate", "apt-get install frobnicate")

def test_no_package():
    requires.module("no_such_package_here", requires.DEV_EXTRA)

@pytest.mark.skipif(True, reason="a platform this machine is not")
def test_platform():
    pass
'''


def run_pytest(tmp_path: Path, source: str, ci: bool) -> subprocess.CompletedProcess:
    (tmp_path / "test_sample.py").write_text(source)
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    env["PYTHONPATH"] = os.pathsep.join([str(TESTS), env.get("PYTHONPATH", "")])
    env["PYTEST_DISABLE_PLUGIN_AUTOLOAD"] = "1"  # the installed plugins play no part here and take seconds to load
    if ci:
        env["CI"] = "true"
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "skip_summary", "-p", "no:cacheprovider",
                           "--rootdir", str(tmp_path), str(tmp_path)], cwd=tmp_path, env=env, capture_output=True, text=True)


def test_the_last_line_counts_the_skips_by_reason(tmp_path):
    r = run_pytest(tmp_path, SKIPPING, ci=False)
    assert r.returncode == 0, r.stdout
    assert r.stdout.strip().splitlines()[-1] == (
        "skipped 4: frobnicate not installed (apt-get install frobnicate) (2), "
        "Python package no_such_package_here not installed (pip install -e '.[dev]') (1), "
        "a platform this machine is not (1)")


def test_the_last_line_says_skipped_0_when_none(tmp_path):
    r = run_pytest(tmp_path, "def test_passes():\n    pass\n", ci=False)
    assert r.returncode == 0 and r.stdout.strip().splitlines()[-1] == "skipped 0", r.stdout


def test_under_ci_a_missing_component_fails_with_its_install_hint(tmp_path):
    r = run_pytest(tmp_path, SKIPPING, ci=True)
    assert r.returncode == 1, r.stdout
    assert "3 failed, 1 passed, 1 skipped" in r.stdout
    assert "Failed: frobnicate not installed, and CI is set: apt-get install frobnicate" in r.stdout
    assert "Python package no_such_package_here not installed, and CI is set: pip install -e '.[dev]'" in r.stdout
    assert r.stdout.strip().splitlines()[-1] == "skipped 1: a platform this machine is not (1)"


def test_a_module_level_requirement_skips_the_module(tmp_path):
    r = run_pytest(tmp_path, "import requires\nrequires.module('no_such_package_here', 'pip install it')\n"
                             "def test_x():\n    pass\n", ci=False)
    assert r.returncode == 5 and r.stdout.strip().splitlines()[-1] == (  # 5: no test ran
        "skipped 1: Python package no_such_package_here not installed (pip install it) (1)"), r.stdout
