"""The leave-classes-out proof in small (scripts/leave_one_class_out.sh at full size): a label-free
policy trained on homes of three labels, never the other two, is retargeted with `scenepolicy retarget`
to all five, evaluated on five-label homes against SRM and SRM-Bayes, and the bundle serves and labels."""

from __future__ import annotations

import hashlib
import json

from fastapi.testclient import TestClient

from scenepolicy import gated_state as G
from scenepolicy.bundle import load_bundle
from scenepolicy.cli import main
from scenepolicy.service.app import create_app
from scenepolicy.service.settings import Settings
from test_retarget import jpeg_bytes, label_free_bundle, write_photos  # noqa: F401  (the fixture)

FIVE = ("hall", "lab", "office", "shop", "store")
KEPT = ("lab", "office", "shop")
SIM = ["--size", "32", "--spacing", "0.8", "--rooms", "3-4", "--points", "30-200", "--workers", "1", "--photo-panels", "1.0"]


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _homes(tmp_path, name: str, labels, seed: int, n: int) -> str:
    photos = tmp_path / f"panels_{len(labels)}"
    if not photos.exists():
        write_photos(photos, labels, n=6, seed=9)
    out = tmp_path / name
    label_map = ",".join(f"{lab}={lab}" for lab in labels)
    assert main(["sim", "generate", "--homes", str(n), "--seed", str(seed), "--out", str(out), "--photos", str(photos),
                 "--label-map", label_map, *SIM]) == 0
    return str(out)


def test_a_policy_that_never_saw_two_labels_serves_all_five(tmp_path, label_free_bundle):  # noqa: F811
    train3, val3 = _homes(tmp_path, "train3", KEPT, 31, 2), _homes(tmp_path, "val3", KEPT, 32, 1)
    test5, tune5 = _homes(tmp_path, "test5", FIVE, 33, 2), _homes(tmp_path, "tune5", FIVE, 34, 1)
    photos3, photos5 = write_photos(tmp_path / "photos3", KEPT), write_photos(tmp_path / "photos5", FIVE)
    quiet = ["--cache", str(tmp_path / "cache"), "--no-progress"]
    heads3 = tmp_path / "heads3"
    assert main(["retarget", "--photos", str(photos3), "--from", str(label_free_bundle), "--out", str(heads3), *quiet,
                 "--report-dir", str(tmp_path / "r3")]) == 0
    policy = tmp_path / "policy"
    assert main(["train", "gated", "--data", train3, "--val", val3, "--bundle", str(heads3), "--gate", str(heads3),
                 "--cache", str(tmp_path / "arrays"), "--out", str(policy), "--state", "label_free", "--seeds", "1",
                 "--steps", "150", "--n-envs", "32", "--batch", "64", "--eval-every", "75", "--paths-per-home", "20",
                 "--val-paths-per-home", "10", "--price-grid", "0.1,0.3", "--val-prices", "0.25"]) == 0
    bundle3 = tmp_path / "bundle3"
    assert main(["export", "gated", "--classifier-bundle", str(heads3), "--gate", str(heads3), "--policy",
                 str(policy / "best.pt"), "--out", str(bundle3), "--version", "0.0.1", "--n-parity", "32"]) == 0
    bundle5 = tmp_path / "bundle5"
    assert main(["retarget", "--photos", str(photos5), "--from", str(bundle3), "--out", str(bundle5), *quiet,
                 "--report-dir", str(tmp_path / "r5")]) == 0
    b3, b5 = load_bundle(bundle3), load_bundle(bundle5)
    assert b3.labels == KEPT and b5.labels == FIVE and G.label_free(b5.state_parts)
    assert _sha(b5.graph_path("lookaround_head")) == _sha(b3.graph_path("lookaround_head"))  # the policy as trained
    trained_on = json.loads((policy / "summary.json").read_text())
    assert trained_on["best_seed"] == 1
    out = tmp_path / "eval"
    assert main(["eval", "--data", test5, "--tune-on", tune5, "--bundle", str(bundle5), "--methods", "srm,srm-bayes,ours",
                 "--paths", "15", "--timed-nodes", "10", "--timing-repeats", "1", "--cache", str(tmp_path / "arrays"),
                 "--out", str(out), "--quiet"]) == 0
    rep = json.loads((out / "results.json").read_text())
    assert rep["labels"] == list(FIVE)
    for k in ("srm", "srm-bayes", "ours"):
        m = rep["methods"][k]["avg"]
        assert 0.0 <= m["acc"] <= 1.0 and m["runs_per_node"] >= 0.0
    assert rep["methods"]["ours"]["mct"]["ms_per_node"] > 0
    with TestClient(create_app(Settings(bundle=bundle5))) as c:
        a = c.post("/v1/node", data={"robot_id": "r", "node_id": "n1"}, files={"image": ("v.jpg", jpeg_bytes(1), "image/jpeg")}).json()
        k = 0
        while a["status"] == "awaiting_view":
            k += 1
            a = c.post("/v1/node/n1/view", data={"robot_id": "r"}, files={"image": ("v.jpg", jpeg_bytes(10 + k), "image/jpeg")}).json()
        assert a["label"] in FIVE and set(a["probs"]) == set(FIVE)
        assert c.get("/v1/labels").json()["labels"] == list(FIVE)
