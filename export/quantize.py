"""Static INT8 quantisation (QDQ, per-channel weights) of the image graphs, calibrated on real frames.

What is quantised: the convolutional part of ``backbone``, ``policy_backbone`` and the two-input
``policy``. What stays float: the final pooling (ReduceMean / GlobalAveragePool, so the features
are not rounded to int8) and everything after it, i.e. the heads; ``classifier_head`` and
``policy_head`` are not quantised at all (they are tiny and run on cached features).

``compare_precisions`` measures what quantisation changed against the fp32 graphs on held-out
frames: cosine of the features, argmax agreement of probs (labels) and q (actions), and the
accuracy of both where the frames carry labels.
"""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from export.parity import ImageSet, _argmax_agreement, cosine, ort_runner, run_chain
from scenepolicy.errors import UserError

log = logging.getLogger("scenepolicy.export")

QUANTISED_ROLES = ("backbone", "policy_backbone", "policy")
POOLING_OPS = ("ReduceMean", "GlobalAveragePool", "GlobalMaxPool", "ReduceMax")
# int8 vs fp32 on held-out frames: below this the quantised backbone is not trusted.
INT8_TOLERANCES = {"features_cosine_mean": 0.99, "features_cosine_min": 0.95}


class QuantisationError(UserError):
    pass


class FrameReader:
    """``CalibrationDataReader`` over a list of feed dicts (one small batch each)."""

    def __init__(self, feeds: Sequence[Mapping[str, np.ndarray]]):
        self._feeds = list(feeds)
        self._it = iter(self._feeds)

    def get_next(self):
        return next(self._it, None)

    def rewind(self):
        self._it = iter(self._feeds)

    def __len__(self):
        return len(self._feeds)


def _as_reader(feeds):
    from onnxruntime.quantization import CalibrationDataReader

    class _Reader(CalibrationDataReader):
        def __init__(self):
            self.inner = FrameReader(feeds)

        def get_next(self):
            return self.inner.get_next()

        def rewind(self):
            self.inner.rewind()

    return _Reader()


def float_tail_nodes(model) -> list[str]:
    """Names of the pooling nodes and every node downstream of them (kept in float)."""
    consumers: dict[str, list] = {}
    for node in model.graph.node:
        for i in node.input:
            consumers.setdefault(i, []).append(node)
    keep: dict[str, None] = {}
    stack = [n for n in model.graph.node if n.op_type in POOLING_OPS]
    if not stack:
        return []
    while stack:
        n = stack.pop()
        if n.name in keep:
            continue
        keep[n.name] = None
        for o in n.output:
            stack += consumers.get(o, [])
    return list(keep)


def _name_nodes(model) -> None:
    seen = set()
    for i, node in enumerate(model.graph.node):
        if not node.name or node.name in seen:
            node.name = f"{node.op_type}_{i}"
        seen.add(node.name)


def quantize_graph(fp32_path: str | Path, out_path: str | Path, calib_feeds: Sequence[Mapping[str, np.ndarray]],
                   method: str = "minmax") -> dict:
    """Quantise one graph; returns what was done (for the manifest)."""
    import onnx
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static

    if not calib_feeds:
        raise QuantisationError("int8 export needs calibration frames (pass --calib DIR with real frames)")
    fp32_path, out_path = Path(fp32_path), Path(out_path)
    model = onnx.load(str(fp32_path))
    _name_nodes(model)
    exclude = float_tail_nodes(model)
    if not exclude:
        raise QuantisationError(
            f"{fp32_path.name}: no pooling node ({'/'.join(POOLING_OPS)}) found, so the features' pooling "
            "cannot be kept in float; export the backbone with a global average pool at the end"
        )
    methods = {"minmax": CalibrationMethod.MinMax, "percentile": CalibrationMethod.Percentile,
               "entropy": CalibrationMethod.Entropy}
    with tempfile.TemporaryDirectory(prefix="scenepolicy-quant-") as tmp:
        named = Path(tmp) / "named.onnx"
        onnx.save_model(model, str(named))
        quantize_static(
            str(named),
            str(out_path),
            _as_reader(calib_feeds),
            quant_format=QuantFormat.QDQ,
            per_channel=True,
            activation_type=QuantType.QInt8,
            weight_type=QuantType.QInt8,
            nodes_to_exclude=exclude,
            calibrate_method=methods[method],
            extra_options={"CalibTensorRangeSymmetric": False},
        )
    q = onnx.load(str(out_path))
    n_q = sum(1 for n in q.graph.node if n.op_type == "QuantizeLinear")
    float_ops = sorted({n.op_type for n in q.graph.node if n.name in set(exclude)})
    return {
        "method": "static QDQ",
        "calibration": method,
        "per_channel": True,
        "activation_type": "int8",
        "weight_type": "int8",
        "n_quantize_nodes": n_q,
        "float_nodes": len(exclude),
        "float_ops": float_ops,
    }


def calibration_feeds(role: str, images: np.ndarray, fp32_paths: Mapping[str, str | Path], uses_prev_probs: bool,
                      batch: int = 8) -> list[dict]:
    """Feed dicts for one quantised role from real frames (pairs i, i+1 for the two-input policy)."""
    if role in ("backbone", "policy_backbone"):
        return [{"image": images[i : i + batch]} for i in range(0, len(images), batch)]
    if role == "policy":
        n = len(images)
        prev, cur = np.arange(n), (np.arange(n) + 1) % n
        feeds = {"image_prev": images[prev], "image_cur": images[cur]}
        if uses_prev_probs:
            run = ort_runner({k: fp32_paths[k] for k in ("backbone", "classifier_head")})
            feats = run("backbone", {"image": images})
            feeds["prev_probs"] = run("classifier_head", {"features": feats})[prev]
        return [{k: v[i : i + batch] for k, v in feeds.items()} for i in range(0, n, batch)]
    raise ValueError(f"role {role!r} is not quantised")


def compare_precisions(fp32_paths: Mapping[str, str | Path], int8_paths: Mapping[str, str | Path], images: ImageSet,
                       uses_prev_probs: bool, labels: Sequence[str] = ()) -> dict:
    """int8 bundle graphs vs the fp32 ones on ``images``: what quantisation changed."""
    roles = list(fp32_paths)
    ref = run_chain(ort_runner(fp32_paths), roles, images.arrays, uses_prev_probs)
    got = run_chain(ort_runner(int8_paths), roles, images.arrays, uses_prev_probs)
    rep: dict = {"reference": "fp32 ONNX graphs", **images.describe()}
    for key in ("features", "policy_features"):
        if key in ref:
            c = cosine(ref[key].astype(np.float64), got[key].astype(np.float64))
            rep[f"{key}_cosine_mean"] = float(c.mean())
            rep[f"{key}_cosine_min"] = float(c.min())
    rep["probs_max_abs_diff"] = float(np.abs(ref["probs"] - got["probs"]).max())
    rep["label_agreement"] = _argmax_agreement(ref["probs"], got["probs"])[0]
    if "q" in ref:
        rep["q_max_abs_diff"] = float(np.abs(ref["q"] - got["q"]).max())
        rep["action_agreement"] = _argmax_agreement(ref["q"], got["q"])[0]
    if images.labels is not None:
        known = images.labels >= 0
        y = images.labels[known]
        rep["accuracy_fp32"] = float((ref["probs"][known].argmax(-1) == y).mean())
        rep["accuracy_int8"] = float((got["probs"][known].argmax(-1) == y).mean())
        rep["accuracy_change"] = rep["accuracy_int8"] - rep["accuracy_fp32"]
    return rep


def check_int8(report: dict, tolerances: Mapping[str, float] | None = None) -> None:
    tol = dict(INT8_TOLERANCES, **(tolerances or {}))
    bad = []
    for key in ("features", "policy_features"):
        for stat in ("mean", "min"):
            k = f"{key}_cosine_{stat}"
            if k in report and not report[k] >= tol[f"features_cosine_{stat}"]:
                bad.append(f"{k} {report[k]:.4f} < {tol[f'features_cosine_{stat}']}")
    if bad:
        raise QuantisationError(
            f"int8 graphs drift from fp32 on {report['n_images']} frames from {report['source']}: {'; '.join(bad)} "
            "(calibrate on more / more typical real frames with --calib, or export fp32)"
        )
