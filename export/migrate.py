"""``scenepolicy export migrate-manifest DIR``: convert a bundle of manifest format 1 in place.

Format 1 kept the serving contract and the record of how the bundle was made in one
``manifest.json``. This writes, next to the unchanged graph files (their sha256 is checked
first and stays the same):

- ``manifest.json`` (format 2): the contract only (``scenepolicy.bundle.Manifest``); each
  graph's tensors (name, dtype, shape) and opset are read from its ONNX file and must agree
  with what format 1 declared; fields format 2 drops because the graphs say them
  (``feature_dim``, ``n_actions``, ``opset``, ``policy.uses_prev_probs`` / ``state_inputs`` /
  ``own_backbone``) must agree too;
- ``provenance.json``: format 1's ``created``, ``parity``, ``quantization``, ``fp16``,
  ``training`` (its commit becomes the step's), ``evaluation`` (when not empty), ``exported_with``,
  each graph's exporter, with absolute paths made relative; the steps that made the bundle
  (``--steps FILE``: a JSON list of the commands format 1 did not record, each marked
  ``reconstructed``), then this command;
- ``NOTICE``, generated from the two.

Nothing is retrained or re-exported: the service gives the same answers before and after.
No torch needed (ONNX only).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from scenepolicy.errors import UserError

# format-1 fields and where they go: contract fields are rebuilt, the rest go to provenance
_CONTRACT = {"format_version", "name", "version", "labels", "actions", "input", "gate", "policy", "labelling",
             "precision", "providers", "graphs"}
_DERIVED = {"feature_dim", "n_actions", "opset"}
_PROVENANCE = {"created", "parity", "quantization", "fp16", "training", "evaluation", "exported_with"}
_GRAPH_CONTRACT = {"file", "sha256", "precision", "inputs", "outputs", "opset"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bundle", metavar="DIR", help="bundle folder with a format-1 manifest.json (converted in place)")
    p.add_argument("--steps", metavar="JSON", default=None,
                   help="a JSON list of the steps that made the bundle, which format 1 did not record: "
                        "[{\"command\": ..., \"git_commit\": ..., \"note\": ...}, ...] (recorded as reconstructed)")
    p.add_argument("--version", default=None, help="a new version for the bundle (default: keep its version)")


def _fail(path: Path, msg: str) -> UserError:
    return UserError(f"{path}: {msg}")


def _check_declared(mpath: Path, role: str, g: dict, io: dict) -> None:
    """Format 1 declared shapes by name; they must be what the file has."""
    for side in ("inputs", "outputs"):
        declared = g.get(side)
        if declared is None:
            continue
        actual = {name: t["shape"] for name, t in io[side].items()}
        if {k: list(v) for k, v in declared.items()} != actual:
            raise _fail(mpath, f"graph {role!r} declares {side} {declared}, but its file has {actual}: "
                               "the manifest does not describe the file; re-export the bundle")
    if "opset" in g and g["opset"] != io["opset"]:
        raise _fail(mpath, f"graph {role!r} declares opset {g['opset']}, its file has {io['opset']}")


def migrate(root: str | Path, steps: list[dict] | None = None, *, version: str | None = None,
            command: str | None = None, paths_from: str | Path | None = None) -> Path:
    """Convert the format-1 bundle ``root`` in place (see the module's docstring); returns ``root``.
    ``paths_from``: the folder the old manifest's absolute paths are made relative to, the checkout
    the bundle was built in (default: the current folder)."""
    from scenepolicy.actions import N_ACTIONS
    from scenepolicy.bundle import FORMAT_VERSION, MANIFEST, NOTICE, PROVENANCE, check_version, load_bundle, sha256_file
    from scenepolicy.export import provenance as P
    from scenepolicy.labelling import LabellingRule

    root = Path(root)
    mpath = root / MANIFEST
    if not mpath.is_file():
        raise _fail(mpath, "not found: not a bundle folder")
    try:
        old = json.loads(mpath.read_text())
    except json.JSONDecodeError as e:
        raise _fail(mpath, f"not valid JSON ({e})") from None
    if not isinstance(old, dict):
        raise _fail(mpath, "manifest must be a JSON object")
    if old.get("format_version") == FORMAT_VERSION:
        raise _fail(mpath, f"already format {FORMAT_VERSION}: nothing to migrate")
    if old.get("format_version") != 1:
        raise _fail(mpath, f"format_version {old.get('format_version')!r}: this converts format 1 only")
    unknown = set(old) - _CONTRACT - _DERIVED - _PROVENANCE
    if unknown:
        raise _fail(mpath, f"fields {sorted(unknown)} are not format 1's: not migrating what would be lost")
    if version is not None:
        check_version(version)

    graphs, graph_records = {}, {}
    for role, g in old["graphs"].items():
        f = root / g["file"]
        if not f.is_file():
            raise _fail(f, f"file of graph {role!r} missing")
        if sha256_file(f) != g.get("sha256"):
            raise _fail(f, f"sha256 of graph {role!r} is not the manifest's: the file changed; re-export the bundle")
        io = P.graph_io(f)
        _check_declared(mpath, role, g, io)
        graphs[role] = {"file": g["file"], "precision": g.get("precision", old.get("precision", "fp32"))}
        graph_records[role] = {k: v for k, v in g.items() if k not in _GRAPH_CONTRACT}
    features = old["graphs"]["backbone"].get("outputs", {}).get("features")
    if "feature_dim" in old and features and old["feature_dim"] != features[-1]:
        raise _fail(mpath, f"feature_dim {old['feature_dim']} is not the backbone's {features[-1]}")
    if old.get("n_actions", N_ACTIONS) != N_ACTIONS:
        raise _fail(mpath, f"n_actions {old['n_actions']}: this build has {N_ACTIONS} actions")

    pol = dict(old["policy"])
    kind = pol.get("kind")
    if kind == "gated":
        run_price, turn_price = pol["default_price"]
        policy = {"kind": kind, "state_dim": pol["state_dim"], "state_layout": pol["state_layout"],
                  "max_views": pol["max_views"], "default_price": {"run": run_price, "turn": turn_price}}
    else:
        role = "policy_head" if kind == "shared_backbone" else "policy"
        inputs = list(P.graph_io(root / old["graphs"][role]["file"])["inputs"])
        if "state_inputs" in pol and list(pol["state_inputs"]) != inputs:
            raise _fail(mpath, f"policy.state_inputs {pol['state_inputs']} are not graph {role!r}'s inputs {inputs}")
        if "uses_prev_probs" in pol and bool(pol["uses_prev_probs"]) != ("prev_probs" in inputs):
            raise _fail(mpath, f"policy.uses_prev_probs {pol['uses_prev_probs']} but graph {role!r} has inputs {inputs}")
        if "own_backbone" in pol and bool(pol["own_backbone"]) != ("policy_backbone" in old["graphs"]):
            raise _fail(mpath, f"policy.own_backbone {pol['own_backbone']} disagrees with the graphs")
        policy = {"kind": kind}
    manifest: dict[str, Any] = {
        "name": old["name"], "version": version or str(old["version"]), "labels": old["labels"],
        "input": old["input"],
        **({"gate": {"input": old["gate"]["input"]}} if "gate" in old else {}),
        "policy": policy,
        # format 1's reader took a missing labelling section as the paper's rule: say so explicitly
        "labelling": LabellingRule.from_dict(old.get("labelling")).to_dict(),
        "precision": old.get("precision", "fp32"),
        **({"providers": old["providers"]} if old.get("providers") else {}),
        "graphs": graphs,
    }

    training = P.relative(dict(old.get("training") or {}), paths_from)
    commit, dirty = training.pop("git_commit", None), training.pop("git_dirty", None)
    sources = {k: training.pop(k) for k in ("policy_checkpoint", "classifier_checkpoint") if k in training}
    if isinstance(training.get("policy"), dict) and training["policy"].get("checkpoint"):
        sources["policy_checkpoint"] = training["policy"]["checkpoint"]
    if "gate" in old:  # the gate's own record (format 1 kept a summary beside its input)
        gate = dict(training.get("gate") or {})
        for k in ("backbone", "val_single_view"):
            if k in old["gate"] and k not in gate:
                gate[k] = old["gate"][k]
        training["gate"] = gate
    if pol.get("variant") and isinstance(training.setdefault("policy", {}), dict):
        training["policy"].setdefault("variant", pol["variant"])
    made = [{**s, "reconstructed": True} for s in (steps or [])]
    if not made:
        made = [{"note": "format 1 did not record the command line"}]
    last = made[-1]
    if commit and not last.get("git_commit"):
        last["git_commit"] = commit
    if dirty and last.get("git_commit") == commit:
        last["git_dirty"] = True
    migration = P.step(command, via=None if command else "scenepolicy.export.migrate.migrate",
                       note=f"manifest format 1 -> {FORMAT_VERSION}; graphs unchanged", out_dir=root)
    networks, data = P.describe(manifest, training)
    provenance = {
        "created": old.get("created") or migration["at"],
        "steps": made + [migration],
        "networks": networks,
        "data": data,
        "sources": sources,
        "graphs": {r: g for r, g in graph_records.items() if g},
        "parity": old.get("parity") or {},
        "quantization": old.get("quantization"),
        "fp16": old.get("fp16"),
        "training": training,
        "evaluation": old.get("evaluation") or None,
        "exported_with": old.get("exported_with") or {},
    }
    provenance = P.relative(provenance, paths_from)

    previous = {name: (root / name).read_bytes() for name in (MANIFEST, PROVENANCE, NOTICE) if (root / name).is_file()}
    try:
        P.write_bundle_files(root, manifest, provenance)
        load_bundle(root)
    except BaseException:
        for name in (MANIFEST, PROVENANCE, NOTICE):
            if name in previous:
                (root / name).write_bytes(previous[name])
            elif (root / name).exists():
                (root / name).unlink()
        raise
    return root


def run(args: argparse.Namespace) -> int:
    from scenepolicy.bundle import load_bundle
    from scenepolicy.export.provenance import command_line

    from scenepolicy.export.cli import read_json_file

    steps = None
    if args.steps:
        steps = read_json_file(args.steps, "--steps")
        if not isinstance(steps, list) or not all(isinstance(s, dict) for s in steps):
            raise UserError(f"{args.steps}: --steps must be a JSON list of objects (command, git_commit, note)")
    root = migrate(args.bundle, steps, version=args.version,
                   command=command_line("scenepolicy export migrate-manifest", args, positional=("bundle",)))
    b = load_bundle(root)
    print(f"{root}: manifest format 1 -> 2 (bundle {b.name} {b.version}, graphs unchanged); "
          "wrote manifest.json, provenance.json, NOTICE")
    return 0
