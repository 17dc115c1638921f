"""Flags generated from the trainers' typed configs (training/config_flags.py): every field is a
flag, --help shows its default, and a flag left out keeps the config's (or the variant's) value."""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass
from typing import Literal

import pytest

from scenepolicy.training.config_flags import add_config_flags, config_from_args, given, option


@dataclass
class Toy:
    steps: int = option(200, "random steps")
    lr: float = option(2.5e-4, "learning rate, 10% of")
    name: str = option("a", "a name", choices=("a", "b"))
    kind: Literal["taken", "all"] = option("taken", "which targets")
    seeds: tuple[int, ...] = option((5, 10), "seeds")
    cap: float | None = option(None, "a cap")
    frozen: bool = option(True, "freeze")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="toy")
    add_config_flags(p, Toy, variants={"v": {"steps": 7, "cap": None}})
    return p


def test_flags_parse_into_the_config_and_keep_defaults():
    p = _parser()
    assert config_from_args(Toy, p.parse_args([])) == Toy()
    a = p.parse_args(["--steps", "3", "--lr", "1e-3", "--name", "b", "--kind", "all", "--seeds", "1,2,3", "--cap", "0.5", "--no-frozen"])
    assert config_from_args(Toy, a) == Toy(3, 1e-3, "b", "all", (1, 2, 3), 0.5, False)
    assert config_from_args(Toy, p.parse_args(["--cap", "none", "--frozen"])) == Toy(cap=None, frozen=True)
    # a variant's values come before the flags given
    a = p.parse_args(["--lr", "0.1"])
    assert given(Toy, a) == {"lr": 0.1}
    assert config_from_args(Toy, a, base={"steps": 7, "lr": 9.0}) == Toy(steps=7, lr=0.1)


@pytest.mark.parametrize("argv", [["--steps", "x"], ["--name", "c"], ["--kind", "some"], ["--seeds", ","], ["--cap", "big"]])
def test_bad_values_are_usage_errors(argv, capsys):
    with pytest.raises(SystemExit) as e:
        _parser().parse_args(argv)
    assert e.value.code == 2


def test_help_shows_each_default_and_the_variants():
    text = " ".join(_parser().format_help().split())
    assert "--steps INT random steps (default: 200; --variant v: 7)" in text
    assert "--lr FLOAT learning rate, 10% of (default: 0.00025)" in text
    assert "--seeds INT,... seeds (default: 5,10)" in text
    assert "--cap FLOAT|none a cap (default: none; --variant v: none)" in text
    assert "--frozen, --no-frozen freeze (default: on)" in text
    assert "--kind {taken,all}" in text and "--name {a,b}" in text


def _help(what: str) -> str:
    from scenepolicy.training import cli

    p = argparse.ArgumentParser(prog="scenepolicy train")
    cli.add_arguments(p)
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    return " ".join(sub.choices[what].format_help().split())


@pytest.mark.parametrize("what, module, cls", [
    ("policy", "scenepolicy.training.paper.dqn", "DQNConfig"),
    ("gated", "scenepolicy.training.gated.train_gated", "GatedConfig"),
    ("classifier", "scenepolicy.training.train_classifier", "ClassifierConfig"),
    ("head", "scenepolicy.training.refit_head", "RefitConfig"),
    ("gate", "scenepolicy.training.gated.gate", "GateConfig"),
    ("distilled-gate", "scenepolicy.training.gated.distilled_gate", "DistillConfig"),
])
def test_every_config_field_of_every_trainer_is_a_flag_with_its_default(what, module, cls):
    import importlib

    config = getattr(importlib.import_module(module), cls)
    text = _help(what)
    for f in dataclasses.fields(config):
        assert f"--{f.name.replace('_', '-')}" in text, f.name
        assert f.metadata.get("help"), f"{cls}.{f.name} has no help text"
    assert text.count("(default: ") >= len(dataclasses.fields(config))


def test_train_policy_help_shows_table_one():
    text = _help("policy").split("DQNConfig (every field is a flag):", 1)[1]
    for flag, default in (("--replay-size INT", "200"), ("--batch-size INT", "16"), ("--lr FLOAT", "0.00025"),
                          ("--target-update INT", "400"), ("--random-steps INT", "200"), ("--train-start INT", "100"),
                          ("--greedy-prob FLOAT", "0.9")):
        assert f"{flag} " in text and f"(Table I) (default: {default})" in text.split(flag, 1)[1].split("--", 1)[0], flag
    assert "(default: 0; --variant vsm: 128)" in text  # --hidden
