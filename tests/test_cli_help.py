"""`--help` of every command and sub-command is plain text: no reStructuredText backticks, a
short description first, list entries that end where their sentence ends."""

from __future__ import annotations

import argparse
import importlib

import pytest

import requires

from scenepolicy.cli import COMMANDS, SUBCOMMANDS, command_parser, main
from scenepolicy.helptext import description, epilog, plain, summary


def _parsers():
    out = []
    names = [(n, m) for n, (m, _) in COMMANDS.items()] + [(" ".join(k), m) for k, m in SUBCOMMANDS.items()]
    for name, module_name in names:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as e:  # an extra that is not installed
            requires.missing(f"{module_name} needs the Python package {e.name}, not installed",
                             "pip install -e '.[serve,train,dev]'")
        stack = [(name, command_parser(name, module))]
        while stack:
            n, p = stack.pop()
            out.append((n, p))
            for a in p._actions:
                if isinstance(a, argparse._SubParsersAction):
                    stack += [(f"{n} {k}", sp) for k, sp in a.choices.items()]
    return out


def test_no_backticks_in_any_help():
    bad = [name for name, p in _parsers() if "`" in p.format_help()]
    assert not bad, f"raw backticks in the help of: {bad}"


def test_top_level_help_is_plain(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "`" not in out and "eval classifier scores a classifier" in " ".join(out.split())


def test_every_description_opens_short():
    long = {name: p.description for name, p in _parsers() if p.description and len(p.description) > 400}
    assert not long, long


def test_train_help_entries_end_their_sentences(capsys):
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    out = capsys.readouterr().out
    entries = out.split("positional arguments:")[1].split("options:")[0]
    items: dict[str, str] = {}
    key = None
    for line in entries.splitlines()[2:]:
        if line.startswith("    ") and not line.startswith("      "):
            key, _, rest = line.strip().partition(" ")
            items[key] = rest.strip()
        elif key:
            items[key] += " " + line.strip()
    items = {k: v.strip() for k, v in items.items()}
    assert set(items) == {"classifier", "policy", "head", "gate", "distilled-gate", "gated"}
    for k, text in items.items():
        assert text.endswith("."), (k, text)


def test_helptext_helpers():
    doc = """``scenepolicy thing``: do a thing to ``x``.

    More about `it`, with :func:`f`::

        scenepolicy thing --x 1

    - a list item
      that goes on
    """
    assert description(doc) == "Do a thing to x."
    assert summary("First sentence here. Second one.") == "First sentence here."
    assert plain("``a`` and `b` and :class:`C`") == "a and b and C"
    ep = epilog(doc)
    assert "`" not in ep and "with f:" in ep and "    scenepolicy thing --x 1" in ep
