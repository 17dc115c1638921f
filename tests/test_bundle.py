"""The bundle contract: what load_bundle accepts, and every way it refuses a broken bundle."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from scenepolicy.actions import ACTIONS, DEFAULT_LABELS
from scenepolicy.bundle import FORMAT_VERSION, BundleError, load_bundle, sha256_file
from scenepolicy.errors import UserError
from scenepolicy.preprocess import InputSpec

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_BUNDLE = ROOT / "models" / "default"


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory) -> Path:
    from tiny_bundle import make_tiny_bundle

    return make_tiny_bundle(tmp_path_factory.mktemp("tiny") / "bundle")


@pytest.fixture
def bundle(tiny_root, tmp_path) -> Path:
    """A fresh copy of the tiny bundle that a test may damage."""
    dst = tmp_path / "b"
    shutil.copytree(tiny_root, dst)
    return dst


def _edit_manifest(root: Path, fn) -> Path:
    p = root / "manifest.json"
    m = json.loads(p.read_text())
    fn(m)
    p.write_text(json.dumps(m))
    return p


def test_tiny_bundle_loads_with_its_contract(tiny_root):
    b = load_bundle(tiny_root)
    assert b.labels == DEFAULT_LABELS
    assert b.policy_kind == "shared_backbone"
    assert b.input_spec == InputSpec(height=32, width=32)
    assert b.manifest["actions"] == list(ACTIONS)
    assert b.manifest["format_version"] == FORMAT_VERSION
    assert b.labelling.kind == "bayes" and b.labelling.stay_prob == 0.9
    assert b.policy_inputs == ("f_prev", "f_cur", "prev_probs")
    assert set(b.manifest["graphs"]) == {"backbone", "classifier_head", "policy_head"}
    g = b.graph("backbone")
    assert g.inputs == {"image": ["N", 3, 32, 32]} and list(g.outputs) == ["features"]
    assert b.graph("classifier_head").outputs == {"probs": ["N", len(DEFAULT_LABELS)]}
    assert b.graph("policy_head").outputs == {"q": ["N", len(ACTIONS)]}
    for role in b.manifest["graphs"]:
        assert sha256_file(b.graph_path(role)) == b.graph(role).sha256
    assert b.manifest["parity"]["passed"] is True


def test_corrupted_graph_file_is_refused(bundle):
    f = bundle / "backbone.onnx"
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0xFF
    f.write_bytes(bytes(data))
    with pytest.raises(BundleError, match=r"backbone\.onnx: sha256 mismatch for graph 'backbone'.*re-export"):
        load_bundle(bundle)


def test_wrong_sha256_in_manifest_is_refused(bundle):
    _edit_manifest(bundle, lambda m: m["graphs"]["policy_head"].update(sha256="0" * 64))
    with pytest.raises(BundleError, match="sha256 mismatch for graph 'policy_head'"):
        load_bundle(bundle)
    load_bundle(bundle, verify_hashes=False)  # the hash check is what refused it


def test_missing_graph_file_is_refused(bundle):
    (bundle / "classifier_head.onnx").unlink()
    with pytest.raises(BundleError, match=r"classifier_head\.onnx: file of graph 'classifier_head' missing"):
        load_bundle(bundle)


def test_missing_required_role_is_refused(bundle):
    _edit_manifest(bundle, lambda m: m["graphs"].pop("policy_head"))
    with pytest.raises(BundleError, match="graph 'policy_head' required for policy kind 'shared_backbone'"):
        load_bundle(bundle)


def test_bad_json_is_refused(bundle):
    (bundle / "manifest.json").write_text('{"format_version": 1,')
    with pytest.raises(BundleError, match=r"manifest\.json: not valid JSON"):
        load_bundle(bundle)


def test_wrong_format_version_is_refused(bundle):
    _edit_manifest(bundle, lambda m: m.update(format_version=FORMAT_VERSION + 1))
    with pytest.raises(BundleError, match=f"format_version {FORMAT_VERSION + 1} unsupported"):
        load_bundle(bundle)


def test_wrong_actions_are_refused(bundle):
    _edit_manifest(bundle, lambda m: m.update(actions=list(reversed(ACTIONS))))
    with pytest.raises(BundleError, match="actions must be"):
        load_bundle(bundle)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda m: m.pop("labels"), "required field 'labels' missing"),
        (lambda m: m.update(labels=["kitchen", "kitchen"]), "labels must be unique"),
        (lambda m: m["policy"].update(kind="three_input"), "policy.kind 'three_input' unknown"),
        (lambda m: m.update(policy="shared_backbone"), "policy must be an object"),
        (lambda m: m["input"].pop("mean"), "bad input/labelling section"),
        (lambda m: m.update(labelling={"kind": "vote"}), "bad input/labelling section"),
        (lambda m: m["graphs"]["backbone"].update(file="../backbone.onnx"), "must be a plain file name"),
        (lambda m: m["graphs"]["backbone"].pop("sha256"), "graph 'backbone' lacks 'sha256'"),
        (lambda m: m["graphs"]["policy_head"]["inputs"].pop("f_prev"), r"graph 'policy_head' declares inputs \['f_cur'"),
        (lambda m: m["graphs"]["classifier_head"].update(outputs={"logits": ["N", 5]}), "expected inputs"),
    ],
)
def test_inconsistent_manifest_is_refused(bundle, edit, message):
    _edit_manifest(bundle, edit)
    with pytest.raises(BundleError, match=message):
        load_bundle(bundle)


def test_missing_folder_or_manifest_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="bundle folder not found"):
        load_bundle(tmp_path / "nope")
    with pytest.raises(UserError, match="manifest.json missing"):
        load_bundle(tmp_path)


def test_tiny_bundle_is_deterministic_and_copies(tiny_root, tmp_path):
    from tiny_bundle import make_tiny_bundle

    again = load_bundle(make_tiny_bundle(tmp_path / "again"))
    first = load_bundle(tiny_root)
    assert {r: again.graph(r).sha256 for r in again.manifest["graphs"]} == {
        r: first.graph(r).sha256 for r in first.manifest["graphs"]
    }
    with pytest.raises(ValueError, match="not empty and not a bundle"):
        (tmp_path / "busy").mkdir()
        (tmp_path / "busy" / "keep.txt").write_text("x")
        make_tiny_bundle(tmp_path / "busy")


@pytest.mark.skipif(not (DEFAULT_BUNDLE / "manifest.json").is_file(),
                    reason="models/default/ not produced yet (make models)")
def test_default_bundle_matches_its_files():
    b = load_bundle(DEFAULT_BUNDLE)  # checks every sha256
    files = {g["file"] for g in b.manifest["graphs"].values()}
    on_disk = {p.name for p in DEFAULT_BUNDLE.glob("*.onnx")}
    assert files == on_disk, f"graphs in the manifest {sorted(files)} vs .onnx files present {sorted(on_disk)}"
    assert b.manifest["parity"]["passed"] is True
    assert "git_commit" in b.manifest["training"], "manifest does not say which commit trained it"
