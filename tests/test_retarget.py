"""`scenepolicy retarget`: a folder of class photos becomes a served bundle for its labels, with the
source's label-free look-around policy kept byte for byte; bad input is refused in one line naming
the file or folder, and nothing is written."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from scenepolicy import gated_state as G
from scenepolicy.bundle import load_bundle
from scenepolicy.cli import main

COLOURS = {"lab": (220, 40, 40), "office": (40, 200, 60), "shop": (50, 60, 230)}


def write_photos(root: Path, labels=tuple(COLOURS), n: int = 24, seed: int = 0) -> Path:
    """Class folders of small photos: each label a colour with noise, so a linear head can tell them apart."""
    rng = np.random.default_rng(seed)
    for i, lab in enumerate(labels):
        d = root / lab
        d.mkdir(parents=True, exist_ok=True)
        base = np.array(COLOURS.get(lab, (40 * i % 255, 90, 160)), np.float32)
        for k in range(n):
            img = np.clip(base + rng.normal(0, 40, (40, 48, 3)), 0, 255).astype(np.uint8)
            Image.fromarray(img).save(d / f"{k:03d}.jpg", quality=90)
    return root


def jpeg_bytes(seed: int, size: int = 40) -> bytes:
    import io

    buf = io.BytesIO()
    Image.fromarray(np.random.default_rng(seed).integers(0, 255, (size, size, 3), dtype=np.uint8)).save(buf, "JPEG")
    return buf.getvalue()


@pytest.fixture(scope="module")
def label_free_bundle(tmp_path_factory, shared_bundle) -> Path:
    from gated_fixture import jittered_head, make_tiny_gated_bundle

    n = len(load_bundle(shared_bundle).labels)
    return make_tiny_gated_bundle(tmp_path_factory.mktemp("lf") / "gated", shared_bundle,
                                  head=jittered_head(n, G.LABEL_FREE_PARTS), parts=G.LABEL_FREE_PARTS)


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_retarget_writes_a_bundle_of_the_photo_labels_with_the_policy_kept(tmp_path, label_free_bundle, capsys):
    photos = write_photos(tmp_path / "photos")
    out = tmp_path / "models" / "office"
    rc = main(["retarget", "--photos", str(photos), "--out", str(out), "--from", str(label_free_bundle),
               "--cache", str(tmp_path / "cache"), "--report-dir", str(tmp_path / "report"), "--no-progress"])
    printed = capsys.readouterr().out
    assert rc == 0, printed
    b = load_bundle(out)
    src = load_bundle(label_free_bundle)
    assert b.labels == ("lab", "office", "shop") and src.labels != b.labels
    mask = os.umask(0)
    os.umask(mask)
    assert out.stat().st_mode & 0o777 == 0o777 & ~mask  # readable by others, as a folder made by mkdir is
    assert b.manifest.policy.name == "label_free" and b.state_dim == src.state_dim
    assert _sha(b.graph_path("lookaround_head")) == _sha(src.graph_path("lookaround_head"))
    assert _sha(b.graph_path("backbone")) == _sha(src.graph_path("backbone"))
    assert _sha(b.graph_path("gate_head")) != _sha(src.graph_path("gate_head"))
    for lab in b.labels:
        assert f"  {lab}" in printed
    assert "calibration error (ECE)" in printed and "held-out accuracy" in printed
    png = tmp_path / "report" / "confusion.png"
    assert png.stat().st_size > 1000 and Image.open(png).size[0] > 200
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    assert report["heldout_accuracy"] > 0.9  # colours a linear head separates
    prov = b.read_provenance()
    assert prov["training"]["retarget"]["photos_per_label"] == {"lab": 24, "office": 24, "shop": 24}
    assert "scenepolicy retarget" in prov["steps"][-1]["command"]
    again = main(["retarget", "--photos", str(photos), "--out", str(out), "--from", str(label_free_bundle), "--no-progress"])
    assert again == 2 and "already exists" in capsys.readouterr().err
    assert _sha(b.graph_path("classifier_head")) == _sha(load_bundle(out).graph_path("classifier_head"))


def _damage(kind: str, photos: Path) -> str:
    if kind == "one_class":
        for d in ("office", "shop"):
            for f in (photos / d).iterdir():
                f.unlink()
            (photos / d).rmdir()
        return "a classifier needs at least two labels"
    if kind == "empty_class":
        (photos / "garage").mkdir()
        return "garage: empty class folder"
    if kind == "few_photos":
        for f in sorted((photos / "shop").iterdir())[5:]:
            f.unlink()
        return "shop: 5 photos; each class needs at least 20"
    if kind == "truncated":
        f = photos / "lab" / "007.jpg"
        f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
        return "007.jpg: unreadable or truncated image"
    if kind == "not_an_image":
        (photos / "office" / "notes.jpg").write_text("not a photo")
        return "notes.jpg: unreadable or truncated image"
    if kind == "bad_label":
        (photos / "shop").rename(photos / "shop floor")
        return "label 'shop floor' must be"
    if kind == "reserved_label":
        (photos / "shop").rename(photos / "unknown")
        return "label 'unknown' is reserved"
    raise AssertionError(kind)


@pytest.mark.parametrize("kind", ["one_class", "empty_class", "few_photos", "truncated", "not_an_image", "bad_label",
                                  "reserved_label"])
def test_bad_photo_folders_are_refused_in_one_line(kind, tmp_path, label_free_bundle, capsys):
    photos = write_photos(tmp_path / "photos")
    needle = _damage(kind, photos)
    out = tmp_path / "out"
    rc = main(["retarget", "--photos", str(photos), "--out", str(out), "--from", str(label_free_bundle),
               "--cache", str(tmp_path / "cache"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not out.exists() and not list(tmp_path.glob(".out.build-*"))


def test_a_label_aware_policy_alone_cannot_be_retargeted(tmp_path, gated_bundle, capsys):
    photos = write_photos(tmp_path / "photos")
    rc = main(["retarget", "--photos", str(photos), "--out", str(tmp_path / "out"), "--from", str(gated_bundle), "--no-progress"])
    assert rc == 2 and "no label-free policy beside it" in capsys.readouterr().err


@pytest.mark.parametrize("n_labels", [2, 365])
def test_one_policy_serves_two_to_365_labels(n_labels, tmp_path, label_free_bundle):
    from fastapi.testclient import TestClient

    from scenepolicy.service.app import create_app
    from scenepolicy.service.settings import Settings

    labels = tuple(f"room_{i:03d}" for i in range(n_labels))
    photos = write_photos(tmp_path / "photos", labels, n=3 if n_labels > 2 else 20)
    out = tmp_path / "b"
    assert main(["retarget", "--photos", str(photos), "--out", str(out), "--from", str(label_free_bundle), "--min-per-class",
                 "3", "--cache", str(tmp_path / "cache"), "--report-dir", str(tmp_path / "r"), "--no-progress"]) == 0
    b = load_bundle(out)
    assert len(b.labels) == n_labels and b.state_dim == load_bundle(label_free_bundle).state_dim
    with TestClient(create_app(Settings(bundle=out))) as c:
        for i in range(3):
            a = c.post("/v1/node", data={"robot_id": "r", "node_id": f"n{i}"}, files={"image": ("v.jpg", jpeg_bytes(i), "image/jpeg")}).json()
            k = 0
            while a["status"] == "awaiting_view":
                k += 1
                a = c.post(f"/v1/node/n{i}/view", data={"robot_id": "r"},
                           files={"image": ("v.jpg", jpeg_bytes(50 + 10 * i + k), "image/jpeg")}).json()
            assert a["label"] in b.labels and len(a["probs"]) == n_labels
        assert c.get("/v1/robots/r/map.svg").status_code == 200


def test_the_shipped_bundle_retargets_with_its_label_free_policy(tmp_path):
    """models/default keeps a label-free policy beside its label-aware one: retarget serves it."""
    from scenepolicy.bundle import load_bundle as load

    root = Path(__file__).resolve().parents[1]
    src = load(root / "models" / "default")
    assert src.manifest.policy.name == "label_aware" and src.manifest.policy.label_free is not None
    out = tmp_path / "office"
    assert main(["retarget", "--photos", str(write_photos(tmp_path / "photos", n=20)), "--out", str(out), "--from",
                 str(root / "models" / "default"), "--cache", str(tmp_path / "cache"), "--report-dir", str(tmp_path / "r"),
                 "--no-progress"]) == 0
    b = load(out)
    assert b.labels == tuple(COLOURS) and b.manifest.policy.name == "label_free"
    assert _sha(b.graph_path("lookaround_head")) == _sha(src.graph_path("lookaround_head_label_free"))
    assert b.precision == "int8" and _sha(b.graph_path("backbone")) == _sha(src.graph_path("backbone"))
