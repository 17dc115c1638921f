"""`scenepolicy train policy` end to end on tiny AVD-layout homes with a tiny random classifier."""

from __future__ import annotations

import json

import pytest

import requires

from avd_fixture import write_avd_folder


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    torch = requires.module("torch", requires.TRAIN_EXTRA)
    from scenepolicy.training.classifier import build_classifier, save_classifier

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("policy_cli")
    rooms = ("kitchen", "living_room", "bedroom")
    for split, names in (("train", ("Home_011_1", "Home_012_1")), ("val", ("Home_013_1",))):
        for i, name in enumerate(names):
            write_avd_folder(root / split, 12, name=name, scene=11 + i + (2 if split == "val" else 0), cols=4, rooms=rooms,
                             image_size=32, seed=i)
    clf = build_classifier("efficientnet_lite0", labels=("bathroom", "bedroom", "dining_room", "kitchen", "living_room"),
                           pretrained=False, size=32)
    save_classifier(root / "clf.pt", clf)
    return root


def test_train_policy_command(setup, tmp_path):
    from scenepolicy.cli import main
    from scenepolicy.training.paper.policy_model import load_policy

    out = tmp_path / "out"
    rc = main(["train", "policy", "--data", str(setup / "train"), "--val", str(setup / "val"), "--classifier", str(setup / "clf.pt"),
               "--variant", "vsm", "--seeds", "5,10", "--out", str(out), "--epochs", "2", "--paths-per-home", "20",
               "--val-paths-per-home", "10", "--max-steps", "120", "--cache", str(tmp_path / "cache"), "--no-progress",
               "--batch-size", "8", "--target-update", "60"])
    assert rc == 0
    for s in (5, 10):
        assert (out / f"seed_{s}" / "rewards.csv").is_file() and (out / f"seed_{s}" / "selection.csv").is_file()
        pol = load_policy(out / f"seed_{s}" / "best.pt")
        assert pol.variant == "vsm" and pol.labelling.kind == "bayes" and not pol.uses_prev_probs
    assert (out / "reward_curve.png").stat().st_size > 1000
    summary = json.loads((out / "summary.json").read_text())
    assert summary["best_seed"] in (5, 10) and 0.0 <= summary["val_mean"]["acc"] <= 1.0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["config"]["stay_prob"] is not None and cfg["stay_prob_tuning"]["grid"]
    # Table I's flags given, the variant's settings, the config's defaults
    assert (cfg["config"]["batch_size"], cfg["config"]["target_update"], cfg["config"]["hidden"], cfg["config"]["lr"]) == (8, 60, 128, 2.5e-4)
    assert "image_size" not in cfg["config"] and "device" not in cfg["config"]
    assert load_policy(out / "best.pt").config["seed"] == summary["best_seed"]


def test_train_policy_rejects_bad_input(setup, tmp_path, capsys):
    from scenepolicy.cli import main

    rc = main(["train", "policy", "--data", str(tmp_path / "nope"), "--classifier", str(setup / "clf.pt"), "--out", str(tmp_path / "o")])
    assert rc == 2 and "not found" in capsys.readouterr().err
    rc = main(["train", "policy", "--data", str(setup / "train"), "--val", str(setup / "train"), "--classifier", str(setup / "clf.pt"),
               "--out", str(tmp_path / "o"), "--no-progress", "--cache", str(tmp_path / "c")])
    assert rc == 2 and "also training homes" in capsys.readouterr().err


def test_train_policy_takes_several_data_folders(setup, tmp_path, capsys):
    from scenepolicy.cli import main

    more = tmp_path / "more"
    write_avd_folder(more, 12, name="Home_014_1", scene=14, cols=4, rooms=("kitchen", "bedroom"), image_size=32, seed=3)
    out = tmp_path / "out"
    common = ["--val", str(setup / "val"), "--classifier", str(setup / "clf.pt"), "--seeds", "5", "--epochs", "1",
              "--paths-per-home", "10", "--val-paths-per-home", "5", "--max-steps", "30", "--cache", str(tmp_path / "cache"),
              "--no-progress"]
    rc = main(["train", "policy", "--data", str(setup / "train"), str(more), "--out", str(out), *common])
    assert rc == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["train_homes"] == ["Home_011_1", "Home_012_1", "Home_014_1"] and cfg["val_homes"] == ["Home_013_1"]
    rc = main(["train", "policy", "--data", str(setup / "train"), str(setup / "train"), "--out", str(tmp_path / "o"), *common])
    assert rc == 2 and "more than one folder" in capsys.readouterr().err
