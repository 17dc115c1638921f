"""Export torch modules to single-file ONNX graphs with the tensor names of ``scenepolicy.bundle``.

One graph per role, opset 18, dynamic batch dimension ``N``, weights inside the ``.onnx`` file
(``external_data=False``). torch 2.13's dynamo exporter (which needs ``onnxscript``) is used;
only if it fails for a module does this fall back to the legacy TorchScript exporter, with a
logged warning that says why.

The wrappers below turn the training-side modules into exactly the graphs the service runs:
the classifier head graph ends in a softmax (``probs``), the policy head takes the cached
features, the two-input policy takes both images.
"""

from __future__ import annotations

import contextlib
import io
import logging
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import torch
from torch import nn

from scenepolicy.errors import UserError

OPSET = 18
BATCH_DIM = "N"
log = logging.getLogger("scenepolicy.export")

# torch's ONNX registry logs a warning per missing torchvision op on every export; torchvision is
# not a dependency of this project, so those lines are noise.
logging.getLogger("torch.onnx._internal.exporter._registration").setLevel(logging.ERROR)
for _name in ("onnxscript", "onnx_ir"):  # per-pass INFO lines of the graph optimiser
    logging.getLogger(_name).setLevel(logging.WARNING)


class ExportError(UserError):
    """A module could not be exported (or its graph is not what the bundle needs)."""


# --------------------------------------------------------------------------------------------
# Wrappers: training modules -> bundle graph roles
# --------------------------------------------------------------------------------------------


class BackboneGraph(nn.Module):
    """``image`` (N,3,H,W) -> ``features`` (N,D)."""

    def __init__(self, backbone: nn.Module):
        super().__init__()
        self.backbone = backbone

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.backbone(image)


class PolicyBackboneGraph(nn.Module):
    """``image`` -> ``features`` of a shared-backbone policy that fine-tuned its own backbone
    (``policy.features(image)`` where the policy has it, else ``policy.backbone(image)``)."""

    def __init__(self, policy: nn.Module):
        super().__init__()
        self.policy = policy

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        if hasattr(self.policy, "features"):
            return self.policy.features(image)
        return self.policy.backbone(image)


class ClassifierHeadGraph(nn.Module):
    """``features`` (N,D) -> ``probs`` (N,C): the classifier's head followed by a softmax."""

    def __init__(self, head: nn.Module):
        super().__init__()
        self.head = head

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return torch.softmax(self.head(features), dim=-1)


class PolicyHeadGraph(nn.Module):
    """``f_prev``, ``f_cur`` (N,D) -> ``q`` (N,6) (shared backbone, no class probabilities)."""

    def __init__(self, policy: nn.Module):
        super().__init__()
        self.policy = policy

    def forward(self, f_prev: torch.Tensor, f_cur: torch.Tensor) -> torch.Tensor:
        return self.policy.head(f_prev, f_cur)


class PolicyHeadProbsGraph(nn.Module):
    """``f_prev``, ``f_cur`` (N,D), ``prev_probs`` (N,C) -> ``q`` (N,6)."""

    def __init__(self, policy: nn.Module):
        super().__init__()
        self.policy = policy

    def forward(self, f_prev: torch.Tensor, f_cur: torch.Tensor, prev_probs: torch.Tensor) -> torch.Tensor:
        return self.policy.head(f_prev, f_cur, prev_probs)


class TwoInputPolicyGraph(nn.Module):
    """``image_prev``, ``image_cur`` (N,3,H,W) -> ``q`` (N,6)."""

    def __init__(self, policy: nn.Module):
        super().__init__()
        self.policy = policy

    def forward(self, image_prev: torch.Tensor, image_cur: torch.Tensor) -> torch.Tensor:
        return self.policy(image_prev, image_cur)


class TwoInputPolicyProbsGraph(nn.Module):
    """``image_prev``, ``image_cur`` (N,3,H,W), ``prev_probs`` (N,C) -> ``q`` (N,6)."""

    def __init__(self, policy: nn.Module):
        super().__init__()
        self.policy = policy

    def forward(self, image_prev: torch.Tensor, image_cur: torch.Tensor, prev_probs: torch.Tensor) -> torch.Tensor:
        return self.policy(image_prev, image_cur, prev_probs)


# --------------------------------------------------------------------------------------------
# Export
# --------------------------------------------------------------------------------------------


@dataclass
class ExportedGraph:
    path: Path
    inputs: dict[str, list] = field(default_factory=dict)  # name -> shape, "N" for the batch
    outputs: dict[str, list] = field(default_factory=dict)
    exporter: str = "dynamo"
    opset: int = OPSET
    fallback_reason: str | None = None


_REGISTRIES: dict = {}


@contextlib.contextmanager
def _reuse_onnx_registry():
    """Build torch's ATen -> ONNX registry once per process instead of once per export.

    ``torch.onnx.export`` rebuilds it from torchlib on every call (about 1 s here, most of the
    export time of a small graph); it is only read during an export unless a
    ``custom_translation_table`` is passed, which this module never does. Patched only for the
    duration of our own export call, and skipped if torch's internals look different.
    """
    try:
        from torch.onnx._internal.exporter import _registration
    except ImportError:
        yield
        return
    cls = getattr(_registration, "ONNXRegistry", None)
    orig = cls.__dict__.get("from_torchlib") if cls is not None else None
    if not isinstance(orig, classmethod):
        yield
        return

    def cached(klass, *args, **kwargs):
        key = (klass, args, tuple(sorted(kwargs.items())))
        if key not in _REGISTRIES:
            _REGISTRIES[key] = orig.__func__(klass, *args, **kwargs)
        return _REGISTRIES[key]

    cls.from_torchlib = classmethod(cached)
    try:
        yield
    finally:
        cls.from_torchlib = orig


def _dynamo_export(module, args, path, input_names, output_names, opset):
    batch = torch.export.Dim(BATCH_DIM, min=1, max=4096)
    dynamic_shapes = tuple({0: batch} for _ in args)
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()), _reuse_onnx_registry():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            module,
            args,
            str(path),
            dynamo=True,
            external_data=False,
            opset_version=opset,
            input_names=list(input_names),
            output_names=list(output_names),
            dynamic_shapes=dynamic_shapes,
            optimize=True,
            verbose=False,
        )


def _legacy_export(module, args, path, input_names, output_names, opset):
    dynamic_axes = {name: {0: BATCH_DIM} for name in list(input_names) + list(output_names)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            module,
            args,
            str(path),
            dynamo=False,
            opset_version=opset,
            input_names=list(input_names),
            output_names=list(output_names),
            dynamic_axes=dynamic_axes,
            do_constant_folding=True,
        )


def _shape_of(value_info) -> list:
    dims = []
    for d in value_info.type.tensor_type.shape.dim:
        if d.HasField("dim_value"):
            dims.append(int(d.dim_value))
        else:
            dims.append(d.dim_param or "?")
    return dims


def _finalise(path: Path, input_names: Sequence[str], output_names: Sequence[str], opset: int) -> tuple[dict, dict]:
    """Check names and opset, name the batch dimension ``N`` everywhere, store in one file."""
    import onnx

    model = onnx.load(str(path))
    got_in = [i.name for i in model.graph.input]
    got_out = [o.name for o in model.graph.output]
    if got_in != list(input_names) or got_out != list(output_names):
        raise ExportError(
            f"{path}: exported graph has inputs {got_in} and outputs {got_out}, "
            f"expected {list(input_names)} -> {list(output_names)}"
        )
    ai_onnx = [o.version for o in model.opset_import if o.domain in ("", "ai.onnx")]
    if ai_onnx != [opset]:
        raise ExportError(f"{path}: exported with opset {ai_onnx}, expected {opset}")
    for vi in list(model.graph.input) + list(model.graph.output):
        dims = vi.type.tensor_type.shape.dim
        if not dims:
            raise ExportError(f"{path}: tensor {vi.name!r} has no shape")
        if dims[0].HasField("dim_value") and dims[0].dim_value != 0:
            raise ExportError(f"{path}: tensor {vi.name!r} has a fixed batch size {dims[0].dim_value}")
        dims[0].dim_param = BATCH_DIM
    onnx.checker.check_model(model, full_check=True)
    onnx.save_model(model, str(path), save_as_external_data=False)
    return ({vi.name: _shape_of(vi) for vi in model.graph.input}, {vi.name: _shape_of(vi) for vi in model.graph.output})


def _failure_reason(e: BaseException) -> str:
    """The root cause of an exporter failure in one line (torch wraps it in generic errors)."""
    import re

    chain = [e]
    while chain[-1].__cause__ is not None and len(chain) < 10:
        chain.append(chain[-1].__cause__)
    root = chain[-1]
    lines = [re.sub(r"\x1b\[[0-9;]*m", "", ln).strip() for ln in str(root).splitlines()]
    lines = [ln for ln in lines if ln]
    return f"{type(root).__name__}: {lines[0] if lines else ''}"[:300]


def export_graph(
    module: nn.Module,
    example_inputs: Sequence[torch.Tensor],
    input_names: Sequence[str],
    output_names: Sequence[str],
    path: str | Path,
    *,
    opset: int = OPSET,
    allow_legacy: bool = True,
) -> ExportedGraph:
    """Export ``module(*example_inputs)`` to ``path`` (one self-contained .onnx file).

    ``example_inputs`` should have a batch of at least 2 so the batch dimension stays symbolic.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    module = module.eval()
    args = tuple(example_inputs)
    if any(a.shape[0] < 2 for a in args):
        raise ValueError("example inputs need a batch of >= 2 so the exported batch dimension stays dynamic")
    with torch.no_grad():
        out = module(*args)
    if not isinstance(out, torch.Tensor) or out.shape[0] != args[0].shape[0]:
        raise ExportError(f"{path.name}: module must return one tensor with the batch first, got {type(out).__name__}")
    exporter, reason = "dynamo", None
    try:
        _dynamo_export(module, args, path, input_names, output_names, opset)
    except Exception as e:  # noqa: BLE001 - any exporter failure: say why, then fall back
        reason = _failure_reason(e)
        if not allow_legacy:
            raise ExportError(f"{path.name}: the dynamo ONNX exporter failed ({reason})") from e
        log.warning(
            "dynamo ONNX exporter failed for %s (%s); falling back to the legacy TorchScript exporter",
            path.name,
            reason,
        )
        exporter = "legacy"
        for leftover in (path, path.with_name(path.name + ".data")):
            leftover.unlink(missing_ok=True)
        try:
            _legacy_export(module, args, path, input_names, output_names, opset)
        except Exception as e2:  # noqa: BLE001
            raise ExportError(
                f"{path.name}: both ONNX exporters failed (dynamo: {reason}; legacy: {type(e2).__name__}: {e2})"
            ) from e2
    side = path.with_name(path.name + ".data")
    if side.exists():
        raise ExportError(f"{path}: exporter wrote external data {side.name}; expected one self-contained file")
    inputs, outputs = _finalise(path, input_names, output_names, opset)
    return ExportedGraph(path=path, inputs=inputs, outputs=outputs, exporter=exporter, opset=opset, fallback_reason=reason)


def export_lookaround_head(net: nn.Module, state_dim: int, path: str | Path) -> ExportedGraph:
    """The gated policy's head (``state`` -> ``q``): the graph a gated bundle serves, and the one
    ``scenepolicy eval`` runs a training checkpoint through, so both time the same work."""
    return export_graph(net, [torch.zeros(2, state_dim)], ["state"], ["q"], path)
