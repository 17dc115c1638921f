"""Command-line flags generated from a trainer's typed config.

Each trainer has one dataclass that holds its hyperparameters (``DQNConfig``, ``GatedConfig``,
``ClassifierConfig``, ``RefitConfig``, ``GateConfig``, ``DistillConfig``); every field becomes a flag, so that the
config, its defaults and ``--help`` cannot drift apart (the shape of CleanRL's ``Args``):

    @dataclass
    class Config:
        lr: float = option(2.5e-4, "Adam learning rate")   # -> --lr LR  (default: 0.00025)

    add_config_flags(parser, Config)       # in add_arguments
    cfg = config_from_args(Config, args)   # in run

The flag is the field's name with ``-`` for ``_``; its type comes from the annotation: ``int``,
``float``, ``str``, ``bool`` (``--name`` / ``--no-name``), ``Literal[...]`` (choices),
``tuple[X, ...]`` (comma-separated), ``X | None`` (also accepts ``none``). ``--help`` shows the
field's help text and its default. A flag that is not given keeps the config's default, or the
value of ``base`` (a named variant's settings) when one is passed to ``config_from_args``.
Inputs and outputs (data folders, ``--out``) stay ordinary hand-written arguments.
"""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from typing import Any, Callable, Mapping


class _Unset:
    """Default of every generated flag: tells a flag the user gave from one left out."""

    def __repr__(self) -> str:
        return "UNSET"


UNSET: Any = _Unset()


def option(default: Any, help: str, *, choices: tuple | None = None, shown: str | None = None) -> Any:
    """A config field with its ``--help`` text; ``choices``: the allowed values of a ``str``
    field; ``shown``: what ``--help`` says of a default that is resolved later (``None`` that
    means "the backbone's own size")."""
    return dataclasses.field(default=default, metadata={"help": help, "choices": choices, "shown": shown})


def show(value: Any) -> str:
    """A value as it is written on the command line."""
    if value is None:
        return "none"
    if isinstance(value, tuple):
        return ",".join(show(v) for v in value)
    if isinstance(value, bool):
        return "on" if value else "off"
    return str(value)


def _scalar(kind: type, name: str) -> Callable[[str], Any]:
    def parse(text: str) -> Any:
        try:
            return kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"--{name} takes {kind.__name__} values, got {text!r}") from None

    return parse


def _parser_of(hint: Any, name: str) -> tuple[Callable[[str], Any] | None, tuple | None]:
    """(string -> value, choices) for a field's type; parser None for a plain ``bool``."""
    args = typing.get_args(hint)
    if typing.get_origin(hint) in (typing.Union, types.UnionType):  # X | None
        inner = [a for a in args if a is not type(None)]
        if len(inner) != 1 or type(None) not in args:
            raise TypeError(f"{name}: only X | None unions become flags")
        parse, choices = _parser_of(inner[0], name)
        if parse is None:
            raise TypeError(f"{name}: bool | None does not become a flag")
        return (lambda text: None if text.strip().lower() == "none" else parse(text)), choices
    if typing.get_origin(hint) is typing.Literal:
        return _scalar(type(args[0]), name), tuple(args)
    if typing.get_origin(hint) is tuple:
        if len(args) != 2 or args[1] is not Ellipsis:
            raise TypeError(f"{name}: only tuple[X, ...] becomes a flag")
        item = _scalar(args[0], name)

        def parse_tuple(text: str) -> tuple:
            values = tuple(item(v.strip()) for v in text.split(",") if v.strip())
            if not values:
                raise argparse.ArgumentTypeError(f"--{name}: give at least one value, comma-separated")
            return values

        return parse_tuple, None
    if hint is bool:
        return None, None
    if hint in (int, float, str):
        return _scalar(hint, name), None
    raise TypeError(f"{name}: type {hint!r} does not become a flag")


class _OnOff(argparse.Action):
    """``--name`` sets True, ``--no-name`` False (argparse.BooleanOptionalAction without its own
    default text)."""

    def __init__(self, option_strings, dest, default=UNSET, help=None):
        super().__init__(option_strings, dest, nargs=0, default=default, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, not option_string.startswith("--no-"))

    def format_usage(self) -> str:
        return " | ".join(self.option_strings)


def _metavar(hint: Any) -> str:
    args = typing.get_args(hint)
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return _metavar(next(a for a in args if a is not type(None))) + "|none"
    if typing.get_origin(hint) is tuple:
        return _metavar(args[0]) + ",..."
    return {int: "INT", float: "FLOAT", str: "TEXT"}.get(hint, "VALUE")


def add_config_flags(parser: argparse.ArgumentParser, cls: type, *, variants: Mapping[str, Mapping[str, Any]] | None = None,
                     skip: tuple[str, ...] = ()) -> None:
    """One flag per field of the dataclass ``cls`` (but ``skip``). ``variants``: named settings
    that change some defaults (``--variant NAME``); the help of each such field lists them."""
    group = parser.add_argument_group(f"{cls.__name__} (every field is a flag)")
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        flag, dest = "--" + f.name.replace("_", "-"), f.name
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        shown = f"default: {f.metadata.get('shown') or show(default)}" + "".join(
            f"; --variant {v}: {show(s[f.name])}" for v, s in (variants or {}).items() if f.name in s)
        text = (f.metadata.get("help", "") + f" ({shown})").strip().replace("%", "%%")
        parse, choices = _parser_of(hints[f.name], f.name)
        choices = f.metadata.get("choices") or choices
        if parse is None:  # bool: --name / --no-name
            group.add_argument(flag, "--no-" + flag[2:], dest=dest, action=_OnOff, default=UNSET, help=text)
            continue
        metavar = "{" + ",".join(map(str, choices)) + "}" if choices else _metavar(hints[f.name])
        group.add_argument(flag, dest=dest, type=parse, choices=choices, default=UNSET, metavar=metavar, help=text)


def given(cls: type, args: argparse.Namespace) -> dict[str, Any]:
    """The fields of ``cls`` whose flags were given on the command line."""
    return {f.name: getattr(args, f.name) for f in dataclasses.fields(cls) if getattr(args, f.name, UNSET) is not UNSET}


def config_from_args(cls: type, args: argparse.Namespace, base: Mapping[str, Any] | None = None) -> Any:
    """The config: its defaults, then ``base`` (a variant's settings), then the flags given."""
    return cls(**{**(base or {}), **given(cls, args)})
