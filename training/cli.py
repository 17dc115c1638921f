"""Train the scene classifier, its head, the gate, or a policy: ``scenepolicy train WHAT --help`` for each."""

from __future__ import annotations

import argparse
import importlib

from scenepolicy.helptext import PlainFormatter, description, epilog, summary

TRAINERS = {
    "classifier": "scenepolicy.training.train_classifier",
    "policy": "scenepolicy.training.paper.train_policy",
    "head": "scenepolicy.training.refit_head",
    "gate": "scenepolicy.training.gated.gate",
    "distilled-gate": "scenepolicy.training.gated.distilled_gate",
    "gated": "scenepolicy.training.gated.train_gated",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="what", required=True, metavar="WHAT")
    for name, module_name in TRAINERS.items():
        module = importlib.import_module(module_name)
        doc = module.__doc__
        module.add_arguments(sub.add_parser(name, help=summary(doc), description=description(doc), epilog=epilog(doc),
                                            formatter_class=PlainFormatter))


def run(args: argparse.Namespace) -> int:
    return importlib.import_module(TRAINERS[args.what]).run(args)
