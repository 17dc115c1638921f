"""Per-home feature/probability arrays and feature extraction with the one preprocessing."""

from __future__ import annotations

import numpy as np
import torch

from avd_fixture import write_avd_folder
from scenepolicy.preprocess import load_array
from scenepolicy.data.avd import load_home
from scenepolicy.training.classifier import build_classifier
from scenepolicy.training.features import extract_features, home_arrays


def test_home_arrays_rows_follow_flat_index_and_cache(tmp_path):
    torch.set_num_threads(1)
    home = load_home(write_avd_folder(tmp_path, n_points=3, image_size=16))
    clf = build_classifier("resnet18", home.labels, pretrained=None, size=32).eval()
    ha = home_arrays(home, clf, tmp_path / "cache")
    assert ha.features.shape == (36, 512) and ha.probs.shape == (36, len(home.labels))
    ref = (2, 7)
    x = torch.from_numpy(load_array(home.image_path(ref), clf.input_spec))[None]
    with torch.no_grad():
        assert np.allclose(ha.features[home.flat_index(ref)], clf.backbone(x)[0].numpy(), atol=1e-4)
        assert np.allclose(ha.probs[home.flat_index(ref)], clf.scores(x)[0].numpy(), atol=1e-5)
    assert len(list((tmp_path / "cache").glob("*.features.npy"))) == 1  # probs are recomputed from the head
    again = home_arrays(home, clf, tmp_path / "cache")
    assert np.array_equal(again.features, ha.features)
    with torch.no_grad():  # a new head reuses the backbone's cached features, with its own probs
        clf.head.bias[0] += 5.0
    moved = home_arrays(home, clf, tmp_path / "cache")
    assert len(list((tmp_path / "cache").glob("*.features.npy"))) == 1
    assert not np.allclose(moved.probs, ha.probs)
    feats = extract_features(clf.backbone, [home.image_path(ref)], clf.input_spec)
    assert np.allclose(feats[0], ha.features[home.flat_index(ref)], atol=1e-4)  # torch eager vs the ORT cache
    with torch.no_grad():  # other backbone weights -> another cache entry
        next(clf.backbone.parameters()).add_(0.01)
    home_arrays(home, clf, tmp_path / "cache")
    assert len(list((tmp_path / "cache").glob("*.features.npy"))) == 2


def test_ort_backbone_exports_one_graph_per_input_size(tmp_path):
    """The exported graph's SAME padding is fixed for its input size: one cache dir, two sizes, two graphs."""
    import dataclasses

    from scenepolicy.training.features import ort_backbone

    torch.set_num_threads(1)
    clf = build_classifier("efficientnet_lite0", ("a", "b"), pretrained=None, size=33).eval()
    for side in (33, 40):  # odd and even: the stride-2 paddings differ
        spec = dataclasses.replace(clf.input_spec, height=side, width=side)
        x = torch.randn(2, 3, side, side)
        with torch.no_grad():
            assert np.allclose(ort_backbone(clf.backbone, spec, tmp_path)(x).numpy(), clf.backbone(x).numpy(), atol=1e-4)
    assert len(list(tmp_path.glob("backbone-*.onnx"))) == 2
