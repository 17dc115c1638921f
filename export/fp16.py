"""Make an fp16 bundle for GPUs (Jetson: TensorRT / CUDA execution providers) from an exported fp32 bundle.

    scenepolicy export fp16 models/NAME-fp32 models/NAME-fp16 --version 1.2.0 \
        --frames data/homes/test data/places5/val

Every graph's weights and arithmetic go to float16; inputs and outputs stay float32
(``keep_io_types``), so the service feeds it as any bundle. A parity check then runs the fp32 and
the fp16 graphs along the service's chain on real frames and measures what a robot would see
change: **label agreement** (argmax of the class probabilities) and **action agreement** (argmax
of the policy's Q values), plus feature cosine and the largest probability / Q differences. Below
the tolerances (label and action agreement >= 0.98, feature cosine min >= 0.99) no bundle is
written. The figures go into provenance.json (``fp16.agreement``) and are printed. The service
turns on TensorRT's fp16 mode for a bundle whose precision is fp16 (service/runtime.py).
No torch needed: ONNX and ONNX Runtime only.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path
from typing import Any, Mapping

from scenepolicy.bundle import MANIFEST, check_version, load_bundle
from scenepolicy.errors import UserError

FP16_TOLERANCES = {"label_agreement": 0.98, "action_agreement": 0.98, "features_cosine_min": 0.99}


class Fp16Error(UserError):
    """The fp16 graphs disagree with the fp32 ones beyond the tolerances."""


def convert_graph(src: str | Path, dst: str | Path) -> dict:
    """``src`` (fp32 ONNX) -> ``dst`` with float16 weights and arithmetic, float32 inputs/outputs."""
    import onnx
    from onnxruntime.transformers.float16 import convert_float_to_float16

    model = onnx.load(str(src))
    m16 = convert_float_to_float16(model, keep_io_types=True)
    onnx.save(m16, str(dst))
    return {"from": Path(src).name, "keep_io_types": True, "bytes_fp32": Path(src).stat().st_size,
            "bytes_fp16": Path(dst).stat().st_size}


def compare(fp32_paths: Mapping[str, Path], fp16_paths: Mapping[str, Path], images, uses_prev_probs: bool) -> dict:
    """fp16 vs fp32 along the service's chain: label and action agreement, feature cosine, max diffs."""
    from scenepolicy.export.quantize import compare_precisions

    rep = compare_precisions(fp32_paths, fp16_paths, images, uses_prev_probs)
    return {k.replace("int8", "fp16"): v for k, v in rep.items()}


def check(report: dict, tolerances: Mapping[str, float] | None = None) -> None:
    tol = dict(FP16_TOLERANCES, **(tolerances or {}))
    bad = []
    for key, limit in (("label_agreement", tol["label_agreement"]), ("action_agreement", tol["action_agreement"]),
                       ("features_cosine_min", tol["features_cosine_min"]),
                       ("policy_features_cosine_min", tol["features_cosine_min"])):
        if key in report and not report[key] >= limit:
            bad.append(f"{key} {report[key]:.4f} < {limit}")
    if bad:
        raise Fp16Error(f"fp16 graphs disagree with fp32 on {report['n_images']} frames from {report['source']}: "
                        f"{'; '.join(bad)} (keep this bundle fp32, or lower the tolerance knowingly with --min-agreement)")


def fp16_bundle(src: str | Path, out_dir: str | Path, frames: Any, *, n_frames: int = 64,
                tolerances: Mapping[str, float] | None = None, version: str | None = None,
                command: str | None = None) -> tuple[Path, dict]:
    """Write the fp16 bundle of the fp32 bundle ``src`` into ``out_dir`` after the parity check on
    ``frames`` (folders of photos or homes, or preprocessed arrays). ``version``: the fp16 bundle's
    (default: the fp32 bundle's). Returns (out_dir, agreement)."""
    from scenepolicy.export import provenance as P
    from scenepolicy.export.parity import load_image_set

    src, out_dir = Path(src), Path(out_dir)
    b = load_bundle(src)
    if b.precision != "fp32":
        raise UserError(f"{src}: bundle is {b.precision}; make the fp16 bundle from an fp32 one (scenepolicy export without --int8)")
    if src.resolve() == out_dir.resolve():
        raise UserError(f"{out_dir}: write the fp16 bundle to another folder than its fp32 source")
    if frames is None:
        raise UserError("the fp16 parity check needs real frames: pass --frames DIR [DIR ...]")
    if out_dir.exists() and any(out_dir.iterdir()) and not (out_dir / MANIFEST).exists():
        raise UserError(f"{out_dir} exists and is not a bundle: pick an empty or new folder")
    if version is not None:
        check_version(version)
    images = load_image_set(frames, b.input_spec, limit=n_frames, labels=b.labels)
    m = b.manifest.model_dump(mode="json", exclude_none=True)
    prov = b.read_provenance()
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.tmp-", dir=out_dir.parent))
    try:
        fp32_paths = {role: b.graph_path(role) for role in b.roles}
        fp16_paths = {role: tmp / f"{role}.fp16.onnx" for role in b.roles}
        graphs = {role: convert_graph(fp32_paths[role], fp16_paths[role]) for role in b.roles}
        agreement = compare(fp32_paths, fp16_paths, images, b.uses_prev_probs)
        check(agreement, tolerances)
        for role, g in m["graphs"].items():
            g.update(file=fp16_paths[role].name, precision="fp16")
        m["precision"] = "fp16"
        if version is not None:
            m["version"] = version
        prov["fp16"] = P.relative(P.jsonable({"graphs": graphs, "frames": images.describe(), "agreement": agreement,
                                               "tolerances": dict(FP16_TOLERANCES, **(tolerances or {}))}))
        prov["steps"] = list(prov.get("steps") or []) + [
            P.step(command, via=None if command else "scenepolicy.export.fp16.fp16_bundle", out_dir=out_dir)]
        prov["exported_with"] = {**(prov.get("exported_with") or {}), **P.tool_versions("onnx", "onnxruntime")}
        P.write_bundle_files(tmp, m, prov)      # manifest, provenance and the NOTICE of the fp16 bundle
        load_bundle(tmp)
        if out_dir.exists():
            shutil.rmtree(out_dir)
        tmp.rename(out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir, agreement


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("src", help="an fp32 bundle folder")
    ap.add_argument("out", help="the fp16 bundle folder to write")
    ap.add_argument("--version", required=True,
                    help="the fp16 bundle's version, Semantic Versioning (e.g. 1.2.0): what the service reports")
    ap.add_argument("--frames", nargs="+", required=True, help="folders of real frames (photos by label folder, or homes)")
    ap.add_argument("--n-frames", type=int, default=64)
    ap.add_argument("--min-agreement", type=float, default=None,
                    help="label and action agreement required (default %.2f)" % FP16_TOLERANCES["label_agreement"])


def run(args: argparse.Namespace) -> int:
    from scenepolicy.export.provenance import command_line

    tol = None if args.min_agreement is None else {"label_agreement": args.min_agreement, "action_agreement": args.min_agreement}
    out, rep = fp16_bundle(args.src, args.out, args.frames, n_frames=args.n_frames, tolerances=tol,
                           version=check_version(args.version),
                           command=command_line("scenepolicy export fp16", args, positional=("src", "out")))
    figures = ", ".join(f"{k} {v:.4f}" for k, v in rep.items() if isinstance(v, float))
    print(f"fp16 bundle {out} on {rep['n_images']} frames from {rep['source']}: {figures}")
    return 0
