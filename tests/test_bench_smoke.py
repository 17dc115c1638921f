"""Short forms of every script in bench/: each runs as a subprocess with tiny arguments on the shipped
bundle and one tiny generated home (bench/default_homes.py's TINY_HOMES, rendered once into
cache/homes and reused), and its output is checked for form: valid JSON with the keys the
benchmark reports. Errors come out as one line naming the script, never a traceback."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from scenepolicy.clients.local_server import redis_binary
from scenepolicy.errors import UserError

REPO = Path(__file__).resolve().parents[1]
BUNDLE = REPO / "models" / "default"
sys.path.insert(0, str(REPO / "bench"))

import default_homes  # noqa: E402

pytestmark = pytest.mark.slow
CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")


def bench(script: str, *args: str, env: dict[str, str] | None = None, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(REPO / "bench" / script), *args], capture_output=True, text=True,
                          cwd=REPO, timeout=timeout, env={**os.environ, "OMP_NUM_THREADS": "1", **(env or {})})


def json_out(proc: subprocess.CompletedProcess) -> dict:
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout)  # stdout is the JSON alone


@pytest.fixture(scope="module")
def tiny_homes() -> Path:
    from scenepolicy.sim.cached_homes import cached_homes

    try:
        return cached_homes(default_homes.TINY_HOMES)
    except UserError as e:
        if CI:
            pytest.fail(f"CI is set and the benchmarks' home needs the places5 photos: {e}")
        pytest.skip(str(e))


def test_default_homes_are_the_pipelines_when_present_else_generated(tiny_homes, tmp_path, capsys):
    pipeline = tmp_path / "test_d10"
    picked = default_homes.bench_homes(None, "bench/x.py", pipeline=pipeline, spec=default_homes.TINY_HOMES)
    assert picked.folder == tiny_homes and picked.cache == default_homes.GENERATED_CACHE
    said = capsys.readouterr().err.strip().splitlines()
    assert len(said) == 1 and said[0].startswith("bench/x.py: no ") and "generated home" in said[0]

    pipeline.mkdir()
    picked = default_homes.bench_homes(None, "bench/x.py", pipeline=pipeline, spec=default_homes.TINY_HOMES)
    assert (picked.folder, picked.cache) == (pipeline, default_homes.PIPELINE_CACHE)
    assert capsys.readouterr().err == ""
    other = default_homes.bench_homes(tiny_homes, "bench/x.py", pipeline=pipeline)
    assert (other.folder, other.cache) == (tiny_homes, default_homes.GENERATED_CACHE)


def test_node_cost_prints_its_json_alone(tiny_homes, tmp_path):
    out = tmp_path / "node_cost.json"
    rep = json_out(bench("node_cost.py", "--homes", str(tiny_homes), "--paths", "3", "--frames", "4", "--out", str(out), "--json"))
    assert rep == json.loads(out.read_text())
    for key in ("srm_ms_per_node", "default_ms_per_node", "faithful_ms_per_node", "default_over_srm", "runs_per_node",
                "decisions_per_node", "stages_ms", "per_node_ms", "gate_and_policy_share_of_srm"):
        assert key in rep, key
    assert rep["srm_ms_per_node"] > 0 and rep["nodes_in_mix"] > 0 and 0 <= rep["runs_per_node"] <= 1 + 1e-9


def test_fleet_reads_prints_its_json_alone(tmp_path):
    out = tmp_path / "fleet_reads.json"
    rep = json_out(bench("fleet_reads.py", "--nodes", "30", "--robots", "4", "--viewers", "2", "--seconds", "1",
                         "--out", str(out), "--json"))
    assert rep == json.loads(out.read_text())
    assert rep["big_map"]["nodes_in_map"] == 30 and rep["listing"]["robots"] == 5
    assert rep["big_map"]["map_nodes_first_load"]["nodes"] == 30 and rep["big_map"]["map_nodes_tail_poll"]["bytes"] < 1000
    for k in ("walker_alone", "walker_with_viewers", "healthz_alone", "healthz_with_viewers"):
        assert rep["stall"][k]["n"] > 0 and rep["stall"][k]["p50_ms"] > 0
    assert rep["machine"]["cpu_count"] and rep["stall"]["viewer_errors"] == 0


def test_micro_batching_prints_its_json_alone(tmp_path):
    rep = json_out(bench("micro_batching.py", "--seconds", "0.2", "--rounds", "1", "--workers", "1", "--batches", "1,2",
                         "--out", str(tmp_path / "mb.json"), "--json"))
    assert len(rep["graphs"]) == 2
    for rows in rep["graphs"].values():
        assert set(rows) == {"1", "2"} and rows["1"]["speedup"] == 1.0
        assert all(r["frames_per_s"] > 0 and r["ms_per_call"] > 0 for r in rows.values())


def test_service_load_prints_its_json_alone_with_the_limits_beside_it(tiny_homes, tmp_path):
    flame = tmp_path / "flame.svg"
    rep = json_out(bench("service_load.py", "--homes", str(tiny_homes), "--robots", "2", "--seconds", "2",
                         "--log-dir", str(tmp_path / "logs"), "--flame-graph", str(flame), "--out", str(tmp_path / "rep.json"),
                         "--json"))
    assert rep == json.loads((tmp_path / "rep.json").read_text())
    assert rep["mode"] == "closed loop" and rep["store"] == "memory" and rep["errors"] == 0
    assert rep["nodes"] > 0 and rep["p99_ms"] >= rep["p50_ms"] > 0 and set(rep["per_kind"]) == {"node", "view"}
    for key in ("nodes_per_s", "server_cpu_ms_per_node", "compute_ms_per_node", "compute_limit_nodes_per_s", "http_limit_nodes_per_s",
                "served_over_compute_limit", "served_over_http_limit", "server_cpu_over_compute"):
        assert rep[key] > 0, key
    compute, http = rep["limits"]["compute"], rep["limits"]["http"]
    assert compute["slots"] == max(1, os.cpu_count() or 1) and compute["nodes"] > 0 and http["errors"] == 0, http["first_error"]
    assert http["requests"] == compute["requests"] and http["nodes"] == compute["nodes"]
    kinds = rep["by_kind_stage"]
    assert {"first_node", "all"} <= set(kinds) <= {"first_node", "continuing_node", "view", "all"}
    assert kinds["all"]["n"] == rep["requests"]
    assert {"decode", "outside_app", "in_app_other"} <= set(kinds["all"]["parts_ms"])
    if rep["profile"] is None:  # py-spy is optional: one line says why there is none
        assert "py-spy" in rep["profile_problem"]
    else:
        prof = rep["profile"]
        assert prof["samples"] > 0 and 0 < len(prof["top_self"]) <= 10 and abs(sum(prof["by_stage"].values()) - 1) < 0.01
        assert flame.read_text().startswith("<svg") and prof["flame_graph"] == str(flame)


def test_service_load_without_limits_leaves_them_out(tiny_homes, tmp_path):
    rep = json_out(bench("service_load.py", "--homes", str(tiny_homes), "--robots", "1", "--seconds", "1", "--no-limits",
                         "--log-dir", str(tmp_path / "logs"), "--json"))
    assert rep["nodes"] > 0 and rep["server_cpu_ms_per_node"] > 0 and rep["compute_limit_nodes_per_s"] is None


def test_scaling_writes_its_tables_on_a_redis_store(tiny_homes, tmp_path):
    if redis_binary() is None:
        if CI:
            pytest.fail("redis-server is not installed, and CI is set: install it (apt-get install redis-server)")
        pytest.skip("redis-server not installed (apt-get install redis-server)")
    proc = bench("scaling.py", "--homes", str(tiny_homes), "--grid", "redis:1", "--robots", "1", "--seconds", "1",
                 "--idle-sessions", "3", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr[-3000:]
    rep = json.loads((tmp_path / "scaling.json").read_text())
    assert [(r["store"], r["robots"]) for r in rep["closed_loop"]] == [("redis", 1)]
    assert [r["store"] for r in rep["open_loop"]] == ["redis"] and rep["idle"][0]["idle_sessions"] == 3
    assert all(r["nodes"] > 0 and r["errors"] == 0 for r in rep["closed_loop"] + rep["open_loop"] + rep["idle"])
    assert (tmp_path / "scaling.png").stat().st_size > 0 and "| redis | 1 | 1 |" in proc.stdout


NO_HOMES = "(a folder that does not exist)"


@pytest.mark.parametrize("script, args", [("node_cost.py", ["--homes", NO_HOMES]), ("micro_batching.py", []),
                                          ("service_load.py", ["--homes", NO_HOMES]),
                                          ("scaling.py", ["--grid", "memory:1", "--homes", NO_HOMES])])
def test_a_missing_bundle_is_one_line(script, args, tmp_path):
    args = [str(tmp_path / "no-homes") if a == NO_HOMES else a for a in args]
    proc = bench(script, "--bundle", str(tmp_path / "no-bundle"), *args)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"bench/{script}: "), lines


def test_missing_photos_name_make_places5(tmp_path):
    if default_homes.PIPELINE_HOMES.is_dir():
        pytest.skip("the pipeline's test homes are present, so no home is generated from photos")
    proc = bench("service_load.py", "--seconds", "1", env={"PLACES5": str(tmp_path / "no-photos")})
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("bench/service_load.py: no places5 photos at ") and "make places5" in last


def test_raw_frame_encode_prints_ms_per_frame_per_encoding(tmp_path):
    proc = bench("raw_frame_encode.py", "--width", "64", "--height", "48", "--runs", "3")
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("raw_frame_encode.py: 64x48 from ")
    assert [line.split()[0] for line in lines[1:]] == ["rgb8", "bgr8", "mono8", "rgba8", "bgra8"]
    assert all(" ms per frame " in line and "KiB JPEG" in line for line in lines[1:])
    missing = bench("raw_frame_encode.py", "--image", str(tmp_path / "none.jpg"))
    assert missing.returncode == 2 and missing.stderr.strip() == f"bench/raw_frame_encode.py: --image {tmp_path / 'none.jpg'}: no such file"
