"""The torch-free core: action order, labelling rules, preprocessing and the CLI dispatcher."""

import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from scenepolicy import labelling
from scenepolicy.actions import ACTIONS, ANGLES, INHERIT, view_hops
from scenepolicy.cli import main
from scenepolicy.labelling import LabellingRule, masked_argmax, next_belief
from scenepolicy.preprocess import InputSpec, to_array

ROOT = Path(__file__).resolve().parents[1]


def test_action_order_is_fixed():
    assert ACTIONS == ("rotate_-60", "rotate_-30", "rotate_0", "rotate_+30", "rotate_+60", "inherit")
    assert ANGLES[INHERIT] is None
    assert [view_hops(a) for a in range(5)] == [-2, -1, 0, 1, 2]
    with pytest.raises(ValueError):
        view_hops(INHERIT)


def test_first_node_never_inherits():
    q = np.array([0, 0, 0, 0, 0, 10.0])
    assert masked_argmax(q, first_node=False) == INHERIT
    assert masked_argmax(q, first_node=True) != INHERIT


def test_overwrite_rule_copies_or_replaces():
    rule = LabellingRule("overwrite")
    prev = np.array([0.7, 0.3])
    assert np.allclose(next_belief(rule, prev, None), prev)
    assert np.allclose(next_belief(rule, prev, np.array([0.2, 0.8])), [0.2, 0.8])
    with pytest.raises(ValueError):
        next_belief(rule, None, None)


def test_bayes_rule_fuses_evidence():
    rule = LabellingRule("bayes", stay_prob=1.0)
    b = next_belief(rule, None, np.array([0.6, 0.4]))
    b = next_belief(rule, b, np.array([0.6, 0.4]))
    # two agreeing views: more confident than either view alone
    assert b[0] == pytest.approx(0.36 / (0.36 + 0.16))
    forget = LabellingRule("bayes", stay_prob=0.0)
    assert np.allclose(next_belief(forget, b, None), [0.5, 0.5])
    assert np.allclose(labelling.transition(np.array([1.0, 0.0]), 0.5), [0.75, 0.25])


def test_rule_validation():
    with pytest.raises(ValueError):
        LabellingRule("median")
    with pytest.raises(ValueError):
        LabellingRule("bayes", stay_prob=1.5)
    assert LabellingRule.from_dict({"kind": "bayes", "stay_prob": 0.8}).to_dict() == {"kind": "bayes", "stay_prob": 0.8}


def test_preprocess_shape_and_normalisation():
    img = Image.new("RGB", (320, 240), (127, 255, 0))
    arr = to_array(img, InputSpec(height=64, width=64))
    assert arr.shape == (3, 64, 64) and arr.dtype == np.float32
    assert np.allclose(arr[0], 0.0) and np.allclose(arr[1], 1.0) and np.allclose(arr[2], -127 / 128)
    grey = to_array(Image.new("L", (64, 64), 127), InputSpec(height=64, width=64))
    assert np.allclose(grey, 0.0)


def test_cli_help_and_unknown_command(capsys):
    assert main(["--help"]) == 0
    assert "serve" in capsys.readouterr().out
    assert main(["frobnicate"]) == 2
    assert "unknown command" in capsys.readouterr().err


def test_serve_extra_has_no_torch():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert not any(d.startswith("torch") for d in meta["dependencies"] + meta["optional-dependencies"]["serve"])


def test_core_imports_without_torch():
    code = (
        "import sys; sys.modules['torch'] = None\n"
        "import scenepolicy.bundle, scenepolicy.labelling, scenepolicy.preprocess, scenepolicy.cli\n"
        "import scenepolicy.data.homes\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
