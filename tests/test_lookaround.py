"""The gated look-around policy: its state and mask, the walk on cached arrays, the gated bundle
through the service (TestClient and real HTTP with the SDK), the price knob."""

from __future__ import annotations

import io
from pathlib import Path

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image

from scenepolicy import gated_state as G
from scenepolicy.actions import INHERIT
from scenepolicy.bundle import load_bundle
from scenepolicy.labelling import uniform
from scenepolicy.service.app import create_app
from scenepolicy.service.settings import Settings


def jpeg(seed: int, size: int = 48) -> bytes:
    rng = np.random.default_rng(seed)
    buf = io.BytesIO()
    Image.fromarray(rng.integers(0, 255, (size, size, 3), dtype=np.uint8)).save(buf, "JPEG")
    return buf.getvalue()


# --- state and mask ---------------------------------------------------------------------------


def test_state_layout_matches_state_vector():
    c = 5
    u = np.full((2, c), 0.2)
    s = G.state_vector(u, u, u, u, [1.0, 0.5], [0, 2], np.zeros((2, 5)), [1, 0], [0, 3],
                       G.pose_features([0.5, 0], [30, 0], [1, 0], [45, 0], [True, False]), [[0.25, 0.02], [0.5, 0.0]])
    assert s.shape == (2, G.state_dim(c)) == (2, sum(w for _, w in G.state_layout(c)))
    assert s.dtype == np.float32
    # the pose part of a robot without odometry is all zeros (the present flag included)
    off = _offset(G.state_layout(c), "pose")
    assert s[1, off : off + 5].tolist() == [0.0] * 5 and s[0, off] == 1.0
    # without a run similarity, the previous-frame similarity stands in
    run = _offset(G.state_layout(c), "run_similarity")
    assert s[:, run].tolist() == [1.0, 0.5]


def _offset(layout, part: str) -> int:
    names = [name for name, _ in layout]
    return sum(w for _, w in layout[: names.index(part)])


def test_older_layout_still_assembles():
    """A bundle trained on the state without run_similarity (2.0.0) gets exactly its own layout."""
    c = 5
    u = np.full((1, c), 0.2)
    args = (u, u, u, u, [0.7], [1], np.zeros((1, 5)), [0], [2], G.pose_features([0.5], [30], [1], [45], [True]), [[0.25, 0.02]])
    old = G.KNOWN_LAYOUTS[1]
    assert "run_similarity" not in old and G.state_dim(c, old) == G.state_dim(c) - 1 == 40
    new, prev = G.state_vector(*args, [0.3]), G.state_vector(*args, [0.3], old)
    run = _offset(G.state_layout(c), "run_similarity")
    assert new[0, run] == np.float32(0.3)
    assert np.array_equal(np.delete(new, run, axis=1), prev)
    assert G.known_layout(G.state_layout(c, old), c) == old
    assert G.known_layout(list(reversed(G.state_layout(c))), c) is None


def test_mask_first_node_taken_angles_and_view_limit():
    taken = np.zeros((3, 5), bool)
    taken[1, 2] = True
    m = G.action_mask([0, 1, G.MAX_VIEWS], taken, [True, True, False])
    assert not m[0, INHERIT] and m[0, :5].all()          # first node: no inherit before a view
    assert m[1, INHERIT] and not m[1, 2] and m[1, 0]      # after a view: accept allowed, angle taken masked
    assert m[2].tolist() == [False] * 5 + [True]          # at the view limit only accept
    assert G.turn_hops([0, 4, INHERIT], [2, -2, 1]).tolist() == [4, 4, 0]


def test_one_robot_state_and_choice_equal_the_batched_ones():
    """The service's plain-Python state_row / greedy_one give what state_vector / masked_greedy give
    (those train and evaluate the policy), over random states of both layouts, stored looks without
    a run similarity included."""
    rng = np.random.default_rng(7)
    c = 5
    for layout in G.KNOWN_LAYOUTS:
        for i in range(300):
            prior, gate_cur, gate_prev = (rng.dirichlet(np.ones(c)).astype(np.float32) for _ in range(3))
            belief = rng.dirichlet(np.full(c, 0.3)) * rng.uniform(0.5, 3)  # not normalised, sometimes near one-hot
            if i % 7 == 0:
                belief[rng.integers(c)] = 0.0
            sim, run_sim = float(rng.uniform(-1, 1)), (None if i % 5 == 0 else float(rng.uniform(-1, 1)))
            n_views, first, since = int(rng.integers(0, G.MAX_VIEWS + 1)), bool(i % 3 == 0), int(rng.integers(0, 25))
            taken = (rng.random(5) < 0.3).tolist()
            pose = G.pose_features([rng.uniform(0, 3)], [rng.uniform(-200, 200)], [rng.uniform(0, 8)], [rng.uniform(-200, 200)],
                                   [i % 2 == 0])[0].tolist()
            price = [float(rng.uniform(0, 0.8)), float(rng.uniform(0, 0.05))]
            one = G.state_row(prior, belief, gate_cur, gate_prev, sim, n_views, taken, first, since, pose, price, run_sim, layout)
            batch = G.state_vector([prior], [belief], [gate_cur], [gate_prev], [sim], [n_views], [taken], [first], [since],
                                   [pose], [price], None if run_sim is None else [run_sim], layout)
            assert one.shape == batch.shape == (1, G.state_dim(c, layout)) and one.dtype == np.float32
            np.testing.assert_allclose(one, batch, rtol=0, atol=1e-6)
            q = rng.normal(size=G.N_ACTIONS)
            if i % 4 == 0:
                q[rng.integers(G.N_ACTIONS, size=2)] = q.max()  # ties go to the first, as argmax
            want = G.masked_greedy(q[None], G.action_mask([n_views], [taken], [first]))[0]
            assert G.greedy_one(q, n_views, taken, first) == want


# --- the walk on arrays -----------------------------------------------------------------------


def _toy_paths(n_points: int = 6, gate_features: np.ndarray | None = None):
    """One home of ``n_points`` points in two rooms; the classifier is right only on view 3."""
    from scenepolicy.data.homes import Home, ScanPoint
    from scenepolicy.training.gated.lookaround_env import HomeArrays, PathSet

    pts = [ScanPoint(i, str(i), tuple(f"{i}_{k}" for k in range(12)), (float(i), 0.0), "kitchen" if i < 3 else "bedroom")
           for i in range(n_points)]
    home = Home("toy", None, pts, {})
    truth = np.array([3 if i < 3 else 1 for i in range(n_points)])
    probs = np.full((n_points * 12, 5), 0.2)
    for i in range(n_points):
        probs[i * 12 + 3] = np.eye(5)[truth[i]] * 0.9 + 0.02
    feats = np.ones((n_points * 12, 4), np.float32) if gate_features is None else gate_features
    arr = HomeArrays(home, probs, np.full((n_points * 12, 5), 0.2, np.float32), feats, truth)
    path = [(i, 1) for i in range(n_points)]  # arrival view 1: view 3 is two hops clockwise (+60)
    return PathSet.build([arr], [[path]]), path


def test_walk_counts_views_and_inherits_as_the_policy_says():
    from scenepolicy.training.gated.lookaround_env import walk_all, walk_metrics

    ps, _ = _toy_paths()

    def q_fn(states):  # +60 on the first node, then inherit; accept after a view
        layout = G.state_layout(5)
        v = _offset(layout, "views_taken")
        views = states[:, v : v + G.MAX_VIEWS].argmax(1)
        first = states[:, _offset(layout, "first_node")]
        q = np.zeros((len(states), 6))
        q[:, INHERIT] = np.where(views == 0, np.where(first > 0, -1, 1), 5)
        q[:, 4] = np.where((views == 0) & (first > 0), 3, -2)
        return q

    walkers, decisions = walk_all(ps, q_fn, (0.25, 0.02), True, 0.9, record=True)
    nodes = walkers[0].nodes[0]
    assert [len(n["classified"]) for n in nodes] == [1, 0, 0, 0, 0, 0]
    assert nodes[0]["classified"] == ((0, 3),)
    assert [n["label"] == n["truth"] for n in nodes] == [True] * 3 + [False] * 3  # inherited across the room change
    m = walk_metrics(walkers)
    assert m["runs_per_node"] == pytest.approx(1 / 6) and m["acc"] == pytest.approx(0.5)
    assert decisions == 7


def test_run_similarity_compares_with_the_last_classified_node():
    """The drift part: the arrival frame against the frame of the last node that ran the classifier,
    not the previous node's (which ``gate_similarity`` covers)."""
    from scenepolicy.training.gated.lookaround_env import LookAround

    feats = np.zeros((6 * 12, 4), np.float32)
    for i in range(6):
        feats[i * 12 : (i + 1) * 12, 0 if i < 3 else 1] = 1.0  # one direction per room
        feats[i * 12 : (i + 1) * 12, 2] = 0.1 * i  # and a small drift along the path
    ps, _ = _toy_paths(gate_features=feats)
    env = LookAround(ps, np.array([0]), np.array([[0.3, 0.02]]), np.array([False]), 0.9)
    layout = G.state_layout(5)
    run, prev = _offset(layout, "run_similarity"), _offset(layout, "gate_similarity")
    env.step(np.array([2]))  # node 0: classify the frame in hand
    env.step(np.array([INHERIT]))  # accept
    seen = []
    for _ in range(4):  # nodes 1-4 inherit
        s = env.state()[0]
        seen.append((round(float(s[prev]), 3), round(float(s[run]), 3)))
        env.step(np.array([INHERIT]))
    unit = feats[::12] / np.linalg.norm(feats[::12], axis=1, keepdims=True)
    want = [(round(float(unit[t] @ unit[t - 1]), 3), round(float(unit[t] @ unit[0]), 3)) for t in range(1, 5)]
    assert seen == want
    assert seen[2][0] < 0.1 and seen[1][0] > 0.99  # the room change shows in both at node 3 ...
    assert seen[3][0] > 0.99 and seen[3][1] < 0.1  # ... but at node 4 only the drift since the run still shows it


def test_all_action_outcomes_match_the_step_taken():
    """clone() + step(a) gives what stepping the walker itself with a gives (the training targets)."""
    from scenepolicy.training.gated.lookaround_env import LookAround

    ps, _ = _toy_paths()
    env = LookAround(ps, np.array([0]), np.array([[0.3, 0.05]]), np.array([True]), 0.9)
    c = env.clone()
    r_c, end_c = c.step(np.array([4]))
    r, end = env.step(np.array([4]))
    assert r_c == r == pytest.approx(-0.3 - 0.05 * 2) and end_c == end == False  # noqa: E712
    assert np.allclose(c.state(), env.state())
    r, end = env.step(np.array([INHERIT]))
    assert end[0] and r[0] == pytest.approx(1.0)


# --- the service with a gated bundle -----------------------------------------------------------


@pytest.fixture(scope="module")
def gclient(gated_bundle):
    with TestClient(create_app(Settings(bundle=gated_bundle))) as c:
        yield c


def _post(c, robot, img, node_id, **fields):
    return c.post("/v1/node", data={"robot_id": robot, "node_id": node_id, **fields},
                  files={"image": ("v.jpg", img, "image/jpeg")})


def _view(c, robot, node_id, img):
    return c.post(f"/v1/node/{node_id}/view", data={"robot_id": robot}, files={"image": ("v.jpg", img, "image/jpeg")})


def test_gated_bundle_loads_with_its_gate_and_price(gated_bundle):
    b = load_bundle(gated_bundle)
    assert b.policy_kind == "gated" and b.default_price == (0.25, 0.02)
    assert {"gate_backbone", "gate_head", "lookaround_head"} <= set(b.roles)
    assert b.read_provenance()["parity"]["lookaround_head"]["argmax_agreement"] == 1.0


def test_gated_protocol_look_around_inherit_and_price(gclient):
    c = gclient
    # first node: the frame in hand is classified, then one more view 30 degrees counter-clockwise
    a = _post(c, "g1", jpeg(1), "n1").json()
    assert (a["status"], a["decision"], a["angle_deg"], a["classifier_runs"], a["views_deg"]) == ("awaiting_view", "rotate", -30, 1, [0])
    b = _view(c, "g1", "n1", jpeg(2))
    assert b.status_code == 200 and b.json()["status"] == "done"
    assert (b.json()["classifier_runs"], b.json()["views_deg"]) == (2, [0, -30])
    assert _view(c, "g1", "n1", jpeg(2)).headers["Idempotent-Replay"] == "true"
    # next node at the default price: +60, then -90 from there (to -30 of the arrival heading), then accept
    a = _post(c, "g1", jpeg(3), "n2").json()
    assert (a["status"], a["angle_deg"], a["classifier_runs"]) == ("awaiting_view", 60, 0)
    b = _view(c, "g1", "n2", jpeg(4)).json()
    assert (b["status"], b["angle_deg"], b["classifier_runs"]) == ("awaiting_view", -90, 1)
    assert _view(c, "g1", "n2", jpeg(4)).headers["Idempotent-Replay"] == "true"  # a retry while the next view is awaited
    b = _view(c, "g1", "n2", jpeg(5)).json()
    assert (b["status"], b["classifier_runs"], b["views_deg"]) == ("done", 2, [60, -30])
    # a high run price makes the same policy inherit, and the price sticks to the robot
    a = _post(c, "g1", jpeg(6), "n3", price="0.6").json()
    assert (a["decision"], a["classifier_runs"], a["status"]) == ("inherit", 0, "done")
    assert a["label"] == b["label"]
    assert _post(c, "g1", jpeg(7), "n4").json()["decision"] == "inherit"
    m = c.get("/v1/robots/g1/map").json()
    assert [n["decision"] for n in m["nodes"]] == ["rotate", "rotate", "inherit", "inherit"]
    assert len(m["nodes"]) == 4 and [e["target"] for e in m["edges"]] == ["n2", "n3", "n4"]


def test_gated_bad_price_is_a_json_error_and_leaves_the_session(gclient):
    c = gclient
    _post(c, "g2", jpeg(1), "n1")
    r = _post(c, "g2", jpeg(9), "n2", price="-1")
    assert r.status_code == 422 and r.json()["error"] == "invalid_parameter"
    r = _post(c, "g2", jpeg(9), "n2", price="abc")
    assert r.status_code == 422
    assert c.get("/v1/robots/g2/map").json()["pending"]["node_id"] == "n1"


def test_sdk_label_node_turns_as_asked_over_real_http(gated_bundle, serve):
    from scenepolicy_client import Client

    server = serve(gated_bundle)
    turns: list[int] = []
    frames = iter(range(100))
    with Client(server.url) as c:
        first = c.label_node("r1", capture=lambda: jpeg(next(frames)), rotate=turns.append, turn_back=True)
        second = c.label_node("r1", capture=lambda: jpeg(next(frames)), rotate=turns.append)
        third = c.label_node("r1", capture=lambda: jpeg(next(frames)), rotate=turns.append, price=0.7)
    assert first.classifier_runs == 2 and second.classifier_runs == 2 and third.decision == "inherit"
    assert turns == [-30, 30, 60, -90]  # turn_back undoes the first node's -30


# --- scenepolicy eval with a gated bundle ---------------------------------------------------------


def test_eval_runs_the_gated_bundle_with_its_frontier_and_counts_its_runs(gated_bundle, tmp_path, capsys):
    import json

    from avd_fixture import write_avd_folder
    from scenepolicy.cli import main

    for split, names in (("test", ("Home_011_1", "Home_012_1")), ("val", ("Home_013_1",))):
        for i, n in enumerate(names):
            write_avd_folder(tmp_path / split, n_points=16, name=n, scene=int(n[5:8]), cols=4, image_size=16,
                             rooms=("bathroom", "kitchen"), seed=i)
    rc = main(["eval", "--data", str(tmp_path / "test"), "--tune-on", str(tmp_path / "val"), "--bundle", str(gated_bundle),
               "--methods", "srm,srm-bayes,ours", "--paths", "20", "--prices", "0.1,0.7", "--timed-nodes", "10",
               "--out", str(tmp_path / "out"), "--quiet", "--bulk-threads", "1"])
    assert rc == 0
    rep = json.loads((tmp_path / "out" / "results.json").read_text())
    ours = rep["methods"]["ours"]
    # the scripted head: 2 views at every path's first node; at price 0.1 two views at every other node too,
    # at price 0.7 inherit there; the default price (0.25) behaves like 0.1
    nodes = sum(h["nodes"] for h in rep["homes"])
    paths = sum(h["paths"] for h in rep["homes"])
    f01, f07 = ours["frontier"]
    assert f01["runs_per_node"] == pytest.approx(2.0, abs=1e-9)
    assert f07["runs_per_node"] == pytest.approx(2 * paths / nodes, rel=0.2)
    assert ours["avg"]["runs_per_node"] == pytest.approx(2.0, abs=1e-9)
    # its turns: 0 then -30 at a path's first node; +60 then back to -30 at every other node
    first_share = paths / nodes
    assert ours["avg"]["rotations_per_node"] == pytest.approx(1.0, abs=1e-9)
    assert ours["avg"]["views_per_node"] == pytest.approx(2.0, abs=1e-9)
    assert ours["pooled"]["turn_deg_per_node"] == pytest.approx(30 * first_share + 150 * (1 - first_share), abs=1e-9)
    assert f07["rotations_per_node"] == pytest.approx(first_share, rel=0.2)
    for f in (f01, f07):
        assert f["views_per_node"] == pytest.approx(f["runs_per_node"], abs=1e-9) and f["turn_deg_per_node"] > 0
    assert rep["methods"]["srm"]["avg"]["rotations_per_node"] == 0.0
    assert "turn deg/node" in (tmp_path / "out" / "results.md").read_text()
    # mct counts the gate, the policy head per decision and the classifier on each classified view
    parts = ours["mct"]["parts_ms"]
    assert parts["gate"] > 0 and parts["backbone"] > 0 and parts["policy"] > 0
    assert (tmp_path / "out" / "frontier.png").is_file()
    assert "Ours across prices" in (tmp_path / "out" / "results.md").read_text()


def test_replay_counts_every_view_of_a_gated_node(gated_bundle, tmp_path, serve):
    """The replay CLI turns as often as the service asks; its runs equal the service's own counts."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    from avd_fixture import write_avd_folder

    write_avd_folder(tmp_path / "homes", n_points=16, name="Home_021_1", scene=21, cols=4, image_size=16,
                     rooms=("bathroom", "kitchen"), seed=3)
    server = serve(gated_bundle)
    r = subprocess.run([str(Path(sys.executable).with_name("scenepolicy")), "replay", "--server", server.url,
                        "--data", str(tmp_path / "homes"), "--paths", "4", "--json", "--keep-sessions"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    # the scripted head classifies two views at each path's first node and at the others (default price)
    assert rep["classifier_runs"] == 2 * rep["nodes"] and rep["nodes"] > 4
    assert rep["pooled"]["runs_per_node"] == pytest.approx(2.0)


def test_service_gate_reads_the_frame_as_training_does(gated_bundle, tmp_path):
    """The service's gate input is the original frame resized to the gate's size (what the gate's
    training and the evaluation read), not a resize of the classifier's crop."""
    from scenepolicy.preprocess import read_array
    from scenepolicy.service.core import ServiceCore
    from scenepolicy.service.frames import Frame
    from scenepolicy.training.gated.gated_eval import BundleGate

    f = tmp_path / "frame.jpg"
    f.write_bytes(jpeg(11, size=60))  # under twice the input size: no draft decoding
    core = ServiceCore(Settings(bundle=gated_bundle))
    frame = Frame.decode(core.runtime, f.read_bytes(), 4096, 4096)
    served, _ = core.runtime.gate(frame.gate)
    gate = BundleGate(load_bundle(gated_bundle))
    offline = gate.features(read_array(f, gate.spec)[None])[0]
    np.testing.assert_allclose(served, offline, atol=1e-5)
    core.close()


def test_large_jpeg_is_decoded_in_draft_mode_and_still_covers_the_input():
    from scenepolicy.service.images import decode

    buf = io.BytesIO()
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (1600, 2000, 3), dtype=np.uint8)).save(buf, "JPEG")
    img = decode(buf.getvalue(), draft_to=(260, 260))
    assert img.size == (500, 400)  # 1/4 scale: the smallest that keeps both sides >= 260
    assert decode(buf.getvalue()).size == (2000, 1600)


# --- one state, three users: the walk of training and eval, and the service --------------------


@pytest.mark.parametrize("layout", ["current", "2.0.0"])
def test_service_builds_the_state_the_walk_builds(shared_bundle, tmp_path, layout):
    """The same frames walked by the eval's walk (on cached arrays) and posted to the service give
    the same q values at every decision, for the current state layout and the older one without
    run_similarity (bundles of 2.0.0 keep serving)."""
    from avd_fixture import write_avd_folder
    from gated_fixture import jittered_head, make_tiny_gated_bundle
    from scenepolicy.data.avd import load_homes
    from scenepolicy.data.paths import generate_paths
    from scenepolicy.training.baselines import truth_indices
    from scenepolicy.training.gated.gated_eval import GatedPolicy, home_arrays
    from scenepolicy.training.gated.lookaround_env import PathSet, walk_all
    from scenepolicy.training.onnx_models import OrtClassifier, home_arrays_for

    parts = G.KNOWN_LAYOUTS[0] if layout == "current" else G.KNOWN_LAYOUTS[1]
    n_labels = len(load_bundle(shared_bundle).labels)
    bundle_dir = make_tiny_gated_bundle(tmp_path / "bundle", shared_bundle, head=jittered_head(n_labels, parts), parts=parts)
    b = load_bundle(bundle_dir)
    assert b.state_parts == parts
    write_avd_folder(tmp_path / "homes", n_points=16, name="Home_031_1", scene=31, cols=4, image_size=16,
                     rooms=("bathroom", "kitchen"), seed=5)
    home = load_homes(tmp_path / "homes")[0]
    policy = GatedPolicy.from_bundle(b)
    arrays = [home_arrays_for(home, OrtClassifier(b), None, tmp_path / "cache")]
    homes = home_arrays([home], arrays, policy.gate, [truth_indices(home, b.labels)], tmp_path / "cache")
    path = generate_paths(home, 1, 7, 8, 8)[0]
    walked: list[np.ndarray] = []

    def q_fn(states):
        q = policy.q(states)
        walked.append(q[0])
        return q

    for price in ((0.05, 0.0), (0.8, 0.02)):  # two views at every node; inherit after the first
        walked.clear()
        (env,), _ = walk_all(PathSet.build(homes, [[path]]), q_fn, price, False, b.labelling.stay_prob, record=True, parts=parts)
        nodes = env.nodes[0]
        served: list[np.ndarray] = []
        with TestClient(create_app(Settings(bundle=bundle_dir))) as c:
            for i, ((p, k), n) in enumerate(zip(path, nodes)):
                a = _post(c, "s", (home.image_path((p, k))).read_bytes(), f"n{i}", price=str(price[0]),
                          turn_price=str(price[1])).json()
                views = list(n["classified"])
                in_hand = bool(views) and views[0] == (p, k)  # rotate_0 first: classified inside the node request
                served += [None] * in_hand + [np.array(a["q"])]  # (its q is not in an answer)
                for v in views[in_hand:]:
                    assert a["status"] == "awaiting_view"
                    a = _view(c, "s", f"n{i}", home.image_path(v).read_bytes()).json()
                    served.append(np.array(a["q"]))
                assert a["status"] == "done" and a["label"] == b.labels[n["label"]]
        assert len(served) == len(walked)
        for w, s in zip(walked, served):
            if s is not None:
                np.testing.assert_allclose(s, w, atol=1e-4)
        assert sum(s is not None for s in served) >= len(path)


def test_a_gated_bundle_rebuilt_from_a_gated_bundle_keeps_the_classifier_records(gated_bundle, tmp_path):
    """``export gated --classifier-bundle`` of a gated bundle (a policy retrained on the same classifier):
    the classifier's parity record is carried over as it is, not nested inside the old policy's."""
    from gated_fixture import jittered_head, make_tiny_gated_bundle

    first = load_bundle(gated_bundle).read_provenance()
    again = make_tiny_gated_bundle(tmp_path / "again", gated_bundle, head=jittered_head(len(load_bundle(gated_bundle).labels)))
    prov = load_bundle(again).read_provenance()
    assert prov["parity"]["classifier"] == first["parity"]["classifier"]
    assert prov["parity"]["passed"] is True and "lookaround_head" not in prov["parity"]["classifier"]
    assert prov.get("quantization") == first.get("quantization")


def test_each_seed_checkpoint_runs_at_its_own_default_price(gated_bundle, tmp_path):
    """Seeds differ in how many runs a price buys, so ``train gated`` gives each seed's checkpoint
    its own default price; a checkpoint without one (older ones) runs at the bundle's."""
    from gated_fixture import _scripted_head
    from scenepolicy.training.gated.gated_eval import GatedPolicy
    from scenepolicy.training.gated.train_gated import GatedConfig, save_policy

    bundle = load_bundle(gated_bundle)
    n = len(bundle.labels)
    own, older = tmp_path / "own.pt", tmp_path / "older.pt"
    save_policy(own, _scripted_head(n), GatedConfig(hidden=8), bundle.labels, {"seed": 1, "default_price": [0.45, 0.03]})
    save_policy(older, _scripted_head(n), GatedConfig(hidden=8), bundle.labels, {"seed": 2})
    assert GatedPolicy.from_checkpoint(str(own), bundle).default_price == (0.45, 0.03)
    assert GatedPolicy.from_checkpoint(str(older), bundle).default_price == bundle.default_price == (0.25, 0.02)


# --- a path's first node that turns before any view, then abandoned (real server) ----------------


@pytest.fixture(scope="module")
def first_turn_bundle(tmp_path_factory, shared_bundle) -> Path:
    from gated_fixture import first_turn_head, make_tiny_gated_bundle

    n = len(load_bundle(shared_bundle).labels)
    return make_tiny_gated_bundle(tmp_path_factory.mktemp("bundles") / "first-turn", shared_bundle, head=first_turn_head(n))


def _classified_alone(bundle: Path, data: bytes) -> dict[str, float]:
    """The label distribution of one frame classified by the bundle's classifier with a uniform prior."""
    from scenepolicy.labelling import fuse
    from scenepolicy.service.images import decode
    from scenepolicy.service.runtime import Runtime

    rt = Runtime(bundle)
    img = decode(data, 4096, 4096, draft_to=(rt.spec.width, rt.spec.height))
    probs = rt.classify(rt.features(rt.normalise(rt.crop(img))))
    return dict(zip(rt.labels, (float(v) for v in fuse(uniform(len(rt.labels)), probs))))


@pytest.mark.parametrize("new_path", [False, True], ids=["same-path", "new-path"])
def test_abandoning_a_first_node_that_turned_before_any_view_labels_it_from_its_image(first_turn_bundle, serve, new_path):
    server = serve(first_turn_bundle)
    with httpx.Client(base_url=server.url, timeout=10) as c:
        a = _post(c, "f1", jpeg(1), "n1").json()
        assert (a["status"], a["angle_deg"], a["views_deg"], a["first_node"]) == ("awaiting_view", 60, [], True)
        extra = {"new_path": "true"} if new_path else {}
        b = _post(c, "f1", jpeg(2), "n2", abandon_pending="true", **extra)
        assert b.status_code == 200, b.text
        assert b.json()["abandoned"]["node_id"] == "n1"
        nodes = {n["node_id"]: n for n in c.get("/v1/robots/f1/map").json()["nodes"]}
    n1 = nodes["n1"]
    assert (n1["view"], n1["recognized"], n1["decision"]) == ("initial_abandoned", True, "rotate")
    expected = _classified_alone(first_turn_bundle, jpeg(1))
    assert n1["probs"] == pytest.approx(expected, abs=1e-5)
    assert max(expected.values()) > 1.0 / len(expected) + 1e-3  # not the uniform prior
