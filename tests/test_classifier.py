"""Scene classifier: checkpoints, a tiny training run, evaluation (torch and ONNX bundle), bad inputs."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from scenepolicy.cli import main as cli_main
from scenepolicy.errors import UserError
from scenepolicy.training.classifier import build_classifier, load_classifier, read_labels_arg, save_classifier
from scenepolicy.data.imagefolder import scan_image_folder

LABELS = ("bathroom", "kitchen")


def _images(root: Path, n: int = 6, size: int = 48, labels=LABELS) -> Path:
    """Two visually different classes (bluish vertical stripes vs reddish checks) of real JPEGs."""
    rng = np.random.default_rng(0)
    for c, lab in enumerate(labels):
        d = root / lab
        d.mkdir(parents=True)
        for i in range(n):
            yy, xx = np.mgrid[0:size, 0:size]
            pat = ((xx // 6) % 2) if c == 0 else (((xx // 8) + (yy // 8)) % 2)
            base = np.array([40, 90, 200]) if c == 0 else np.array([200, 70, 40])
            img = base[None, None] * (0.6 + 0.4 * pat[..., None]) + rng.normal(0, 12, (size, size, 3))
            Image.fromarray(np.clip(img, 0, 255).astype(np.uint8)).save(d / f"{i:03d}.jpg")
    return root


def _args(**kw) -> argparse.Namespace:
    from scenepolicy.training import train_classifier

    p = argparse.ArgumentParser()
    train_classifier.add_arguments(p)
    argv = []
    for k, v in kw.items():
        flag = "--" + k.replace("_", "-")
        if v is True:
            argv.append(flag)
        else:
            argv += [flag, str(v)]
    return p.parse_args(argv)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    from scenepolicy.training import train_classifier

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("cls")
    data = _images(root / "data", n=8)
    out = root / "run"
    args = _args(data=data, out=out, labels=",".join(LABELS), backbone="efficientnet_lite0", size=64, epochs=3, aug_copies=1,
                 holdout=0.25, head_lr=3e-3, lr=1e-4, no_progress=True, report_dir=data)
    assert train_classifier.run(args) == 0
    return data, out


def test_tiny_partial_run_lowers_loss_and_writes_outputs(tiny_run):
    data, out = tiny_run
    hist = json.loads((out / "history.json").read_text())["history"]
    assert len(hist) == 3
    assert hist[-1]["train_loss"] < hist[0]["train_loss"] - 0.05, hist
    for f in ("best.pt", "epoch_001.pt", "epoch_003.pt", "curves.png", "confusion.png", "report.json"):
        assert (out / f).is_file(), f
    m = load_classifier(out / "best.pt")
    assert m.labels == LABELS and m.feature_dim == 1280 and m.input_spec.height == 64
    assert m.config["mode"] == "partial" and m.config["freeze_blocks"] == 15  # the default: all but the last of Lite0's 16
    # recorded so that `train head` can hold out the same photos (tests/test_refit_head.py)
    assert m.config["photo_holdout"] == {"data": str(data.resolve()), "fraction": 0.25, "seed": 0}
    assert m.config["lr_schedule"] == "constant" and [h["lr_end"] for h in hist] == [1e-4] * 3


def test_defaults_are_the_recipe_of_models_default():
    """`train classifier` with no training flags trains what scripts/make_models.sh trains:
    Lite2 at 260 px, 20 of its 21 blocks frozen, 4 epochs, lr 1e-4, head lr 1e-3, no augmented copies."""
    from scenepolicy.training.config_flags import config_from_args
    from scenepolicy.training.train_classifier import DEFAULT_BACKBONE, ClassifierConfig

    cfg = config_from_args(ClassifierConfig, _args(data="d", out="o"))
    assert cfg == ClassifierConfig() and cfg.backbone is None and cfg.size is None and cfg.freeze_blocks is None
    m = build_classifier(DEFAULT_BACKBONE, pretrained=False)  # what None resolves to
    assert DEFAULT_BACKBONE == "efficientnet_lite2" and m.input_spec.height == 260 and m.backbone.net.n_blocks - 1 == 20
    assert (cfg.mode, cfg.epochs, cfg.lr, cfg.head_lr, cfg.aug_copies, cfg.batch) == ("partial", 4, 1e-4, 1e-3, 0, 32)


def test_tiny_full_run_lowers_loss_with_a_cosine_schedule(tmp_path):
    from scenepolicy.training import train_classifier

    torch.set_num_threads(1)
    data = _images(tmp_path / "data", n=6, size=40)
    out = tmp_path / "full"
    args = _args(data=data, out=out, labels=",".join(LABELS), backbone="resnet18", mode="full", size=32, epochs=3,
                 batch=6, holdout=0.34, head_lr=3e-3, lr=1e-3, lr_schedule="cosine", no_progress=True)
    assert train_classifier.run(args) == 0
    hist = json.loads((out / "history.json").read_text())["history"]
    assert hist[-1]["train_loss"] < hist[0]["train_loss"], hist
    # cosine over the 3 epochs of 2 steps: 1e-3 * (1 + cos(pi * k / 3)) / 2 after epoch k, 0 at the end
    assert [h["lr_end"] for h in hist] == pytest.approx([7.5e-4, 2.5e-4, 0.0], abs=1e-9)


def test_save_load_round_trip_and_softmax_scores(tmp_path):
    m = build_classifier("resnet18", LABELS, pretrained=None, size=32).eval()
    p = save_classifier(tmp_path / "c.pt", m, {"note": "x"})
    m2 = load_classifier(p)
    ck = torch.load(p, weights_only=False)
    assert ck["kind"] == "classifier" and ck["labels"] == list(LABELS) and ck["input"]["height"] == 32
    assert m2.config["note"] == "x" and m2.feature_dim == 512
    x = torch.randn(3, 3, 32, 32)
    s = m2.scores(x)
    assert torch.allclose(s.sum(1), torch.ones(3)) and torch.allclose(s, torch.softmax(m(x), 1), atol=1e-6)
    assert m2.backbone(x).shape == (3, 512) and m2.head(m2.backbone(x)).shape == (3, 2)


def test_eval_cli_checkpoint_and_bundle_agree(tiny_run, tmp_path, capsys):
    data, out = tiny_run
    assert cli_main(["eval", "classifier", "--images", str(data), "--checkpoint", str(out / "best.pt"), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert set(res) >= {"accuracy", "per_class", "confusion", "n"} and res["n"] == 16
    assert sum(map(sum, res["confusion"])) == 16 and set(res["per_class"]) == set(LABELS)
    report = json.loads((out / "report.json").read_text())
    assert report["confusion"] == res["confusion"]  # the cached path scores like the full forward pass

    bundle = _bundle(out / "best.pt", tmp_path / "bundle")
    import onnx

    ops = {n.op_type for n in onnx.load(str(bundle / "backbone.onnx")).graph.node}
    # Lite0 exports to convolutions, clips, adds, the pooling and static pads: nothing depends
    # on the runtime input shape
    assert {"Conv", "Clip", "Add", "ReduceMean", "Pad"} <= ops and "Shape" not in ops, ops
    assert cli_main(["eval", "classifier", "--images", str(data), "--bundle", str(bundle), "--json"]) == 0
    res_b = json.loads(capsys.readouterr().out)
    assert res_b["confusion"] == res["confusion"]


def _bundle(ckpt: Path, root: Path) -> Path:
    """A real bundle: the classifier's two graphs plus a policy head graph (a linear layer)."""
    from scenepolicy.bundle import write_manifest
    from scenepolicy.export.provenance import graph_io

    m = load_classifier(ckpt)
    root.mkdir(parents=True)
    h = m.input_spec.height
    kw = dict(opset_version=17, dynamo=False)
    torch.onnx.export(m.backbone, (torch.zeros(1, 3, h, h),), str(root / "backbone.onnx"), input_names=["image"],
                      output_names=["features"], dynamic_axes={"image": {0: "n"}, "features": {0: "n"}}, **kw)
    head = torch.nn.Sequential(m.head, torch.nn.Softmax(dim=1))
    torch.onnx.export(head, (torch.zeros(1, m.feature_dim),), str(root / "classifier_head.onnx"), input_names=["features"],
                      output_names=["probs"], dynamic_axes={"features": {0: "n"}, "probs": {0: "n"}}, **kw)

    class PolicyHead(torch.nn.Module):
        def __init__(self, d):
            super().__init__()
            self.lin = torch.nn.Linear(2 * d, 6)

        def forward(self, f_prev, f_cur):
            return self.lin(torch.cat([f_prev, f_cur], 1))

    z = torch.zeros(1, m.feature_dim)
    torch.onnx.export(PolicyHead(m.feature_dim), (z, z), str(root / "policy_head.onnx"), input_names=["f_prev", "f_cur"], output_names=["q"], **kw)
    write_manifest(root, {
        "name": "test", "version": "0.1.0", "labels": list(m.labels), "input": m.input_spec.to_dict(),
        "policy": {"kind": "shared_backbone"}, "labelling": {"kind": "overwrite", "stay_prob": 0.9}, "precision": "fp32",
        "graphs": {r: {"file": f"{r}.onnx", "precision": "fp32", **graph_io(root / f"{r}.onnx")}
                   for r in ("backbone", "classifier_head", "policy_head")},
    })
    return root


def test_bad_inputs_give_user_errors(tiny_run, tmp_path, capsys):
    data, out = tiny_run
    # a missing class folder
    with pytest.raises(UserError, match="living_room.*class folder missing"):
        scan_image_folder(data, ("bathroom", "kitchen", "living_room"))
    assert cli_main(["eval", "classifier", "--images", str(tmp_path / "none"), "--checkpoint", str(out / "best.pt")]) == 2
    assert "image folder not found" in capsys.readouterr().err
    # an unreadable image
    bad = _images(tmp_path / "bad", n=2)
    (bad / "kitchen" / "broken.jpg").write_bytes(b"\xff\xd8 not really a jpeg")
    assert cli_main(["eval", "classifier", "--images", str(bad), "--checkpoint", str(out / "best.pt")]) == 2
    err = capsys.readouterr().err
    assert "broken.jpg" in err and "unreadable image" in err
    # a label file that does not match the head
    lf = tmp_path / "labels.txt"
    lf.write_text("bathroom\nkitchen\nbedroom\n")
    assert cli_main(["eval", "classifier", "--images", str(data), "--checkpoint", str(out / "best.pt"), "--labels", str(lf)]) == 2
    err = capsys.readouterr().err
    assert "labels.txt" in err and "do not match the classifier head" in err
    # a checkpoint whose labels disagree with its head, and a file that is no checkpoint
    ck = torch.load(out / "best.pt", weights_only=False)
    ck["labels"] = ["a", "b", "c"]
    torch.save(ck, tmp_path / "mismatch.pt")
    with pytest.raises(UserError, match="3 labels but the head has 2 outputs"):
        load_classifier(tmp_path / "mismatch.pt")
    torch.save({"kind": "policy"}, tmp_path / "policy.pt")
    with pytest.raises(UserError, match="not a classifier checkpoint"):
        load_classifier(tmp_path / "policy.pt")
    # training on a folder lacking a class
    assert cli_main(["train", "classifier", "--data", str(data), "--out", str(tmp_path / "o"), "--labels", "bathroom,bedroom"]) == 2
    assert "bedroom: class folder missing" in capsys.readouterr().err
    with pytest.raises(UserError, match="at least two distinct"):
        read_labels_arg("kitchen,kitchen")


def test_eval_on_homes_single_and_most_confident_view(tiny_run, tmp_path, capsys):
    from avd_fixture import write_avd_folder

    from scenepolicy.data.avd import load_home
    from scenepolicy.training.features import home_arrays

    data, out = tiny_run
    hdir = write_avd_folder(tmp_path / "homes", n_points=4, rooms=LABELS, image_size=24)
    assert cli_main(["eval", "classifier", "--homes", str(tmp_path / "homes"), "--checkpoint", str(out / "best.pt"), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["n"] == 48 and res["points"] == 4
    home = load_home(hdir)
    m = load_classifier(out / "best.pt")
    probs = home_arrays(home, m, None).probs.reshape(4, 12, -1)
    y = np.array([m.labels.index(p.label) for p in home.points])
    assert res["accuracy"] == pytest.approx(float((probs.argmax(2) == y[:, None]).mean()))
    best_view = probs.max(2).argmax(1)
    assert res["most_confident_view"] == pytest.approx(float((probs[np.arange(4), best_view].argmax(1) == y).mean()))


def test_eval_on_simulated_homes_splits_single_view_by_what_a_view_shows(tiny_run, tmp_path, capsys):
    from avd_fixture import write_avd_folder

    from scenepolicy.data.avd import load_home
    from scenepolicy.training.features import home_arrays

    data, out = tiny_run
    hdir = write_avd_folder(tmp_path / "homes", n_points=4, rooms=LABELS, image_size=24)
    rng = np.random.default_rng(3)
    views = [[{"own_objects": int(rng.integers(0, 3)), "through_door": bool(rng.random() < 0.3),
               "center_depth": float(rng.uniform(0.3, 4.0))} for _ in range(12)] for _ in range(4)]
    (hdir / "home.json").write_text(json.dumps({"points": [{"views": v} for v in views]}))
    assert cli_main(["eval", "classifier", "--homes", str(tmp_path / "homes"), "--checkpoint", str(out / "best.pt"), "--json"]) == 0
    kinds = json.loads(capsys.readouterr().out)["by_view_kind"]
    home = load_home(hdir)
    m = load_classifier(out / "best.pt")
    ok = (home_arrays(home, m, None).probs.reshape(4, 12, -1).argmax(2)
          == np.array([m.labels.index(p.label) for p in home.points])[:, None]).ravel()
    flat = [v for pv in views for v in pv]
    for name, shows in (("no_own_furniture", lambda v: v["own_objects"] == 0), ("through_doorway", lambda v: v["through_door"])):
        mask = np.array([shows(v) for v in flat])
        assert kinds[name]["share"] == pytest.approx(mask.mean())
        assert kinds[name]["single_view"] == pytest.approx(ok[mask].mean())
    # a real AVD folder (no home.json) has no such split
    (hdir / "home.json").unlink()
    assert cli_main(["eval", "classifier", "--homes", str(tmp_path / "homes"), "--checkpoint", str(out / "best.pt"), "--json"]) == 0
    assert "by_view_kind" not in json.loads(capsys.readouterr().out)


def _fine_tune_args(data, init, out, **kw) -> argparse.Namespace:
    """One epoch of --mode full from the --init checkpoint on the tiny photo set."""
    return _args(data=data, out=out, init=init, mode="full", epochs=1, batch=4, holdout=0.25, no_progress=True, **kw)


def test_init_starts_from_a_checkpoint_and_refuses_conflicting_flags(tiny_run, tmp_path):
    from scenepolicy.training import train_classifier

    data, out = tiny_run
    start = load_classifier(out / "best.pt")
    # learning rates 0: what comes out is the --init checkpoint's head, untouched
    args = _fine_tune_args(data, out / "best.pt", tmp_path / "ft", lr=0.0, head_lr=0.0)
    assert train_classifier.run(args) == 0
    ft = load_classifier(tmp_path / "ft" / "best.pt")
    assert ft.labels == LABELS and ft.input_spec.height == 64 and ft.backbone.name == "efficientnet_lite0"
    assert ft.config["init"] == str(out / "best.pt") and ft.config["mode"] == "full" and ft.config["bn_stats"] == "frozen"
    assert ft.config["pretrained"] == start.config["pretrained"] == "package"  # where the weights first came from
    # frozen BatchNorm statistics: nothing at all moved, running means included
    after = ft.state_dict()
    assert all(torch.equal(v, after[k]) for k, v in start.state_dict().items())
    args = _fine_tune_args(data, out / "best.pt", tmp_path / "ft_batch", lr=0.0, head_lr=0.0, bn_stats="batch")
    assert train_classifier.run(args) == 0
    moved = load_classifier(tmp_path / "ft_batch" / "best.pt").state_dict()
    assert not torch.equal(moved["backbone.net._bn0.running_mean"], start.state_dict()["backbone.net._bn0.running_mean"])
    assert torch.equal(moved["head.weight"], start.head.weight)
    for bad, needle in (({"labels": "bedroom,kitchen"}, "drop --labels"), ({"backbone": "resnet18"}, "drop --backbone"),
                        ({"size": 96}, "drop --size"), ({"pretrained": "resnet18.pth"}, "drop --pretrained")):
        a = _fine_tune_args(data, out / "best.pt", tmp_path / "bad", **bad)
        with pytest.raises(UserError, match=needle):
            train_classifier.run(a)


def test_shuffle_seed_draws_new_batches_on_the_same_hold_out_split(tiny_run, tmp_path):
    from scenepolicy.training import train_classifier

    data, out = tiny_run
    heads = {}
    for name, extra in (("default", {}), ("same", {"shuffle_seed": 1}), ("new", {"shuffle_seed": 7})):
        args = _fine_tune_args(data, out / "best.pt", tmp_path / name, lr=1e-3, head_lr=1e-2, max_steps=2, threads=1, **extra)
        assert train_classifier.run(args) == 0
        heads[name] = load_classifier(tmp_path / name / "best.pt")
    # the default is --seed + 1, and a run is repeatable; another shuffle seed moves the weights
    assert torch.equal(heads["default"].head.weight, heads["same"].head.weight)
    assert not torch.equal(heads["default"].head.weight, heads["new"].head.weight)
    assert heads["new"].config["shuffle_seed"] == 7 and heads["default"].config["shuffle_seed"] == 1
    assert heads["new"].config["photo_holdout"] == heads["default"].config["photo_holdout"]
