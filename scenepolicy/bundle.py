"""The model bundle: a versioned folder of ONNX graphs and the ``manifest.json`` that says what
they expect. Written by ``export/``, read (and verified) by ``service/`` and the evaluation.

Graph roles and their fixed tensor names:

- ``backbone``:        ``image`` (N,3,H,W) -> ``features`` (N,D)
- ``classifier_head``: ``features`` (N,D) -> ``probs`` (N,C)    (softmax over ``labels``)
- ``policy_head``:     ``f_prev``, ``f_cur`` (N,D) [, ``prev_probs`` (N,C)] -> ``q`` (N,6)
  (policy kind ``shared_backbone``: features of the previous image are cached)
- ``policy``:          ``image_prev``, ``image_cur`` (N,3,H,W) [, ``prev_probs``] -> ``q`` (N,6)
  (policy kind ``two_input``: the paper's two-ResNet-18 network)
- ``gate_backbone``:   ``image`` (N,3,h,w) at the manifest's ``gate.input`` -> ``features`` (N,G)
- ``gate_head``:       ``features`` (N,G) -> ``probs`` (N,C)
- ``lookaround_head``: ``state`` (N,S) -> ``q`` (N,6)
  (policy kind ``gated``: the gate runs on every frame, the classifier only on the views the
  policy asks for; ``scenepolicy.gated_state`` defines the state, ``policy.state_layout`` lists
  its parts and ``policy.default_price`` the price of a classifier run and of a 30-degree turn)

The classifier is always ``backbone`` + ``classifier_head``. A shared-backbone policy uses the
``backbone`` features unless the bundle has an optional ``policy_backbone`` graph (same tensor
names as ``backbone``), used when the policy fine-tuned a backbone of its own.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from scenepolicy.actions import ACTIONS
from scenepolicy.errors import UserError
from scenepolicy.labelling import LabellingRule
from scenepolicy.preprocess import InputSpec

FORMAT_VERSION = 1
MANIFEST = "manifest.json"
POLICY_KINDS = ("shared_backbone", "two_input", "gated")
REQUIRED_GRAPHS = {
    "shared_backbone": ("backbone", "classifier_head", "policy_head"),
    "two_input": ("backbone", "classifier_head", "policy"),
    "gated": ("backbone", "classifier_head", "gate_backbone", "gate_head", "lookaround_head"),
}


# role -> (required inputs, optional inputs, outputs): the fixed tensor names above.
ROLE_TENSORS = {
    "backbone": (("image",), (), ("features",)),
    "policy_backbone": (("image",), (), ("features",)),
    "classifier_head": (("features",), (), ("probs",)),
    "policy_head": (("f_prev", "f_cur"), ("prev_probs",), ("q",)),
    "policy": (("image_prev", "image_cur"), ("prev_probs",), ("q",)),
    "gate_backbone": (("image",), (), ("features",)),
    "gate_head": (("features",), (), ("probs",)),
    "lookaround_head": (("state",), (), ("q",)),
}


class BundleError(UserError, ValueError):
    """A bundle folder that cannot be served; the message says what is wrong and where."""


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@dataclass(frozen=True)
class GraphEntry:
    role: str
    file: str
    sha256: str
    inputs: dict[str, list]
    outputs: dict[str, list]


@dataclass(frozen=True)
class Bundle:
    root: Path
    manifest: dict[str, Any]

    @property
    def name(self) -> str:
        return self.manifest["name"]

    @property
    def version(self) -> str:
        return self.manifest["version"]

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(self.manifest["labels"])

    @property
    def policy_kind(self) -> str:
        return self.manifest["policy"]["kind"]

    @property
    def policy_inputs(self) -> tuple[str, ...]:
        role = {"shared_backbone": "policy_head", "two_input": "policy", "gated": "lookaround_head"}[self.policy_kind]
        return tuple(self.graph(role).inputs)

    @property
    def gate_spec(self) -> InputSpec:
        return InputSpec.from_dict(self.manifest["gate"]["input"])

    @property
    def default_price(self) -> tuple[float, float]:
        run, turn = self.manifest["policy"]["default_price"]
        return float(run), float(turn)

    @property
    def input_spec(self) -> InputSpec:
        return InputSpec.from_dict(self.manifest["input"])

    @property
    def labelling(self) -> LabellingRule:
        return LabellingRule.from_dict(self.manifest.get("labelling"))

    @property
    def precision(self) -> str:
        return self.manifest.get("precision", "fp32")

    def graph(self, role: str) -> GraphEntry:
        g = self.manifest["graphs"][role]
        return GraphEntry(role, g["file"], g["sha256"], dict(g.get("inputs", {})), dict(g.get("outputs", {})))

    def graph_path(self, role: str) -> Path:
        return self.root / self.graph(role).file


def _require(cond: bool, where: Path, msg: str) -> None:
    if not cond:
        raise BundleError(f"{where}: {msg}")


def load_bundle(root: str | Path, verify_hashes: bool = True) -> Bundle:
    """Read and check a bundle; raise BundleError naming the file and what to fix."""
    root = Path(root)
    _require(root.is_dir(), root, "bundle folder not found (make one with `scenepolicy export`)")
    mpath = root / MANIFEST
    _require(mpath.is_file(), mpath, "manifest.json missing: not a scenepolicy bundle")
    try:
        m = json.loads(mpath.read_text())
    except json.JSONDecodeError as e:
        raise BundleError(f"{mpath}: not valid JSON ({e})") from None
    _require(isinstance(m, dict), mpath, "manifest must be a JSON object")
    fv = m.get("format_version")
    _require(fv == FORMAT_VERSION, mpath, f"format_version {fv!r} unsupported (this build reads {FORMAT_VERSION})")
    for key in ("name", "version", "labels", "actions", "input", "policy", "graphs"):
        _require(key in m, mpath, f"required field {key!r} missing")
    _require(isinstance(m["labels"], list) and len(m["labels"]) >= 2, mpath, "labels must list at least two labels")
    _require(len(set(m["labels"])) == len(m["labels"]), mpath, "labels must be unique")
    _require(tuple(m["actions"]) == ACTIONS, mpath, f"actions must be {list(ACTIONS)}, got {m['actions']}")
    _require(isinstance(m["policy"], dict), mpath, "policy must be an object with a 'kind'")
    _require(isinstance(m["graphs"], dict), mpath, "graphs must be an object: role -> {file, sha256, ...}")
    kind = m["policy"].get("kind")
    _require(kind in POLICY_KINDS, mpath, f"policy.kind {kind!r} unknown (expected one of {POLICY_KINDS})")
    try:
        InputSpec.from_dict(m["input"])
        LabellingRule.from_dict(m.get("labelling"))
        if kind == "gated":
            InputSpec.from_dict(m["gate"]["input"])
            run, turn = (float(v) for v in m["policy"]["default_price"])
            _require(run >= 0 and turn >= 0, mpath, "policy.default_price must be two prices >= 0")
            _require(int(m["policy"]["state_dim"]) > 0, mpath, "policy.state_dim must be positive")
    except (KeyError, TypeError, ValueError) as e:
        raise BundleError(f"{mpath}: bad input/labelling section ({e})") from None
    graphs = m["graphs"]
    for role in REQUIRED_GRAPHS[kind]:
        _require(role in graphs, mpath, f"graph {role!r} required for policy kind {kind!r}")
    for role, g in graphs.items():
        _require(isinstance(g, dict), mpath, f"graph {role!r} must be an object with 'file' and 'sha256'")
        for key in ("file", "sha256"):
            _require(key in g, mpath, f"graph {role!r} lacks {key!r}")
        _require(
            isinstance(g["file"], str) and g["file"] not in ("", ".", "..") and Path(g["file"]).name == g["file"],
            mpath,
            f"graph {role!r}: file {g['file']!r} must be a plain file name inside the bundle folder",
        )
        if role in ROLE_TENSORS and ("inputs" in g or "outputs" in g):
            need, optional, outs = ROLE_TENSORS[role]
            ins, got_outs = list(g.get("inputs") or {}), list(g.get("outputs") or {})
            _require(
                set(need) <= set(ins) <= set(need) | set(optional) and set(outs) <= set(got_outs),
                mpath,
                f"graph {role!r} declares inputs {ins} and outputs {got_outs}; expected inputs {list(need)}"
                f"{' (+ optional ' + ', '.join(optional) + ')' if optional else ''} and outputs {list(outs)}",
            )
        f = root / g["file"]
        _require(f.is_file(), f, f"file of graph {role!r} missing")
        if verify_hashes:
            actual = sha256_file(f)
            _require(
                actual == g["sha256"],
                f,
                f"sha256 mismatch for graph {role!r}: manifest says {g['sha256'][:12]}..., file is {actual[:12]}... "
                "(the file was changed after export: re-export the bundle)",
            )
    return Bundle(root=root, manifest=m)


def write_manifest(root: str | Path, manifest: dict[str, Any]) -> Path:
    """Fill in format_version, actions and each graph's sha256, then write manifest.json."""
    root = Path(root)
    m = dict(manifest)
    m["format_version"] = FORMAT_VERSION
    m["actions"] = list(ACTIONS)
    graphs = {}
    for role, g in m["graphs"].items():
        g = dict(g)
        g["sha256"] = sha256_file(root / g["file"])
        graphs[role] = g
    m["graphs"] = graphs
    path = root / MANIFEST
    path.write_text(json.dumps(m, indent=2, sort_keys=False) + "\n")
    return path
