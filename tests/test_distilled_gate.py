"""``scenepolicy train distilled-gate`` on a tiny teacher: the gate it writes is one that
``train gated`` and ``export gated`` read, its ONNX graphs run, and the fit moves the gate's
answers towards the teacher's on the validation home."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from scenepolicy.cli import main
from scenepolicy.training.gated.gate import LABELS


def _photos(root, per_class: int = 4):
    rng = np.random.default_rng(0)
    for i, label in enumerate(LABELS):
        (root / label).mkdir(parents=True)
        for j in range(per_class):
            base = np.zeros((40, 40, 3), np.uint8) + np.uint8(40 * i)
            img = np.clip(base + rng.integers(0, 60, (40, 40, 3)), 0, 255).astype(np.uint8)
            Image.fromarray(img).save(root / label / f"{j}.jpg")
    return root


@pytest.fixture(scope="module")
def distilled(tmp_path_factory, shared_bundle):
    from avd_fixture import write_avd_folder

    root = tmp_path_factory.mktemp("distill")
    write_avd_folder(root / "train", n_points=6, rooms=("kitchen", "bedroom"), image_size=32, seed=1)
    write_avd_folder(root / "val", n_points=4, rooms=("bathroom", "living_room"), image_size=32, seed=2)
    out = root / "gate"
    rc = main(["train", "distilled-gate", "--teacher", str(shared_bundle), "--photos", str(_photos(root / "photos")),
               "--sim-homes", str(root / "train"), "--val-homes", str(root / "val"), "--cache", str(root / "cache"),
               "--out", str(out), "--size", "64", "--epochs", "4", "--batch", "16", "--lr", "3e-3",
               "--exclude-holdout", "none", "--adapter"])  # the tiny teacher's features are narrower than Lite0's
    assert rc == 0
    return out


def test_the_fit_moves_the_gate_towards_its_teacher(distilled):
    info = json.loads((distilled / "gate.json").read_text())
    assert info["val_loss"] < 0.5 * info["val_at_start"]["loss"]
    assert info["val_cosine_loss"] < info["val_at_start"]["cosine_loss"]
    assert info["input"]["height"] == 64 and info["labels"] == list(LABELS)
    assert len(info["curve"]) == 4 and 1 <= info["best_epoch"] <= 4
    assert (distilled / "distill_curves.png").stat().st_size > 0


def test_the_written_gate_loads_and_speaks_in_the_teachers_space(distilled, shared_bundle):
    from scenepolicy.bundle import load_bundle
    from scenepolicy.training.gated.gate import load_gate

    gate = load_gate(distilled)
    x = np.random.default_rng(1).normal(size=(3, 3, 64, 64)).astype(np.float32)
    f = gate.features(x)
    teacher_dim = load_bundle(shared_bundle).graph("backbone").outputs["features"].shape[1]
    assert f.shape == (3, teacher_dim)
    p = gate.probs(f)
    assert p.shape == (3, len(LABELS)) and np.allclose(p.sum(1), 1.0, atol=1e-5)


def test_a_teacher_with_other_labels_is_refused_by_name(tmp_path, capsys):
    from scenepolicy.export.tiny_bundle import make_tiny_bundle

    other = make_tiny_bundle(tmp_path / "other", kind="shared_backbone", labels=("attic", "garage"), seed=1)
    rc = main(["train", "distilled-gate", "--teacher", str(other), "--photos", str(tmp_path), "--sim-homes", str(tmp_path),
               "--val-homes", str(tmp_path), "--out", str(tmp_path / "g")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "labels" in err and str(other) in err


def test_without_the_map_the_gate_is_lite0_itself_in_the_teachers_space(tmp_path):
    """The default: no linear map, so the teacher must be as wide as Lite0 (1280-d, as the shipped
    classifier is); the gate graph then ends at Lite0's pooled features."""
    import onnx

    from avd_fixture import write_avd_folder

    from scenepolicy.training.gated.gate import load_gate

    for split, seed in (("train", 1), ("val", 2)):
        write_avd_folder(tmp_path / split, n_points=2, rooms=("kitchen", "bedroom"), image_size=32, seed=seed)
    out = tmp_path / "gate"
    teacher = Path(__file__).resolve().parents[1] / "models" / "default"
    rc = main(["train", "distilled-gate", "--teacher", str(teacher), "--photos", str(_photos(tmp_path / "photos")),
               "--sim-homes", str(tmp_path / "train"), "--val-homes", str(tmp_path / "val"), "--cache", str(tmp_path / "cache"),
               "--out", str(out), "--size", "64", "--epochs", "1", "--batch", "16", "--exclude-holdout", "none"])
    assert rc == 0
    ops = [n.op_type for n in onnx.load(str(out / "gate_backbone.onnx")).graph.node]
    assert ops[-1] in ("ReduceMean", "GlobalAveragePool", "Reshape", "Flatten", "Squeeze") and "Gemm" not in ops and "MatMul" not in ops
    f = load_gate(out).features(np.zeros((2, 3, 64, 64), np.float32))
    assert f.shape == (2, 1280)


def test_a_narrower_teacher_without_the_map_is_refused_before_any_work(tmp_path, capsys, shared_bundle):
    rc = main(["train", "distilled-gate", "--teacher", str(shared_bundle), "--photos", str(tmp_path), "--sim-homes", str(tmp_path),
               "--val-homes", str(tmp_path), "--out", str(tmp_path / "g")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "--adapter" in err and str(shared_bundle) in err and not (tmp_path / "g" / "gate.json").exists()
