"""Places365 import on a checkpoint written in the official layout (random weights)."""

from __future__ import annotations


import pytest
import torch

from scenepolicy.cli import main as cli_main
from scenepolicy.errors import UserError
from scenepolicy.training.backbones.resnet import ResNet
from scenepolicy.training.classifier import load_classifier
from scenepolicy.training.places365 import DEFAULT_MAPPING, import_places365, read_categories

# a few real entries of categories_places365.txt; the rest are filled with placeholder names
REAL = {45: "/b/bathroom", 51: "/b/bedchamber", 52: "/b/bedroom", 120: "/d/dining_hall", 121: "/d/dining_room",
        182: "/h/hotel_room", 203: "/k/kitchen", 215: "/l/living_room", 328: "/t/television_room", 303: "/s/shower"}


@pytest.fixture(scope="module")
def official(tmp_path_factory):
    torch.manual_seed(0)
    root = tmp_path_factory.mktemp("p365")
    net = ResNet("resnet50", 365).eval()
    with torch.no_grad():  # non-trivial BN statistics so that a wrong mapping shows
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.1, 0.1)
                m.running_var.uniform_(0.5, 1.5)
    ckpt = {"epoch": 90, "arch": "resnet50", "best_prec1": 54.7,
            "state_dict": {"module." + k: v for k, v in net.state_dict().items()}}
    path = root / "resnet50_places365.pth.tar"
    torch.save(ckpt, path)
    cats = root / "categories_places365.txt"
    cats.write_text("".join(f"{REAL.get(i, f'/x/class_{i:03d}')} {i}\n" for i in range(365)))
    return net, path, cats, root


def test_default_mapping_selects_the_five_logits(official, tmp_path, capsys):
    net, path, cats, _ = official
    out = tmp_path / "p365.pt"
    assert cli_main(["import", "places365", str(path), "--categories", str(cats), "--out", str(out)]) == 0
    assert "5 labels" in capsys.readouterr().out
    m = load_classifier(out)
    assert m.labels == tuple(DEFAULT_MAPPING) and m.feature_dim == 2048
    assert m.input_spec.mean == (123.675, 116.28, 103.53)
    x = torch.randn(2, 3, 64, 64)
    with torch.no_grad():
        full = net(x)
        assert torch.allclose(m(x), full[:, [45, 52, 121, 203, 215]], atol=1e-4)
        assert torch.allclose(m.scores(x), torch.softmax(full[:, [45, 52, 121, 203, 215]], 1), atol=1e-5)


def test_mapping_file_groups_classes_by_summed_probability(official, tmp_path):
    net, path, cats, _ = official
    mp = tmp_path / "map.txt"
    mp.write_text("# target: sources\nbathroom: bathroom, shower\nbedroom: bedroom bedchamber hotel_room\n"
                  "dining_room: 121, dining_hall\nkitchen: kitchen\nliving_room: living_room, television_room\n")
    out = tmp_path / "g.pt"
    assert cli_main(["import", "places365", str(path), "--categories", str(cats), "--mapping", str(mp), "--out", str(out)]) == 0
    m = load_classifier(out)
    x = torch.randn(2, 3, 64, 64)
    with torch.no_grad():
        p = torch.softmax(net(x), 1)
        groups = [[45, 303], [52, 51, 182], [121, 120], [203], [215, 328]]
        want = torch.stack([p[:, g].sum(1) for g in groups], 1)
        assert torch.allclose(m.scores(x), want / want.sum(1, keepdim=True), atol=1e-5)


def test_all_classes_keeps_365_labels(official, tmp_path):
    net, path, cats, _ = official
    m = import_places365(path, cats, all_classes=True)
    assert len(m.labels) == 365 and m.labels[45] == "bathroom" and m.labels[0] == "class_000"
    x = torch.randn(1, 3, 64, 64)
    with torch.no_grad():
        assert torch.allclose(m(x), net(x), atol=1e-4)


def test_bad_places365_inputs(official, tmp_path):
    net, path, cats, root = official
    short = tmp_path / "cats.txt"
    short.write_text("/b/bathroom 0\n/k/kitchen 1\n")
    with pytest.raises(UserError, match="365"):
        read_categories(short)
    r18 = tmp_path / "r18.pth.tar"
    torch.save({"state_dict": ResNet("resnet18", 365).state_dict()}, r18)
    with pytest.raises(UserError, match="not a Places365 ResNet-50"):
        import_places365(r18)
    mp = tmp_path / "bad_map.txt"
    mp.write_text("bathroom: bathroom\nkitchen: kitchn\n")
    with pytest.raises(UserError, match="unknown Places365 class 'kitchn'"):
        import_places365(path, cats, mp)
    with pytest.raises(UserError, match="not found"):
        import_places365(tmp_path / "missing.pth.tar")


def test_a_places365_import_becomes_a_served_gated_bundle(official, tmp_path, shared_bundle):
    """`import places365 --mapping` then `retarget --classifier`: the ResNet-50 exported and int8-calibrated on
    the photos, its head temperature-scaled, the gate head fitted, the label-free policy kept; the service
    serves it and labels a node with the mapping's labels."""
    from fastapi.testclient import TestClient

    from gated_fixture import jittered_head, make_tiny_gated_bundle
    from scenepolicy import gated_state as G
    from scenepolicy.bundle import load_bundle
    from scenepolicy.service.app import create_app
    from scenepolicy.service.settings import Settings
    from test_retarget import jpeg_bytes, write_photos

    _, path, cats, _ = official
    mp = tmp_path / "map.txt"
    mp.write_text("lab: 45\noffice: 52\nshop: 203\n")
    ckpt = tmp_path / "p365.pt"
    assert cli_main(["import", "places365", str(path), "--categories", str(cats), "--mapping", str(mp), "--out", str(ckpt)]) == 0
    n = len(load_bundle(shared_bundle).labels)
    source = make_tiny_gated_bundle(tmp_path / "src", shared_bundle, head=jittered_head(n, G.LABEL_FREE_PARTS),
                                    parts=G.LABEL_FREE_PARTS)
    photos = write_photos(tmp_path / "photos", n=20)
    out = tmp_path / "p365_bundle"
    assert cli_main(["retarget", "--photos", str(photos), "--classifier", str(ckpt), "--from", str(source), "--out", str(out),
                     "--cache", str(tmp_path / "cache"), "--report-dir", str(tmp_path / "report"), "--no-progress"]) == 0
    b = load_bundle(out)
    assert b.labels == ("lab", "office", "shop") and b.precision == "int8" and b.input_spec.height == 224
    assert b.read_provenance()["quantization"]["agreement"]["features_cosine_mean"] > 0.98
    with TestClient(create_app(Settings(bundle=out))) as c:
        a = c.post("/v1/node", data={"robot_id": "p", "node_id": "n1"}, files={"image": ("v.jpg", jpeg_bytes(3), "image/jpeg")}).json()
        while a["status"] == "awaiting_view":
            a = c.post("/v1/node/n1/view", data={"robot_id": "p"}, files={"image": ("v.jpg", jpeg_bytes(4), "image/jpeg")}).json()
        assert a["label"] in b.labels and set(a["probs"]) == set(b.labels)


def test_retarget_refuses_a_classifier_whose_labels_are_not_the_folders(official, tmp_path, shared_bundle, capsys):
    from gated_fixture import jittered_head, make_tiny_gated_bundle
    from scenepolicy import gated_state as G
    from scenepolicy.bundle import load_bundle
    from test_retarget import write_photos

    _, path, cats, _ = official
    ckpt = tmp_path / "p365.pt"
    assert cli_main(["import", "places365", str(path), "--categories", str(cats), "--out", str(ckpt)]) == 0
    n = len(load_bundle(shared_bundle).labels)
    source = make_tiny_gated_bundle(tmp_path / "src", shared_bundle, head=jittered_head(n, G.LABEL_FREE_PARTS),
                                    parts=G.LABEL_FREE_PARTS)
    rc = cli_main(["retarget", "--photos", str(write_photos(tmp_path / "photos", n=20)), "--classifier", str(ckpt),
                   "--from", str(source), "--out", str(tmp_path / "out"), "--no-progress"])
    assert rc == 2 and "differ from the photo folders'" in capsys.readouterr().err and not (tmp_path / "out").exists()
