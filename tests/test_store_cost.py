"""bench/store_cost.py in short form on one Redis and on a local cluster: JSON alone on stdout,
every request kind counted, MONITOR's totals equal to INFO commandstats, the plan's rows derived
from the run's own figures; a missing bundle is one line."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import requires
from conftest import REDIS_HOW, need_redis_binary

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


def store_cost(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(REPO / "bench" / "store_cost.py"), *args], capture_output=True, text=True,
                          cwd=REPO, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})


@pytest.mark.parametrize("store", ["redis", "cluster"])
def test_store_cost_counts_every_request_kind_and_plans(store):
    need_redis_binary()
    requires.tool(shutil.which("redis-cli"), "redis-cli", REDIS_HOW)
    requires.places("val")
    proc = store_cost("--store", store, "--robots", "2", "--nodes", "3", "--plan", "--json")
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(proc.stdout)
    p1, p2 = res["pass1"], res["pass2"]
    assert res["primaries"] == (3 if store == "cluster" else 1) and set(res["statuses"]) == {"200"}
    assert p1["per_kind"]["first node"]["requests"] == 2 and p1["per_kind"]["map"]["requests"] == 2
    assert p1["per_kind"]["node"]["requests"] == 4 and p1["labelled_nodes"] == 6
    assert abs(p1["commands"] - p1["commandstats_total"]) <= 5, p1
    assert all(row["per_request"] > 0 for kind, row in p1["per_kind"].items() if row["requests"])
    assert p2["nodes_per_s_per_primary_core"] > 0 and p2["aof_bytes_per_node"] > 0
    first, last = res["plan"][0], res["plan"][-1]
    assert (first["robots"], last["robots"]) == (10_000, 1_000_000) and last["nodes_per_s"] == 500_000
    assert last["shards"] == max(3, last["shards_by_cpu"], last["shards_by_memory"])
    assert last["service_cores"] == -(-500_000 // res["plan_inputs"]["service_nodes_per_core"])


def test_a_missing_bundle_is_one_line(tmp_path):
    proc = store_cost("--bundle", str(tmp_path / "no-bundle"))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("bench/store_cost.py: no bundle at "), lines
