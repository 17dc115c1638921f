"""``scenepolicy train classifier|policy|head|gate|gated``: dispatch to the trainer modules."""

from __future__ import annotations

import argparse
import importlib

TRAINERS = {
    "classifier": "scenepolicy.training.train_classifier",
    "policy": "scenepolicy.training.train_policy",
    "head": "scenepolicy.training.refit_head",
    "gate": "scenepolicy.training.gate",
    "gated": "scenepolicy.training.train_gated",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="what", required=True, metavar="WHAT")
    for name, module_name in TRAINERS.items():
        module = importlib.import_module(module_name)
        module.add_arguments(sub.add_parser(name, help=(module.__doc__ or "").strip().splitlines()[0]))


def run(args: argparse.Namespace) -> int:
    return importlib.import_module(TRAINERS[args.what]).run(args)
