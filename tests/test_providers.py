"""Execution provider selection (service.runtime.choose_providers) with the provider lists ONNX
Runtime reports: NVIDIA's Jetson onnxruntime-gpu build, a CUDA-only build, the CPU wheel pip installs
(which also lists Azure), and this machine's real onnxruntime."""

from __future__ import annotations

from types import SimpleNamespace

import onnxruntime as ort
import pytest

from scenepolicy.service import runtime

JETSON = ["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"]
CUDA_ONLY = ["CUDAExecutionProvider", "CPUExecutionProvider"]
CPU_WHEEL = ["AzureExecutionProvider", "CPUExecutionProvider"]


def _bundle(precision="fp32", providers=None):
    return SimpleNamespace(providers=providers, precision=precision)


def _names(chosen):
    return [p if isinstance(p, str) else p[0] for p in chosen]


@pytest.fixture
def reports(monkeypatch):
    def set_(available):
        monkeypatch.setattr(runtime.ort, "get_available_providers", lambda: list(available))
    return set_


def test_jetson_build_prefers_tensorrt_then_cuda_then_cpu(reports, tmp_path):
    reports(JETSON)
    cache = tmp_path / "trt_cache"
    chosen = runtime.choose_providers(None, _bundle(), cache)
    assert _names(chosen) == JETSON
    trt_name, opts = chosen[0]
    assert opts == {"trt_engine_cache_enable": "True", "trt_engine_cache_path": str(cache)}
    assert cache.is_dir()                          # the engine cache (a volume in the Jetson image) exists


def test_fp16_bundle_enables_tensorrt_fp16(reports, tmp_path):
    reports(JETSON)
    (_, opts), *_ = runtime.choose_providers(None, _bundle("fp16"), tmp_path / "c")
    assert opts["trt_fp16_enable"] == "True"
    (_, opts), *_ = runtime.choose_providers(None, _bundle("int8"), tmp_path / "c")
    assert "trt_fp16_enable" not in opts


@pytest.mark.parametrize("available, expected", [
    (CUDA_ONLY, ["CUDAExecutionProvider", "CPUExecutionProvider"]),
    (CPU_WHEEL, ["CPUExecutionProvider"]),          # Azure is never picked
    (["CPUExecutionProvider"], ["CPUExecutionProvider"]),
])
def test_other_builds_keep_what_they_have(reports, tmp_path, available, expected):
    reports(available)
    assert _names(runtime.choose_providers(None, _bundle(), tmp_path / "c")) == expected
    assert not (tmp_path / "c").exists()           # no TensorRT, no cache folder


def test_requested_order_wins_and_missing_ones_are_warned(reports, tmp_path, caplog):
    reports(JETSON)
    assert _names(runtime.choose_providers(["CUDAExecutionProvider"], _bundle(), tmp_path)) == \
        ["CUDAExecutionProvider", "CPUExecutionProvider"]      # CPU always stays as the last resort
    reports(CPU_WHEEL)
    with caplog.at_level("WARNING", logger="scenepolicy.service"):
        chosen = runtime.choose_providers(["TensorrtExecutionProvider", "CPUExecutionProvider"], _bundle(), tmp_path)
    assert _names(chosen) == ["CPUExecutionProvider"]
    assert "['TensorrtExecutionProvider'] requested but not in this onnxruntime build" in caplog.text


def test_bundle_manifest_can_name_the_providers(reports, tmp_path):
    reports(JETSON)
    chosen = runtime.choose_providers(None, _bundle(providers=["CUDAExecutionProvider", "CPUExecutionProvider"]), tmp_path)
    assert _names(chosen) == ["CUDAExecutionProvider", "CPUExecutionProvider"]


def test_this_machines_onnxruntime(tmp_path):
    available = ort.get_available_providers()
    chosen = _names(runtime.choose_providers(None, _bundle(), tmp_path / "c"))
    assert chosen == [p for p in runtime.PREFERENCE if p in available]
    assert chosen[-1] == "CPUExecutionProvider"
