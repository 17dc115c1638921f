"""The ``scenepolicy`` command. Sub-commands import their modules lazily, so the serving
install (no torch) can run ``serve`` and ``replay`` while training commands need the
``train`` extra."""

from __future__ import annotations

import argparse
import importlib
import sys

from scenepolicy.errors import UserError
from scenepolicy.helptext import PlainFormatter, description, epilog, make_plain

CliError = UserError  # the name command modules raise

# name -> (module, help). Each module provides add_arguments(parser) and run(args) -> int.
COMMANDS: dict[str, tuple[str, str]] = {
    "data": ("scenepolicy.data.places5_build", "build the places5 photos from their public source (make places5)"),
    "sim": ("scenepolicy.sim.cli", "simulated homes: generate, paths, contact sheets"),
    "train": ("scenepolicy.training.cli", "train the classifier or the policy"),
    "eval": ("scenepolicy.training.evaluate", "evaluate methods on homes (`eval classifier` scores a classifier on photos)"),
    "import": ("scenepolicy.training.import_cli", "import external checkpoints (places365)"),
    "export": ("scenepolicy.export.cli", "export trained models to an ONNX bundle"),
    "retarget": ("scenepolicy.export.retarget", "a bundle for your own labels from a folder of class photos (policy kept)"),
    "bundle": ("scenepolicy.bundle.cli", "print the manifest's JSON Schema, or check a bundle folder"),
    "serve": ("scenepolicy.service.cli", "run the HTTP service"),
    "replay": ("scenepolicy.clients.replay", "replay paths of AVD-format homes through a live server"),
}

# `scenepolicy eval classifier ...` is its own command with its own arguments.
SUBCOMMANDS: dict[tuple[str, str], str] = {("eval", "classifier"): "scenepolicy.training.classifier_eval",
                                           ("export", "gated"): "scenepolicy.export.gated_bundle",
                                           ("export", "migrate-manifest"): "scenepolicy.export.migrate",
                                           ("export", "fp16"): "scenepolicy.export.fp16",
                                           ("export", "bench"): "scenepolicy.export.bench"}


def command_parser(name: str, module) -> argparse.ArgumentParser:
    """The parser of ``scenepolicy NAME``: the module's arguments; its docstring's first paragraph
    as the description and the rest as the epilog, all as plain text (``scenepolicy.helptext``)."""
    doc = module.__doc__
    sp = argparse.ArgumentParser(prog=f"scenepolicy {name}", description=description(doc), epilog=epilog(doc),
                                 formatter_class=PlainFormatter)
    module.add_arguments(sp)
    return make_plain(sp)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] in (["--version"], ["-V"]):
        from scenepolicy.versions import version_lines

        try:
            print("\n".join(version_lines(argv[1:])))
        except UserError as e:
            print(f"scenepolicy --version: {e}", file=sys.stderr)
            return 2
        return 0
    parser = argparse.ArgumentParser(prog="scenepolicy", description=description(__doc__), epilog=epilog(__doc__),
                                     formatter_class=PlainFormatter)
    parser.add_argument("-V", "--version", action="store_true",
                        help="print the versions of the package, the HTTP API and the bundle (--bundle DIR, default models/default) and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_) in COMMANDS.items():
        sub.add_parser(name, help=help_, add_help=False)
    make_plain(parser)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        if argv and argv[0] not in ("-h", "--help"):
            parser.print_usage(sys.stderr)
            print(f"scenepolicy: unknown command {argv[0]!r}; choose from {', '.join(COMMANDS)}", file=sys.stderr)
            return 2
        parser.print_help()
        return 0
    name = argv[0]
    module_name = COMMANDS[name][0]
    if len(argv) > 1 and (name, argv[1]) in SUBCOMMANDS:
        module_name = SUBCOMMANDS[(name, argv[1])]
        name = f"{name} {argv[1]}"
        argv = argv[1:]
    try:
        # a command module, its arguments or its run may import what this install lacks (torch on a
        # serving install): one line naming the extra, whichever step it is
        module = importlib.import_module(module_name)
        args = command_parser(name, module).parse_args(argv[1:])
        return int(module.run(args) or 0)
    except UserError as e:
        print(f"scenepolicy {name}: {e}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as e:
        if (e.name or "").partition(".")[0] == "scenepolicy":  # a module of the project itself: a bug
            raise
        print(
            f"scenepolicy {name}: needs the Python package {e.name!r}, which is not installed "
            f"(install the extra: pip install 'scenepolicy[train]' for training, '[serve]' for serving)",
            file=sys.stderr,
        )
        return 2


if __name__ == "__main__":
    sys.exit(main())
