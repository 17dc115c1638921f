"""Build a model bundle (``scenepolicy.bundle``) from a trained classifier and policy.

Graphs written (roles and tensor names of ``scenepolicy/bundle/schema.py``):

- shared-backbone policy: ``backbone`` (classifier's), ``classifier_head``, ``policy_head``, and
  ``policy_backbone`` only when the policy fine-tuned a backbone of its own;
- two-input policy: ``policy`` (image_prev, image_cur[, prev_probs] -> q), plus ``backbone`` +
  ``classifier_head`` for the classifier.

Every fp32 graph is checked against torch on the parity frames (``export.parity``); with
``int8=True`` the image graphs are quantised on the calibration frames (``export.quantize``) and
compared with fp32. The bundle is assembled in a temporary folder next to ``out_dir`` and only
moved into place once ``load_bundle`` accepts it, so a failed export leaves the old bundle alone.

What the service needs goes to ``manifest.json`` (``scenepolicy.bundle.Manifest``); how the bundle
was made (the command, the checkpoints and data, parity and int8 figures, training configs) to
``provenance.json``, and the ``NOTICE`` is generated from both (``export.provenance``).
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from scenepolicy.training.onnx_graphs import (
    BackboneGraph,
    ClassifierHeadGraph,
    ExportError,
    PolicyBackboneGraph,
    PolicyHeadGraph,
    PolicyHeadProbsGraph,
    TwoInputPolicyGraph,
    TwoInputPolicyProbsGraph,
    export_graph,
)
from scenepolicy.export.parity import ImageSet, check_parity, load_image_set
from scenepolicy.export.quantize import (
    FLOAT_FIRST_CONVS,
    QUANTISED_ROLES,
    calibration_feeds,
    check_int8,
    compare_precisions,
    quantize_graph,
)
from scenepolicy.export import provenance as P
from scenepolicy.bundle import MANIFEST, POLICY_KINDS, check_version, load_bundle
from scenepolicy.errors import UserError
from scenepolicy.labelling import LabellingRule
from scenepolicy.preprocess import InputSpec

log = logging.getLogger("scenepolicy.export")


def _same_weights(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    if a is b:
        return True
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(sa[k].shape == sb[k].shape and torch.equal(sa[k], sb[k]) for k in sa)


def _check_models(classifier, policy) -> tuple[tuple[str, ...], InputSpec, str, bool, LabellingRule]:
    for attr in ("backbone", "head", "labels", "input_spec"):
        if not hasattr(classifier, attr):
            raise UserError(f"classifier object lacks .{attr} (expected training.classifier.SceneClassifier)")
    labels = tuple(classifier.labels)
    spec = classifier.input_spec
    if isinstance(spec, dict):
        spec = InputSpec.from_dict(spec)
    kind = getattr(policy, "policy_kind", None)
    if kind not in POLICY_KINDS:
        raise UserError(f"policy.policy_kind is {kind!r}; expected one of {POLICY_KINDS}")
    if kind == "shared_backbone" and not hasattr(policy, "head"):
        raise UserError("shared_backbone policy lacks .head(f_prev, f_cur[, prev_probs])")
    plabels = tuple(getattr(policy, "labels", None) or ())
    if plabels and plabels != labels:
        raise UserError(
            f"policy was trained with labels {list(plabels)} but the classifier has {list(labels)}: "
            "export the classifier the policy was trained on"
        )
    labelling = getattr(policy, "labelling", None) or LabellingRule()
    if isinstance(labelling, dict):
        labelling = LabellingRule.from_dict(labelling)
    return labels, spec, kind, bool(getattr(policy, "uses_prev_probs", False)), labelling


def _graph_modules(classifier, policy, kind: str, uses_prev_probs: bool) -> dict[str, torch.nn.Module]:
    mods: dict[str, torch.nn.Module] = {
        "backbone": BackboneGraph(classifier.backbone),
        "classifier_head": ClassifierHeadGraph(classifier.head),
    }
    if kind == "shared_backbone":
        own = getattr(policy, "backbone", None)
        if own is not None and not _same_weights(own, classifier.backbone):
            mods["policy_backbone"] = PolicyBackboneGraph(policy)
        mods["policy_head"] = PolicyHeadProbsGraph(policy) if uses_prev_probs else PolicyHeadGraph(policy)
    else:
        mods["policy"] = TwoInputPolicyProbsGraph(policy) if uses_prev_probs else TwoInputPolicyGraph(policy)
    for m in mods.values():
        m.eval()
    return mods


_TENSORS = {
    "backbone": (("image",), ("features",)),
    "policy_backbone": (("image",), ("features",)),
    "classifier_head": (("features",), ("probs",)),
    "policy_head": (("f_prev", "f_cur", "prev_probs"), ("q",)),
    "policy": (("image_prev", "image_cur", "prev_probs"), ("q",)),
}


def _example_inputs(mods, spec: InputSpec, n_labels: int) -> dict[str, tuple[tuple[str, ...], tuple]]:
    g = torch.Generator().manual_seed(0)
    img = torch.randn(2, 3, spec.height, spec.width, generator=g)
    with torch.no_grad():
        feats = mods["backbone"](img)
        pfeats = mods["policy_backbone"](img) if "policy_backbone" in mods else feats
    if feats.ndim != 2:
        raise ExportError(f"backbone must return (N, D) features, returned shape {tuple(feats.shape)}")
    probs = torch.softmax(torch.randn(2, n_labels, generator=g), -1)
    out = {}
    for role in mods:
        names = _TENSORS[role][0]
        if role in ("policy_head", "policy") and not isinstance(mods[role], (PolicyHeadProbsGraph, TwoInputPolicyProbsGraph)):
            names = names[:2]
        values = {"image": img, "features": feats, "f_prev": pfeats, "f_cur": pfeats.flip(0),
                  "image_prev": img, "image_cur": img.flip(0), "prev_probs": probs}
        out[role] = (names, tuple(values[n] for n in names))
    return out


def _prepare_out_dir(out_dir: Path) -> None:
    if out_dir.exists():
        if not out_dir.is_dir():
            raise UserError(f"{out_dir}: exists and is not a folder; choose another --out")
        contents = list(out_dir.iterdir())
        if contents and not (out_dir / MANIFEST).is_file():
            raise UserError(f"{out_dir}: folder is not empty and not a bundle; refusing to overwrite it (choose another --out)")


def _swap_in(tmp: Path, out_dir: Path) -> None:
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(tmp, 0o777 & ~mask)  # mkdtemp made it 0700: a bundle is read by other users (a container's service user)
    old = None
    if out_dir.exists():
        old = out_dir.with_name(f".{out_dir.name}.old-{os.getpid()}")
        out_dir.rename(old)
    tmp.rename(out_dir)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def build_bundle(
    classifier,
    policy,
    out_dir: str | Path,
    *,
    version: str,
    int8: bool = False,
    calib_images: Any = None,
    parity_images: Any = None,
    training_info: dict | None = None,
    sources: dict | None = None,
    evaluation: dict | None = None,
    name: str | None = None,
    command: str | None = None,
    n_parity: int = 64,
    n_calib: int = 128,
    tolerances: dict | None = None,
    int8_tolerances: dict | None = None,
    calibration_method: str = "minmax",
    float_first_convs: int = FLOAT_FIRST_CONVS,
) -> Path:
    """Export, verify (and optionally quantise) ``classifier`` + ``policy`` into ``out_dir``.

    ``version``: the bundle's version (Semantic Versioning), what the service reports.
    ``parity_images`` / ``calib_images``: a folder (or list of folders) of real frames, an
    ``ImageSet`` or a preprocessed array ``(N,3,H,W)``. Parity frames are required: an export is
    never written unchecked. ``training_info`` (the checkpoints' records), ``sources`` (what was
    read), ``evaluation`` and ``command`` (the command line that runs this) go to
    provenance.json. Returns the bundle folder.
    """
    out_dir = Path(out_dir)
    check_version(version, "version")
    labels, spec, kind, uses_prev_probs, labelling = _check_models(classifier, policy)
    if parity_images is None:
        raise UserError("parity frames are required to verify the export (pass --parity DIR with real frames from the data)")
    if int8 and calib_images is None:
        raise UserError("--int8 needs calibration frames: pass --calib DIR with real frames (not noise)")
    _prepare_out_dir(out_dir)
    parity_set = load_image_set(parity_images, spec, limit=n_parity, labels=labels)
    calib_set = load_image_set(calib_images, spec, limit=n_calib, labels=labels) if int8 else None

    modes = [m.training for m in (classifier.backbone, classifier.head)]
    was_training = getattr(policy, "training", False)
    mods = _graph_modules(classifier, policy, kind, uses_prev_probs)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.tmp-", dir=out_dir.parent))
    try:
        fp32_dir = tmp / "fp32" if int8 else tmp
        examples = _example_inputs(mods, spec, len(labels))
        exported = {}
        for role, module in mods.items():
            in_names, args = examples[role]
            t0 = time.perf_counter()
            exported[role] = export_graph(module, args, in_names, _TENSORS[role][1], fp32_dir / f"{role}.onnx")
            log.info("exported %s (%s, %.1f s)", role, exported[role].exporter, time.perf_counter() - t0)
        paths = {role: e.path for role, e in exported.items()}
        parity = check_parity(mods, paths, parity_set, uses_prev_probs, tolerances)
        log.info("parity vs torch on %d frames: %s", len(parity_set),
                 ", ".join(f"{k} max|d| {v['max_abs_diff']:.2g}" for k, v in parity["outputs"].items()))

        manifest: dict[str, Any] = {
            "name": name or out_dir.name,
            "version": str(version),
            "labels": list(labels),
            "input": spec.to_dict(),
            "policy": {"kind": kind},
            "labelling": labelling.to_dict(),
            "precision": "fp32",
            "graphs": {role: {"file": e.path.name, "precision": "fp32"} for role, e in exported.items()},
        }
        training = P.relative(P.jsonable(training_info or {}))
        if getattr(policy, "variant", None) and isinstance(training.setdefault("policy", {}), dict):
            training["policy"].setdefault("variant", policy.variant)
        networks, data = P.describe(manifest, training)
        provenance: dict[str, Any] = {
            "created": P.now(),
            "steps": [P.step(command, via=None if command else "scenepolicy.export.bundle_builder.build_bundle",
                             out_dir=out_dir)],
            "networks": networks,
            "data": data,
            "sources": P.relative(P.jsonable(sources or {})),
            "graphs": {role: {k: v for k, v in (("exporter", e.exporter), ("fallback_reason", e.fallback_reason)) if v}
                       for role, e in exported.items()},
            "parity": parity,
            "training": training,
            "evaluation": P.jsonable(evaluation) if evaluation else None,
            "exported_with": P.tool_versions(),
        }
        P.write_bundle_files(fp32_dir, manifest, provenance)
        load_bundle(fp32_dir)
        if int8:
            _quantize_into(fp32_dir, tmp, calib_set, parity_set, int8_tolerances, calibration_method, float_first_convs)
            shutil.rmtree(fp32_dir)
        load_bundle(tmp)  # the reader's own checks, before anything replaces the old bundle
        _swap_in(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        for m, t in zip((classifier.backbone, classifier.head), modes):
            m.train(t)
        if hasattr(policy, "train"):
            policy.train(was_training)
    return out_dir


def _quantize_into(src: Path, dst: Path, calib_set: ImageSet, held_out: ImageSet, int8_tolerances, method: str,
                   float_first_convs: int = FLOAT_FIRST_CONVS, version: str | None = None,
                   new_step: dict | None = None) -> None:
    """Write into ``dst`` the int8 bundle made from the fp32 bundle ``src`` (a different folder);
    ``new_step``: the record of the command that quantises, when it is not the one that exported."""
    b = load_bundle(src)
    if b.precision != "fp32":
        raise UserError(f"{src}: bundle is already {b.precision}; quantise an fp32 bundle")
    m = b.manifest.model_dump(mode="json", exclude_none=True)
    prov = b.read_provenance()
    fp32_paths = {role: b.graph_path(role) for role in b.roles}
    final_paths = dict(fp32_paths)
    quant: dict[str, Any] = {"graphs": {}}
    for role in [r for r in QUANTISED_ROLES if r in fp32_paths]:
        feeds = calibration_feeds(role, calib_set.arrays, fp32_paths, b.uses_prev_probs)
        final_paths[role] = dst / f"{role}.int8.onnx"
        quant["graphs"][role] = quantize_graph(fp32_paths[role], final_paths[role], feeds, method, float_first_convs)
    quant["calibration_frames"] = calib_set.describe()
    quant["agreement"] = compare_precisions(fp32_paths, final_paths, held_out, b.uses_prev_probs, b.labels)
    if held_out.files and calib_set.files:
        quant["agreement"]["frames_disjoint_from_calibration"] = not (set(held_out.files) & set(calib_set.files))
    check_int8(quant["agreement"], int8_tolerances)
    log.info("int8 vs fp32 on %d frames: %s", quant["agreement"]["n_images"],
             ", ".join(f"{k} {v:.4f}" for k, v in quant["agreement"].items() if isinstance(v, float)))
    for role, g in m["graphs"].items():
        if role in quant["graphs"]:
            g.update(file=final_paths[role].name, precision="int8")
        else:
            shutil.copy2(fp32_paths[role], dst / g["file"])
    m["precision"] = "int8"
    if version is not None:
        m["version"] = str(version)
    prov["quantization"] = P.relative(P.jsonable(quant))
    if "parity" in prov:
        prov["parity"]["graphs"] = "fp32, before int8 quantisation (int8 vs fp32: quantization.agreement)"
    if new_step is not None:
        prov["steps"] = list(prov.get("steps") or []) + [new_step]
    P.write_bundle_files(dst, m, prov)


def quantize_bundle(
    src: str | Path,
    out_dir: str | Path,
    calib_images: Any,
    *,
    held_out_images: Any = None,
    n_calib: int = 128,
    n_held_out: int = 64,
    int8_tolerances: dict | None = None,
    calibration_method: str = "minmax",
    float_first_convs: int = FLOAT_FIRST_CONVS,
    version: str | None = None,
    command: str | None = None,
) -> Path:
    """An int8 bundle from an exported fp32 bundle (no torch needed): quantise its image graphs on
    ``calib_images`` and compare with fp32 on ``held_out_images`` (default: the calibration frames).
    ``version``: the int8 bundle's version (default: the fp32 bundle's)."""
    src, out_dir = Path(src), Path(out_dir)
    if version is not None:
        check_version(version, "version")
    b = load_bundle(src)
    if src.resolve() == out_dir.resolve():
        raise UserError(f"{out_dir}: write the int8 bundle to another folder than its fp32 source")
    if calib_images is None:
        raise UserError("int8 quantisation needs calibration frames: pass real frames (not noise)")
    _prepare_out_dir(out_dir)
    calib = load_image_set(calib_images, b.input_spec, limit=n_calib, labels=b.labels)
    held = calib if held_out_images is None else load_image_set(held_out_images, b.input_spec, limit=n_held_out, labels=b.labels)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.tmp-", dir=out_dir.parent))
    try:
        step = P.step(command, via=None if command else "scenepolicy.export.bundle_builder.quantize_bundle",
                      out_dir=out_dir)
        _quantize_into(src, tmp, calib, held, int8_tolerances, calibration_method, float_first_convs, version, step)
        load_bundle(tmp)
        _swap_in(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir
