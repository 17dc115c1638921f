"""`scenepolicy --version` prints the package's version, the HTTP API's and the bundle's (the one
`scenepolicy serve` would serve, models/default, or `--bundle`'s), and says so in one line when that
bundle cannot be read."""

import json
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

from scenepolicy.cli import main
from scenepolicy.versions import API_VERSION

ROOT = Path(__file__).resolve().parents[1]


def versions(capsys, *argv: str) -> list[str]:
    assert main(list(argv)) == 0
    return capsys.readouterr().out.splitlines()


def test_version_of_the_package_the_api_and_the_default_bundle(capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    manifest = json.loads((ROOT / "models/default/manifest.json").read_text())
    lines = versions(capsys, "--version")
    assert lines == [f"scenepolicy {version('scenepolicy')}", f"HTTP API {API_VERSION}",
                     f"bundle {manifest['name']} {manifest['version']} (models/default)"]
    assert versions(capsys, "-V") == lines


def test_version_of_the_bundle_given(capsys, shared_bundle):
    manifest = json.loads((shared_bundle / "manifest.json").read_text())
    for argv in (["--version", "--bundle", str(shared_bundle)], ["-V", f"--bundle={shared_bundle}"]):
        assert versions(capsys, *argv)[2] == f"bundle {manifest['name']} {manifest['version']} ({shared_bundle})"


@pytest.mark.parametrize("broken", ["missing", "not_json", "no_version"])
def test_version_without_a_readable_bundle_says_so(tmp_path, broken):
    bundle = tmp_path / "bundle"
    if broken != "missing":
        bundle.mkdir()
        (bundle / "manifest.json").write_text("{" if broken == "not_json" else '{"format_version": 2, "name": "x"}')
    r = subprocess.run([sys.executable, "-m", "scenepolicy.cli", "--version", "--bundle", str(bundle)],
                       capture_output=True, text=True, cwd=tmp_path, timeout=60)
    assert r.returncode == 0 and "Traceback" not in r.stderr + r.stdout, r.stderr
    lines = r.stdout.splitlines()
    assert lines[:2] == [f"scenepolicy {version('scenepolicy')}", f"HTTP API {API_VERSION}"]
    assert len(lines) == 3 and lines[2].startswith(f"bundle: none readable at {bundle} (") and str(bundle) in lines[2][30:]


def test_version_in_a_folder_without_models(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert versions(capsys, "--version")[2].startswith("bundle: none readable at models/default (")


def test_version_refuses_other_arguments(capsys):
    assert main(["--version", "--nonsense"]) == 2
    assert "--nonsense" in capsys.readouterr().err
