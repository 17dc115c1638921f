"""The models an evaluation runs, loaded from its arguments: a bundle's ONNX graphs or torch
checkpoints, as runners for the walk (accuracy) and for the timed replay (``training.evaluate``)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Sequence

from scenepolicy.errors import UserError

DEFAULT_BUNDLE = "models/default"


def split_list(s: str | None) -> list[str]:
    return [x.strip() for x in (s or "").split(",") if x.strip()]


def reject_onnx(path: str, flag: str) -> None:
    if str(path).endswith(".onnx"):
        raise UserError(
            f"{path}: {flag} takes a torch checkpoint; for ONNX graphs pass the bundle folder they belong to "
            "with --bundle (written by `scenepolicy export`), since the walk needs the backbone, classifier head "
            "and policy graphs together"
        )


class Models:
    """The classifier and policies, as runners for the walk (accuracy) and the timed replay."""

    def __init__(self, args: argparse.Namespace, methods: Sequence[str], out: Path):
        from scenepolicy.training import onnx_models as O

        self.notes: list[str] = []
        self.bundle = None
        try:
            self.prices = [float(x) for x in str(getattr(args, "prices", "") or "").split(",") if x.strip()]
        except ValueError:
            raise UserError(f"--prices {args.prices!r}: comma-separated numbers such as 0.1,0.25,0.5") from None
        self.ours: list[dict] = []  # {"name", "walk": runner, "timed": runner}
        self.vsm: list[dict] = []
        need_policy = "ours" in methods
        if args.policy and Path(args.policy).is_dir() and not args.bundle:
            args.bundle, args.policy = args.policy, None
        if not (args.bundle or args.policy or args.classifier or args.seeds_policies) and Path(DEFAULT_BUNDLE).is_dir():
            args.bundle = DEFAULT_BUNDLE
        ckpts = split_list(args.seeds_policies) or ([args.policy] if args.policy else [])
        if args.bundle:
            from scenepolicy.bundle import load_bundle

            if args.classifier:
                raise UserError(f"--classifier {args.classifier}: the bundle {args.bundle} has its own classifier; give --bundle or --classifier, not both")
            self.bundle = load_bundle(args.bundle)
            self.classifier = O.OrtClassifier(self.bundle, args.threads)
            self.bulk = O.OrtClassifier(self.bundle, args.bulk_threads)
            if need_policy and not ckpts and self.bundle.policy_kind == "gated":
                from scenepolicy.training.gated.gated_eval import GatedPolicy

                pol = GatedPolicy.from_bundle(self.bundle, args.threads)
                self.ours.append({"name": pol.name, "walk": pol, "timed": pol})
            elif need_policy and not ckpts:
                pol = O.OrtPolicy(self.bundle, args.threads)
                self.ours.append({"name": f"{self.bundle.name} {self.bundle.version} (bundle)", "walk": pol, "timed": pol})
            self.backend = self.classifier.backend
        else:
            if not (args.policy or args.classifier or split_list(args.seeds_policies)):
                raise UserError(f"give the models: --bundle DIR, or --policy CKPT (with --classifier CKPT); the default "
                                f"bundle {DEFAULT_BUNDLE} is not in {Path.cwd()} (run from the repository root, or pass --bundle)")
            first = args.policy or (split_list(args.seeds_policies) or [None])[0]
            clf_path = args.classifier
            if clf_path is None:
                from scenepolicy.training.paper.policy_model import load_policy

                reject_onnx(first, "--policy")
                ref = load_policy(first).classifier_ref
                if not isinstance(ref, str):
                    raise UserError(f"{first}: the policy checkpoint does not name its classifier file: pass --classifier CKPT")
                clf_path = ref
            reject_onnx(clf_path, "--classifier")
            from scenepolicy.training.classifier import load_classifier

            clf = load_classifier(clf_path)
            self.classifier = O.TorchClassifier(clf, args.threads)
            self.bulk = self.classifier
            self.torch_classifier = clf
            self.backend = self.classifier.backend
        self.labels = tuple(self.classifier.labels)
        if need_policy and not self.ours and not ckpts:
            raise UserError("method 'ours' needs a policy: --bundle DIR, --policy CKPT or --seeds-policies CKPT,...")
        if need_policy:
            for c in ckpts:
                self.ours.append(self._policy_ckpt(c, out, "policy"))
        self.faithful: list[dict] = []
        if "faithful" in methods:
            faithful = split_list(getattr(args, "faithful", None))
            if not faithful:
                raise UserError("method 'faithful' needs its checkpoints: --faithful CKPT[,CKPT...] (variant 'faithful'), or leave it out of --methods")
            self.faithful = [self._policy_ckpt(c, out, "faithful") for c in faithful]
        if "vsm" in methods:
            if not split_list(args.vsm):
                raise UserError("method 'vsm' needs the VSM checkpoint: --vsm CKPT (a policy trained with variant 'vsm'), or leave vsm out of --methods")
            for c in split_list(args.vsm):
                self.vsm.append(self._policy_ckpt(c, out, "vsm"))

    def _policy_ckpt(self, path: str, out: Path, role: str) -> dict:
        from scenepolicy.training import onnx_models as O
        from scenepolicy.training.gated.gated_eval import GatedPolicy, is_gated_checkpoint
        from scenepolicy.training.paper.policy_model import load_policy

        reject_onnx(path, "--vsm" if role == "vsm" else "--policy")
        if role == "policy" and is_gated_checkpoint(path):
            pol = GatedPolicy.from_checkpoint(path, self.bundle, self.classifier.threads)
            return {"name": str(path), "walk": pol, "timed": pol, "variant": "gated"}
        model = load_policy(path)
        if tuple(model.labels) and tuple(model.labels) != self.labels:
            raise UserError(f"{path}: policy labels {list(model.labels)} differ from the classifier's {list(self.labels)}")
        if role == "vsm" and model.variant != "vsm":
            self.notes.append(f"{path}: variant is {model.variant!r}, not 'vsm'; used as the VSM policy anyway")
        walk = O.TorchPolicy(model, self.classifier.threads)
        timed = walk
        if self.bundle is not None:
            if model.policy_kind != "shared_backbone" or getattr(model, "backbone", None) is not None:
                raise UserError(f"{path}: only a shared-backbone policy head can run next to a bundle's backbone; export it into its own bundle")
            onnx = out / "cache" / f"{role}-{Path(path).stem}-head.onnx"
            O.export_vsm_head(model, onnx)
            timed = O.OrtPolicy(head_path=onnx, threads=self.classifier.threads, labelling=model.labelling,
                                uses_prev_probs=model.uses_prev_probs)
        return {"name": str(path), "walk": walk, "timed": timed, "variant": model.variant}
