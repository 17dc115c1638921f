"""``scenepolicy replay`` end to end: AVD-format homes walked through a real server by K robots.
Its figures are checked against a walk the test does itself with the SDK (same paths, its own
counting), against the maps the robots left on the server, and against ``scenepolicy eval``
(the evaluation harness) for the same homes and bundle."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from collections import Counter, defaultdict
from pathlib import Path

import pytest

from scenepolicy.cli import main
from scenepolicy.clients.local_server import ServerProcess, free_port
from scenepolicy_client import Client, RotateRequest, UnknownRobot

PATHS, SEED = 3, 1


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    from avd_fixture import write_avd_folder

    root = tmp_path_factory.mktemp("homes")
    for i, name in enumerate(("Home_001_1", "Home_002_1")):
        write_avd_folder(root, n_points=9, name=name, scene=i + 1, rooms=("bathroom", "kitchen", "living_room"),
                         image_size=16, seed=i)
    return root


@pytest.fixture(scope="module")
def bundle(two_input_bundle):
    """conftest's tiny two-input bundle (seed 8): inherits, recognises and rotates."""
    return two_input_bundle


@pytest.fixture(scope="module")
def server(bundle, tmp_path_factory):
    with ServerProcess(bundle, tmp_path_factory.mktemp("logs")) as s:
        yield s


@pytest.fixture(scope="module")
def replayed(server, data):
    """The command as a user runs it (its console script): 2 robots, JSON, sessions kept."""
    r = subprocess.run(
        [str(Path(sys.executable).with_name("scenepolicy")), "replay", "--server", server.url, "--data", str(data),
         "--paths", str(PATHS), "--seed", str(SEED), "--robots", "2", "--json", "--keep-sessions"],
        capture_output=True, text=True, timeout=120,
    )
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def independent_walk(server, data):
    """Walk the same paths with the SDK and count per home: nodes, correct, runs, decisions."""
    from scenepolicy.data.avd import load_homes
    from scenepolicy.data.paths import generate_paths, home_seed

    per_home, decisions, actions, labels = {}, Counter(), Counter(), {}
    with Client(server.url) as c:
        for home in load_homes(data):
            n = correct = runs = inherited = 0
            for i, path in enumerate(generate_paths(home, PATHS, home_seed(SEED, home.name))):
                for t, ref in enumerate(path):
                    a = c.node("check", home.image_path(ref), new_path=t == 0)
                    if isinstance(a, RotateRequest):
                        a = c.view("check", a.node_id, home.image_path(home.rotated(ref, a.angle_deg // 30)))
                    n += 1
                    correct += a.label == home.points[ref[0]].label
                    runs += a.recognized
                    inherited += a.decision == "inherit"
                    decisions[a.decision] += 1
                    actions[a.action] += 1
                    labels[(home.name, i, t)] = (a.label, a.score, a.decision, a.angle_deg)
            per_home[home.name] = {"nodes": n, "acc": correct / n, "re": runs / correct if correct else None,
                                   "inherit_rate": inherited / n, "correct": correct, "runs": runs}
        c.end("check")
    return per_home, decisions, actions, labels


def test_replay_figures_equal_an_independent_walk(replayed, server, data):
    per_home, decisions, actions, labels = independent_walk(server, data)
    r = replayed
    assert r["homes"] == ["Home_001_1", "Home_002_1"] and r["robots"] == 2 and r["seed"] == SEED
    assert set(decisions) == {"inherit", "recognize", "rotate"}, f"the tiny bundle no longer mixes decisions: {decisions}"
    for name, h in per_home.items():
        got = r["per_home"][name]
        assert got["nodes"] == h["nodes"]
        assert got["acc"] == pytest.approx(h["acc"], abs=1e-12)
        assert got["re"] == (None if h["re"] is None else pytest.approx(h["re"], abs=1e-12))
        assert got["inherit_rate"] == pytest.approx(h["inherit_rate"], abs=1e-12)
    accs = [h["acc"] for h in per_home.values()]
    assert r["acc"] == pytest.approx(sum(accs) / len(accs), abs=1e-12) == r["avg"]["acc"]
    res = [h["re"] for h in per_home.values() if h["re"] is not None]
    assert r["re"] == (pytest.approx(sum(res) / len(res), abs=1e-12) if res else None)
    n = sum(h["nodes"] for h in per_home.values())
    assert r["nodes"] == r["pooled"]["nodes"] == n
    assert r["correct"] == sum(h["correct"] for h in per_home.values())
    assert r["classifier_runs"] == sum(h["runs"] for h in per_home.values())
    assert r["decisions"] == {d: decisions[d] for d in ("inherit", "recognize", "rotate")}
    assert {a: k for a, k in r["actions"].items() if k} == dict(actions)

    lat = r["latency_ms"]
    assert lat["decode"]["n"] == lat["policy"]["n"] == lat["roundtrip"]["n"] == n
    assert lat["classifier"]["n"] == r["classifier_runs"]
    assert lat["request"]["n"] == n + decisions["rotate"]  # a rotation is two requests
    for stage in ("decode", "policy", "classifier", "roundtrip", "request"):
        s = lat[stage]
        assert 0 <= s["p50"] <= s["p90"] <= s["p99"], (stage, s)
    assert lat["roundtrip"]["p50"] > lat["policy"]["p50"]  # the round trip holds the server's stages

    # the sessions the robots left: every node once, each path walked by one robot, same labels
    seen = {}
    with Client(server.url) as c:
        for robot in ("replay-0", "replay-1"):
            m = c.map(robot)
            robot_paths = defaultdict(set)
            for node in m.nodes:
                token, home, p, t = re.fullmatch(r"([0-9a-f]{8})\.(.+)\.p(\d+)\.n(\d+)", node.node_id).groups()
                key = (home, int(p), int(t))
                assert key not in seen
                seen[key] = (node.label, node.score, node.decision, node.angle_deg)
                robot_paths[node.path].add((home, int(p)))
            assert all(len(v) == 1 for v in robot_paths.values())  # a session path = one replayed path
            assert len(robot_paths) >= 1
            c.end(robot)
    assert seen == labels


def test_replay_equals_the_evaluation_harness(replayed, bundle, data, tmp_path, capsys):
    capsys.readouterr()
    rc = main(["eval", "--data", str(data), "--bundle", str(bundle), "--methods", "ours", "--out", str(tmp_path / "eval"),
               "--json", "--paths", str(PATHS), "--seed", str(SEED), "--timed-nodes", "2", "--quiet"])
    out = capsys.readouterr()
    assert rc == 0, out.err[-3000:]
    ours = json.loads(out.out)["methods"]["ours"]
    for key in ("acc", "re", "runs_per_node", "inherit_rate", "inherit_precision", "rotations_per_node", "views_per_node",
                "turn_deg_per_node"):
        assert replayed["avg"][key] == pytest.approx(ours["avg"][key], abs=1e-9), key
        for home, figs in ours["per_home"].items():
            assert replayed["per_home"][home][key] == pytest.approx(figs[key], abs=1e-9), (home, key)
    assert replayed["pooled"]["nodes"] == ours["pooled"]["nodes"]


def test_replay_text_output(server, data, capsys):
    rc = main(["replay", "--server", server.url, "--data", str(data), "--homes", "Home_002_1", "--paths", "2",
               "--robots", "3"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "Home_002_1" in out and "Home_001_1" not in out
    assert re.search(r"^mean over homes\s+[\d.]+\s+([\d.]+|inf)", out, re.M)
    assert re.search(r"^decisions: inherit \d+ \([\d.]+%\), recognize \d+", out, re.M)
    for stage in ("decode", "policy", "classifier", "roundtrip", "request"):
        assert re.search(rf"^{stage}\s+[\d.]+\s+[\d.]+\s+[\d.]+\s+\d+$", out, re.M), stage
    assert "2 robot(s)" in out  # 2 paths: no more robots than paths
    with Client(server.url) as c:  # sessions ended at the end (no --keep-sessions)
        for robot in ("replay-0", "replay-1"):
            with pytest.raises(UnknownRobot):
                c.map(robot)


def test_replay_user_errors(server, data, capsys):
    assert main(["replay", "--server", server.url, "--data", str(data), "--homes", "Home_009_9"]) == 2
    assert "no home named Home_009_9" in capsys.readouterr().err
    dead = f"http://127.0.0.1:{free_port()}"
    assert main(["replay", "--server", dead, "--data", str(data), "--wait", "0.3"]) == 2
    assert "is not ready" in capsys.readouterr().err
    assert main(["replay", "--server", server.url, "--data", str(data / "nowhere")]) == 2
    capsys.readouterr()
