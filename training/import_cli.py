"""``scenepolicy import places365 CHECKPOINT [--categories FILE] [--mapping FILE] --out CKPT``:
turn the official Places365 ResNet-50 into a scene classifier checkpoint."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="source", required=True, metavar="SOURCE")
    p = sub.add_parser("places365", help="resnet50_places365.pth.tar -> classifier checkpoint")
    p.add_argument("checkpoint", help="resnet50_places365.pth.tar (dict with 'state_dict', keys 'module.*')")
    p.add_argument("--categories", help="categories_places365.txt (checks the default indices; needed for names in --mapping)")
    p.add_argument("--mapping", help="file of 'target: source[, source...]' lines (Places365 names or indices)")
    p.add_argument("--all-classes", action="store_true", help="keep all 365 classes (needs --categories)")
    p.add_argument("--out", required=True, help="classifier checkpoint to write (.pt)")


def run(args: argparse.Namespace) -> int:
    from scenepolicy.training.classifier import save_classifier
    from scenepolicy.training.places365 import import_places365

    model = import_places365(args.checkpoint, args.categories, args.mapping, args.all_classes)
    path = save_classifier(args.out, model)
    print(f"wrote {path}: resnet50 (Places365) with {len(model.labels)} labels: {', '.join(model.labels[:10])}{' ...' if len(model.labels) > 10 else ''}")
    return 0
