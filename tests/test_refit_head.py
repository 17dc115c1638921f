"""`scenepolicy train head`: refit the linear head on photos + every view of training homes,
with out-of-fold probabilities for the policy."""

from __future__ import annotations

import numpy as np
import torch
from PIL import Image

from avd_fixture import write_avd_folder
from scenepolicy.cli import main
from scenepolicy.data.avd import load_home, load_homes
from scenepolicy.training.classifier import build_classifier, load_classifier, save_classifier
from scenepolicy.training.features import home_arrays, out_of_fold_path, state_hash
from scenepolicy.data.imagefolder import holdout_split, scan_image_folder

LABELS = ("kitchen", "living_room")


def _photos(root, n=6):
    rng = np.random.default_rng(0)
    for i, label in enumerate(LABELS):
        (root / label).mkdir(parents=True)
        for j in range(n):  # the two classes differ in colour, so a head can learn them
            arr = (rng.random((24, 24, 3)) * 60 + (150 if i else 40)).astype(np.uint8)
            Image.fromarray(arr).save(root / label / f"{j}.jpg")
    return root


def test_refit_writes_a_classifier_and_out_of_fold_probs(tmp_path):
    torch.set_num_threads(1)
    homes_dir = tmp_path / "homes"
    for k in range(3):
        write_avd_folder(homes_dir, n_points=4, name=f"Home_00{k + 1}_1", scene=k + 1, rooms=LABELS, image_size=16, seed=k)
    val_dir = tmp_path / "val"
    write_avd_folder(val_dir, n_points=4, name="Home_009_1", scene=9, rooms=LABELS, image_size=16, seed=9)
    extra_dir = tmp_path / "extra"
    write_avd_folder(extra_dir, n_points=4, name="Home_013_1", scene=13, rooms=LABELS, image_size=16, seed=13)
    clf = build_classifier("resnet18", LABELS, pretrained=None, size=32)
    save_classifier(tmp_path / "clf.pt", clf)
    out = tmp_path / "final.pt"
    rc = main(["train", "head", "--classifier", str(tmp_path / "clf.pt"), "--photos", str(_photos(tmp_path / "photos")),
               "--sim-homes", str(homes_dir), "--extra-homes", str(extra_dir), "--val-homes", str(val_dir), "--out", str(out),
               "--cache", str(tmp_path / "cache"), "--steps", "30"])
    assert rc == 0
    final = load_classifier(out)
    assert torch.equal(final.backbone.net.conv1.weight, clf.backbone.net.conv1.weight) if hasattr(clf.backbone, "net") else True
    assert not torch.allclose(final.head.weight, clf.head.weight)
    h = state_hash(final)
    for home in load_homes(homes_dir):
        oof = out_of_fold_path(tmp_path / "cache", home, h)
        assert oof.is_file()
        ha = home_arrays(home, final, tmp_path / "cache", out_of_fold=True)
        assert np.allclose(ha.probs, np.load(oof), equal_nan=True)
        in_sample = home_arrays(home, final, tmp_path / "cache")
        assert not np.array_equal(in_sample.probs, ha.probs)  # from a head fitted without this home
    val_home = load_home(val_dir / "Home_009_1")
    assert not out_of_fold_path(tmp_path / "cache", val_home, h).exists()
    # the extra home trains the head (every view of 4 homes) but gets no out-of-fold file
    assert final.config["refit_head"]["n_train"]["sim"] == 4 * 4 * 12
    assert not out_of_fold_path(tmp_path / "cache", load_home(extra_dir / "Home_013_1"), h).exists()


def test_refit_needs_data(tmp_path, capsys):
    clf = build_classifier("resnet18", LABELS, pretrained=None, size=32)
    save_classifier(tmp_path / "clf.pt", clf)
    assert main(["train", "head", "--classifier", str(tmp_path / "clf.pt"), "--out", str(tmp_path / "x.pt")]) == 2
    assert "nothing to fit" in capsys.readouterr().err


def test_refit_holds_out_the_photos_the_fine_tune_held_out(tmp_path, capsys):
    """A photo the backbone was fine-tuned on must not land in the head's selection set."""
    photos = _photos(tmp_path / "photos")
    clf = build_classifier("resnet18", LABELS, pretrained=None, size=32)
    save_classifier(tmp_path / "clf.pt", clf, {"photo_holdout": {"data": str(photos.resolve()), "fraction": 0.5, "seed": 3}})
    out = tmp_path / "final.pt"
    base = ["train", "head", "--classifier", str(tmp_path / "clf.pt"), "--photos", str(photos), "--out", str(out),
            "--cache", str(tmp_path / "cache"), "--steps", "5"]
    assert main(base) == 0
    info = load_classifier(out).config["refit_head"]
    assert info["n_train"]["photos"] == 6  # half of each class held out, as in the fine-tune (not the default 10%)
    items = scan_image_folder(photos, LABELS)
    _, held = holdout_split([y for _, y in items], 0.5, 3)
    assert len(held) == 6 and sorted({items[i][1] for i in held}) == [0, 1]
    assert main(base + ["--holdout", "0.2"]) == 2
    assert "photos it trained on" in capsys.readouterr().err
    assert main(base + ["--holdout", "0"]) == 2  # every photo trains the head, and nothing is left to select on
    assert "no selection set" in capsys.readouterr().err


def test_extra_out_of_fold_writes_the_extra_homes_probs_from_heads_fitted_without_them(tmp_path):
    torch.set_num_threads(1)
    homes_dir, extra_dir = tmp_path / "homes", tmp_path / "extra"
    write_avd_folder(homes_dir, n_points=4, name="Home_001_1", scene=1, rooms=LABELS, image_size=16, seed=1)
    write_avd_folder(extra_dir, n_points=4, name="Home_013_1", scene=13, rooms=LABELS, image_size=16, seed=13)
    clf = build_classifier("resnet18", LABELS, pretrained=None, size=32)
    save_classifier(tmp_path / "clf.pt", clf)
    out = tmp_path / "final.pt"
    assert main(["train", "head", "--classifier", str(tmp_path / "clf.pt"), "--sim-homes", str(homes_dir),
                 "--extra-homes", str(extra_dir), "--extra-out-of-fold", "--val-homes", str(homes_dir), "--out", str(out),
                 "--cache", str(tmp_path / "cache"), "--steps", "30"]) == 0
    final = load_classifier(out)
    h = state_hash(final)
    for home in (load_home(homes_dir / "Home_001_1"), load_home(extra_dir / "Home_013_1")):
        oof = out_of_fold_path(tmp_path / "cache", home, h)
        assert oof.is_file(), home.name
        # each from a head fitted on the other home only, so not the final head's in-sample softmax
        assert not np.array_equal(np.load(oof), home_arrays(home, final, tmp_path / "cache").probs), home.name
