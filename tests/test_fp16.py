"""fp16 bundles (export/fp16.py): converted graphs keep float32 inputs and outputs, the parity
check measures label and action agreement against fp32 and refuses a bundle below tolerance,
and the service serves the fp16 bundle with the answers of the fp32 one."""

from __future__ import annotations

import json

import numpy as np
import onnx
import pytest

from scenepolicy.cli import main as cli_main
from scenepolicy.export.fp16 import Fp16Error, fp16_bundle
from scenepolicy.export.tiny_bundle import synthetic_frames
from scenepolicy.bundle import load_bundle
from scenepolicy.errors import UserError


@pytest.fixture(scope="module")
def frames(shared_bundle):
    return synthetic_frames(48, 32, seed=3, spec=load_bundle(shared_bundle).input_spec)


@pytest.fixture(scope="module")
def fp16(shared_bundle, frames, tmp_path_factory):
    return fp16_bundle(shared_bundle, tmp_path_factory.mktemp("fp16") / "b16", frames)


def test_fp16_bundle_graphs_and_manifest(fp16, shared_bundle):
    out, rep = fp16
    b = load_bundle(out)                                   # sha256 and shapes check out
    assert b.precision == "fp16"
    m = json.loads((out / "manifest.json").read_text())
    assert set(m["graphs"]) == set(json.loads((shared_bundle / "manifest.json").read_text())["graphs"])
    for role, g in m["graphs"].items():
        assert g["file"] == f"{role}.fp16.onnx" and g["precision"] == "fp16"
        model = onnx.load(str(out / g["file"]))
        io = list(model.graph.input) + list(model.graph.output)
        assert all(v.type.tensor_type.elem_type == onnx.TensorProto.FLOAT for v in io)      # float32 at the edges
        assert any(t.data_type == onnx.TensorProto.FLOAT16 for t in model.graph.initializer)  # fp16 weights
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["fp16"]["agreement"] == rep and prov["steps"][-1]["via"] == "scenepolicy.export.fp16.fp16_bundle"
    assert (out / "NOTICE").read_text().startswith("tiny 0.0.1: a scenepolicy model bundle (policy kind shared_backbone, "
                                                   "precision fp16)")
    assert rep["n_images"] == 48
    assert 0.98 <= rep["label_agreement"] <= 1.0 and 0.98 <= rep["action_agreement"] <= 1.0
    assert rep["features_cosine_min"] > 0.99 and 0 < rep["q_max_abs_diff"] < 0.1 and rep["probs_max_abs_diff"] < 0.05


def test_service_serves_the_fp16_bundle_like_the_fp32_one(fp16, shared_bundle, frames):
    from scenepolicy.service.runtime import Runtime

    r32, r16 = Runtime(shared_bundle), Runtime(fp16[0])
    r32.warmup(), r16.warmup()
    agree = 0
    for x in frames[:16]:
        f32, f16 = r32.features(x), r16.features(x)
        p32, p16 = r32.classify(f32), r16.classify(f16)
        assert np.abs(p32 - p16).max() < 0.05
        agree += int(p32.argmax() == p16.argmax())
        q32 = r32.q_values(f32, f32, p32)
        q16 = r16.q_values(f16, f16, p16)
        assert np.abs(q32 - q16).max() < 0.1
    assert agree >= 15


def test_parity_check_refuses_below_tolerance(shared_bundle, frames, tmp_path):
    out = tmp_path / "refused"
    with pytest.raises(Fp16Error, match=r"fp16 graphs disagree with fp32 on 48 frames .*label_agreement 1\.0+ < 1\.01"):
        fp16_bundle(shared_bundle, out, frames, tolerances={"label_agreement": 1.01})
    assert not out.exists() and not list(tmp_path.glob(".refused.tmp-*"))


def test_only_from_fp32_and_clear_errors(fp16, shared_bundle, frames, tmp_path, capsys):
    with pytest.raises(UserError, match="bundle is fp16; make the fp16 bundle from an fp32 one"):
        fp16_bundle(fp16[0], tmp_path / "again", frames)
    with pytest.raises(UserError, match="another folder than its fp32 source"):
        fp16_bundle(shared_bundle, shared_bundle, frames)
    assert cli_main(["export", "fp16", str(fp16[0]), str(tmp_path / "x"), "--version", "1.0.0", "--frames", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("scenepolicy export fp16: ") and "\n" not in err
