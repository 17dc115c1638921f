"""Export a trained policy and classifier to a verified ONNX bundle (``models/NAME``).

Writes the graphs the service runs (shared backbone: backbone + classifier_head + policy_head;
two-input: policy + backbone + classifier_head), checks them against torch on real frames
(--parity, required), optionally quantises the image graphs to int8 calibrated on real frames
(--int8 --calib). manifest.json says what the service needs; provenance.json records this
command, the checkpoints, the parity and int8 figures and the training configs; the NOTICE is
generated from both. ``scenepolicy export gated`` builds the gated bundle on top of such a bundle;
``scenepolicy export migrate-manifest DIR`` converts a bundle of manifest format 1 in place.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

from scenepolicy.bundle import check_version
from scenepolicy.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--policy", required=True, metavar="CKPT", help="policy checkpoint (scenepolicy train policy)")
    parser.add_argument("--classifier", required=True, metavar="CKPT", help="classifier checkpoint (scenepolicy train classifier)")
    parser.add_argument("--out", required=True, metavar="DIR", help="bundle folder to write, e.g. models/default")
    parser.add_argument("--parity", nargs="+", metavar="DIR", default=None,
                        help="real frames for the ORT-vs-torch check: a photo folder, a home or a folder of homes "
                             "(default: the --calib folders)")
    parser.add_argument("--int8", action="store_true", help="quantise the image graphs to int8 (static QDQ, per-channel)")
    parser.add_argument("--calib", nargs="+", metavar="DIR", default=None, help="real frames for int8 calibration")
    parser.add_argument("--n-parity", type=int, default=64, help="frames used for the parity check (default 64)")
    parser.add_argument("--n-calib", type=int, default=128, help="frames used for calibration (default 128)")
    parser.add_argument("--calibration-method", choices=("minmax", "percentile", "entropy"), default="minmax",
                        help="int8 activation ranges: minmax (default; streams, little memory) or percentile "
                             "(99.999%%: a little closer to fp32, but holds every activation of every calibration "
                             "frame: ~70 MB per 224-px Lite0 frame) or entropy")
    parser.add_argument("--float-convs", type=int, default=None, metavar="K",
                        help="int8: keep the first K convolutions from each image input in float (default 9)")
    parser.add_argument("--atol", type=float, default=None, help="parity tolerance on features/probs/q (default 1e-3)")
    parser.add_argument("--name", default=None, help="bundle name (default: the --out folder name)")
    parser.add_argument("--version", required=True,
                        help="bundle version, Semantic Versioning (e.g. 1.2.0): what the service reports; raise it for every rebuild")
    parser.add_argument("--evaluation", metavar="JSON", default=None, help="evaluation figures to record in provenance.json")
    parser.add_argument("--training-info", metavar="JSON", default=None,
                        help="extra training facts (data, seeds) to record in provenance.json")


def read_json_file(path: str | Path, what: str) -> Any:
    """The parsed JSON of the file a flag (``what``) names; a UserError naming the file otherwise."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"{p}: {what} file not found")
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise UserError(f"{p}: {what} is not valid JSON ({e})") from None


def _read_json(path: str | None, what: str) -> dict:
    if path is None:
        return {}
    d = read_json_file(path, what)
    if not isinstance(d, dict):
        raise UserError(f"{path}: {what} must be a JSON object")
    return d


def _peek_checkpoint(path: str, expected_kind: str, how: str) -> dict:
    """Read a checkpoint dict and check its kind, with a message that says what to pass instead."""
    from scenepolicy.training.checkpoints import read_torch_file

    p = Path(path)
    ckpt = read_torch_file(p, f"{expected_kind} checkpoint", how)
    kind = ckpt.get("kind") if isinstance(ckpt, dict) else None
    if kind != expected_kind:
        hint = " (did you swap --policy and --classifier?)" if kind in ("policy", "classifier") else ""
        raise UserError(f"{p}: is a {kind or type(ckpt).__name__!r} checkpoint, not a {expected_kind} one{hint}; {how}")
    return ckpt


def _training_info(policy_ckpt: dict, classifier_ckpt: dict) -> dict:
    def pick(ckpt: dict) -> dict:
        # config holds what trained it (data folders, seeds, hyper-parameters); metrics its figures
        keep = ("variant", "policy_kind", "config", "metrics", "classifier")
        return {k: ckpt[k] for k in keep if ckpt.get(k) not in (None, {}, "")}

    return {"policy": pick(policy_ckpt), "classifier": pick(classifier_ckpt)}


def run(args: argparse.Namespace) -> int:
    log = logging.getLogger("scenepolicy.export")  # our progress lines only, not ORT's INFO chatter
    if not log.handlers:
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter("%(message)s"))
        log.addHandler(handler)
        log.propagate = False
    log.setLevel(logging.INFO)
    check_version(args.version)
    how_c = "train one with `scenepolicy train classifier` or import one with `scenepolicy import places365`"
    how_p = "train one with `scenepolicy train policy`"
    cls_ckpt = _peek_checkpoint(args.classifier, "classifier", how_c)
    pol_ckpt = _peek_checkpoint(args.policy, "policy", how_p)
    if args.int8 and not args.calib:
        raise UserError("--int8 needs --calib DIR: real frames to calibrate on (a photo folder or homes, not noise)")
    parity = args.parity or args.calib
    if not parity:
        raise UserError("--parity DIR is required: real frames (photos or a home) to check ONNX against torch")
    evaluation = _read_json(args.evaluation, "--evaluation")
    extra = _read_json(args.training_info, "--training-info")

    from scenepolicy.export.bundle_builder import build_bundle
    from scenepolicy.export.provenance import command_line
    from scenepolicy.training.classifier import load_classifier
    from scenepolicy.training.paper.policy_model import load_policy

    classifier = load_classifier(args.classifier)
    policy = load_policy(args.policy)
    tol = None
    if args.atol is not None:
        tol = {k: {"atol": args.atol} for k in ("features", "probs", "q")}
    out = build_bundle(
        classifier,
        policy,
        args.out,
        int8=args.int8,
        calib_images=args.calib,
        parity_images=parity,
        training_info={**_training_info(pol_ckpt, cls_ckpt), **extra},
        sources={"policy_checkpoint": args.policy, "classifier_checkpoint": args.classifier},
        evaluation=evaluation,
        command=command_line("scenepolicy export", args),
        name=args.name,
        version=args.version,
        n_parity=args.n_parity,
        n_calib=args.n_calib,
        tolerances=tol,
        calibration_method=args.calibration_method,
        **({} if args.float_convs is None else {"float_first_convs": args.float_convs}),
    )
    from scenepolicy.bundle import load_bundle

    b = load_bundle(out)
    prov = b.read_provenance()
    print(f"bundle {b.name} {b.version} ({b.precision}, policy {b.policy_kind}) written to {out}")
    for role in b.roles:
        g = b.graph(role)
        size = b.graph_path(role).stat().st_size / 1e6
        print(f"  {role:16s} {g.file:28s} {size:7.2f} MB  {g.precision}  sha256 {g.sha256[:12]}")
    par = prov["parity"]
    for key, e in par["outputs"].items():
        agree = f", argmax agreement {e['argmax_agreement']:.3f}" if "argmax_agreement" in e else ""
        print(f"  parity {key:15s} max |onnx - torch| {e['max_abs_diff']:.2e}{agree}  ({par['n_images']} frames)")
    if prov.get("quantization"):
        a = prov["quantization"]["agreement"]
        shown = {k: round(v, 4) for k, v in a.items() if isinstance(v, float)}
        print(f"  int8 vs fp32: {shown}")
    return 0
