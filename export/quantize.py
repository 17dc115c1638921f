"""Static INT8 quantisation (QDQ, per-channel weights) of the image graphs, calibrated on real frames.

What is quantised: the convolutional part of ``backbone``, ``policy_backbone`` and the two-input
``policy``, MinMax ranges by default (streamed: little memory). What stays float: the final pooling (ReduceMean / GlobalAveragePool, so the features
are not rounded to int8) and everything after it, i.e. the heads; the first few convolutions
from each image input (``leading_convs``: the most sensitive, and cheap); ``classifier_head`` and
``policy_head`` are not quantised at all (they are tiny and run on cached features).

``compare_precisions`` measures what quantisation changed against the fp32 graphs on held-out
frames: cosine of the features, argmax agreement of probs (labels) and q (actions), and the
accuracy of both where the frames carry labels.
"""

from __future__ import annotations

import contextlib
import io
import logging
import tempfile
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from scenepolicy.export.parity import ImageSet, _argmax_agreement, cosine, ort_runner, run_chain
from scenepolicy.errors import UserError

log = logging.getLogger("scenepolicy.export")

QUANTISED_ROLES = ("backbone", "policy_backbone", "policy")
POOLING_OPS = ("ReduceMean", "GlobalAveragePool", "GlobalMaxPool", "ReduceMax")
# int8 vs fp32 on held-out frames: below this the quantised backbone is not trusted.
INT8_TOLERANCES = {"features_cosine_mean": 0.98, "features_cosine_min": 0.90}


class QuantisationError(UserError):
    pass


class _DropPreprocessHint(logging.Filter):
    """onnxruntime.quantization logs, on the root logger, a hint to run its shape-inference
    pre-processing; the dynamo graphs already carry shapes and folded BN, so it is noise."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "pre-processing before quantization" not in record.getMessage()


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


def leading_convs(model, k: int) -> list[str]:
    """The first ``k`` Conv nodes reached from each graph input (breadth first), never all of a
    branch's convolutions. These stay float: on EfficientNet-Lite the BN-folded stem has
    high-gain channels whose int8 weights alone drop the features' cosine to fp32 to ~0.97, and
    the first blocks (112 and 56 px) are the most sensitive. Measured on the trained Lite0
    classifier, held-out test-home views: cosine 0.969 (k=3), 0.988-0.990 (k=9, the default),
    0.989 (k=15), all MinMax; 0.992 with k=9 and percentile calibration."""
    from collections import deque

    consumers: dict[str, list] = {}
    for n in model.graph.node:
        for i in n.input:
            consumers.setdefault(i, []).append(n)
    keep: list[str] = []
    for inp in model.graph.input:
        seen, order, queue = set(), [], deque(consumers.get(inp.name, []))
        while queue:
            n = queue.popleft()
            if id(n) in seen:
                continue
            seen.add(id(n))
            if n.op_type == "Conv":
                order.append(n.name)
            for o in n.output:
                queue.extend(consumers.get(o, []))
        if order:
            keep += [name for name in order[: min(k, len(order) - 1)] if name not in keep]
    return keep


def clip_range_overrides(model) -> dict[str, list[dict]]:
    """Quantisation ranges for tensors that only feed a constant Clip (ReLU6 and the like).

    Where ORT does not fold the Clip into the quantisation (e.g. a Clip left unquantised next to a
    quantised conv), the calibrated range of its input is the conv output *before* the clip:
    for EfficientNet-Lite's stem about [-87, 64], so the [0, 6] that survives the ReLU6 gets ~10
    int8 levels (features' cosine to fp32 ~0.85 in that case). Quantising the pre-clip tensor on
    the clip's own range is what fused conv+ReLU6 kernels do (TFLite).
    """
    from onnx import numpy_helper

    consts = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}
    for n in model.graph.node:
        if n.op_type == "Constant" and n.attribute and n.attribute[0].name == "value":
            consts[n.output[0]] = numpy_helper.to_array(n.attribute[0].t)
    n_consumers: dict[str, int] = {}
    for n in model.graph.node:
        for i in n.input:
            n_consumers[i] = n_consumers.get(i, 0) + 1
    graph_inputs = {i.name for i in model.graph.input}
    overrides: dict[str, list[dict]] = {}
    for n in model.graph.node:
        if n.op_type != "Clip" or len(n.input) < 3 or n.input[1] not in consts or n.input[2] not in consts:
            continue
        lo, hi = float(consts[n.input[1]].reshape(-1)[0]), float(consts[n.input[2]].reshape(-1)[0])
        x = n.input[0]
        if x in graph_inputs or n_consumers.get(x, 0) != 1 or not hi > lo:
            continue
        overrides[x] = [{"rmin": np.float32(lo), "rmax": np.float32(hi)}]
    return overrides


def _name_nodes(model) -> None:
    seen = set()
    for i, node in enumerate(model.graph.node):
        if not node.name or node.name in seen:
            node.name = f"{node.op_type}_{i}"
        seen.add(node.name)


FLOAT_FIRST_CONVS = 9


def quantize_graph(fp32_path: str | Path, out_path: str | Path, calib_feeds: Sequence[Mapping[str, np.ndarray]],
                   method: str = "minmax", float_first_convs: int = FLOAT_FIRST_CONVS) -> dict:
    """Quantise one graph; returns what was done (for the manifest)."""
    import onnx
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static

    if not calib_feeds:
        raise QuantisationError("int8 export needs calibration frames (pass --calib DIR with real frames)")
    fp32_path, out_path = Path(fp32_path), Path(out_path)
    model = onnx.load(str(fp32_path))
    _name_nodes(model)
    tail = float_tail_nodes(model)
    if not tail:
        raise QuantisationError(
            f"{fp32_path.name}: no pooling node ({'/'.join(POOLING_OPS)}) found, so the features' pooling "
            "cannot be kept in float; export the backbone with a global average pool at the end"
        )
    head = leading_convs(model, float_first_convs) if float_first_convs > 0 else []
    exclude = tail + [n for n in head if n not in tail]
    overrides = clip_range_overrides(model)
    extra = {"CalibTensorRangeSymmetric": False, "TensorQuantOverrides": overrides}
    if method == "minmax":  # fold ranges every few feeds instead of holding every activation of every frame
        # (ORT 1.32 raises "No data is collected" when the feed count is a multiple of this number)
        every = next((k for k in range(8, 1, -1) if len(calib_feeds) % k), None)
        if every:
            extra["CalibMaxIntermediateOutputs"] = every
    methods = {"minmax": CalibrationMethod.MinMax, "percentile": CalibrationMethod.Percentile,
               "entropy": CalibrationMethod.Entropy}
    with tempfile.TemporaryDirectory(prefix="scenepolicy-quant-") as tmp:
        named = Path(tmp) / "named.onnx"
        onnx.save_model(model, str(named))
        hint = _DropPreprocessHint()
        logging.getLogger().addFilter(hint)
        try:
            with contextlib.redirect_stdout(io.StringIO()):  # the histogram calibrators print progress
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
                    extra_options=extra,
                )
        finally:
            logging.getLogger().removeFilter(hint)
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
        "float_leading_convs": len(head),
        "clip_range_overrides": len(overrides),
    }


def calibration_feeds(role: str, images: np.ndarray, fp32_paths: Mapping[str, str | Path], uses_prev_probs: bool,
                      batch: int = 1) -> list[dict]:
    """Feed dicts for one quantised role from real frames (pairs i, i+1 for the two-input policy).

    One frame per feed by default: ORT's histogram calibrators (percentile, entropy) stack the
    batches and fail on a short last batch."""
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
