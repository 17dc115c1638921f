"""`make reproduce` in its small form (1 test home, 50 paths, tuned on 1 validation home): it runs from the checkout with only the
shipped bundle and the photos, and its side-by-side table is well formed: every method and figure with
its reproduced value, the committed one and the difference, Ours' seed range, the frontier and the
mct ratio against SRM from the same run."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "scripts"))

import reproduce as R  # noqa: E402


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    from scenepolicy.data.places import places_root

    if not (places_root() / "val").is_dir():
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(f"no photos at {places_root()} and CI is set: make places5")
        pytest.skip(f"no photos at {places_root()} (make places5): make reproduce renders its homes from them")
    out = tmp_path_factory.mktemp("reproduce")
    r = subprocess.run([sys.executable, str(REPO / "scripts" / "reproduce.py"), "--homes", "1", "--val-homes", "1",
                        "--paths", "50", "--tune-paths", "50", "--timed-nodes", "20", "--out", str(out)],
                       capture_output=True, text=True, timeout=1200, cwd=REPO)
    assert r.returncode == 0, r.stderr[-3000:]
    return out, r.stdout


def _number(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


@pytest.mark.slow
def test_small_reproduction_is_well_formed(small_run):
    out, stdout = small_run
    summary = json.loads((out / "reproduce.json").read_text())
    assert summary["homes"] == 1 and summary["paths_per_home"] == 50 and summary["seed"] == 4
    assert summary["committed"] == "docs/results/density_10/results.json"
    figures = [label for _, label, _ in R.FIGURES] + ["mct ms"]
    by_method = {}
    for row in summary["rows"]:
        by_method.setdefault(row["method"], []).append(row)
    assert list(by_method) == list(R.METHODS)
    for m, rs in by_method.items():
        assert [r["figure"] for r in rs] == figures, m
        for r in rs:
            assert _number(r["reproduced"]), (m, r["figure"])
            if r["key"] in ("views_per_node", "turn_deg_per_node"):
                assert r["committed"] is None  # the committed evaluation did not count them
            else:
                assert _number(r["committed"]) and r["difference"] == pytest.approx(r["reproduced"] - r["committed"]), (m, r)
    ours = {r["key"]: r for r in by_method["ours"]}
    assert ours["acc"]["seeds_range"][0] <= ours["acc"]["seeds_mean"] <= ours["acc"]["seeds_range"][1]
    assert isinstance(ours["acc"]["within_seed_range"], bool)
    assert ours["rotations_per_node"]["reproduced"] > 0 and ours["views_per_node"]["reproduced"] > 0
    assert {r["key"]: r["reproduced"] for r in by_method["srm"]}["rotations_per_node"] == 0
    assert 0 < summary["mct_ratio"] < 2 and 0 < summary["committed_mct_ratio"] < 1
    assert len(summary["frontier"]) == 13 and all(_number(f["reproduced"]["acc"]) and f["committed"] for f in summary["frontier"])
    assert summary["wall_s"] > 0 and summary["load_start"]
    # the printed table is the written one: a header, one line per method and figure, the ratio
    text = (out / "reproduce.md").read_text()
    assert text.strip() in stdout
    assert "| method | figure | reproduced | committed | difference |" in text
    assert sum(line.startswith("| SRM (initial view) |") for line in text.splitlines()) == len(figures)
    assert "mct Ours / SRM (this run):" in text and "Left out:" in text
    assert (out / "eval" / "results.json").is_file()
