"""Reading a bundle folder: ``load_bundle`` validates its manifest against the contract
(``scenepolicy.bundle.schema``), checks every graph file's sha256 and returns a ``Bundle``;
errors are ``BundleError``s that name the file and what to fix."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from scenepolicy.bundle.schema import (FORMAT_VERSION, MANIFEST, POLICY_KINDS, POLICY_ROLE, PROVENANCE, ROLE_TENSORS, BundleError,
                                       GatedPolicy, Graph, Manifest, short_repr)
from scenepolicy.labelling import LabellingRule
from scenepolicy.preprocess import InputSpec


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()



@dataclass(frozen=True)
class Bundle:
    root: Path
    manifest: Manifest

    @property
    def name(self) -> str:
        return self.manifest.name

    @property
    def version(self) -> str:
        return self.manifest.version

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(self.manifest.labels)

    @property
    def policy_kind(self) -> str:
        return self.manifest.policy.kind

    @property
    def policy_role(self) -> str:
        return POLICY_ROLE[self.policy_kind]

    @property
    def policy_inputs(self) -> tuple[str, ...]:
        return tuple(self.graph(self.policy_role).inputs)

    @property
    def uses_prev_probs(self) -> bool:
        return "prev_probs" in self.policy_inputs

    @property
    def roles(self) -> tuple[str, ...]:
        return tuple(self.manifest.graphs)

    def has_graph(self, role: str) -> bool:
        return role in self.manifest.graphs

    @property
    def input_spec(self) -> InputSpec:
        return self.manifest.input.spec()

    @property
    def gate_spec(self) -> InputSpec:
        if self.manifest.gate is None:
            raise BundleError(f"{self.root}: policy kind {self.policy_kind!r} has no gate")
        return self.manifest.gate.input.spec()

    @property
    def default_price(self) -> tuple[float, float]:
        p = self._gated().default_price
        return float(p.run), float(p.turn)

    @property
    def state_dim(self) -> int:
        return self._gated().state_dim

    @property
    def state_parts(self) -> tuple[str, ...]:
        """The names of the policy state's parts, in order (``scenepolicy.gated_state.state_vector``'s ``parts``)."""
        return tuple(name for name, _ in self._gated().state_layout)

    @property
    def labelling(self) -> LabellingRule:
        return self.manifest.labelling.rule()

    @property
    def precision(self) -> str:
        return self.manifest.precision

    @property
    def providers(self) -> list[str] | None:
        return list(self.manifest.providers) if self.manifest.providers else None

    def graph(self, role: str) -> Graph:
        return self.manifest.graphs[role]  # type: ignore[index]

    def graph_path(self, role: str) -> Path:
        return self.root / self.graph(role).file

    def read_provenance(self) -> dict[str, Any]:
        """provenance.json (how the bundle was made), or {} where the bundle has none. Never
        needed to serve: for reports and people."""
        p = self.root / PROVENANCE
        if not p.is_file():
            return {}
        try:
            d = json.loads(p.read_text())
        except json.JSONDecodeError as e:
            raise BundleError(f"{p}: not valid JSON ({e})") from None
        return d if isinstance(d, dict) else {}

    def _gated(self) -> GatedPolicy:
        if not isinstance(self.manifest.policy, GatedPolicy):
            raise BundleError(f"{self.root}: policy kind {self.policy_kind!r} has no state or price (a gated bundle has)")
        return self.manifest.policy


def _require(cond: bool, where: Path, msg: str) -> None:
    if not cond:
        raise BundleError(f"{where}: {msg}")


def _location(loc: tuple) -> str:
    parts: list[str] = []
    for i, p in enumerate(loc):
        if i == 1 and loc[0] == "policy" and p in POLICY_KINDS:
            continue  # the union's tag, not a field
        if p == "[key]":
            continue
        parts.append(f"[{p}]" if isinstance(p, int) else str(p))
    return ".".join(parts).replace(".[", "[")


def explain(error: ValidationError, where: Path | str) -> BundleError:
    """The first problem pydantic found, as one line naming the file and the field."""
    errors = error.errors(include_url=False)
    e = errors[0]
    loc, typ, msg = _location(e["loc"]), e["type"], e["msg"]
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    if typ == "missing":
        text = f"required field {loc!r} missing"
    elif typ == "extra_forbidden":
        text = (f"unknown field {loc!r} (not part of manifest format {FORMAT_VERSION}: how the bundle was made "
                f"belongs in {PROVENANCE})")
    elif typ == "union_tag_not_found":
        text = f"required field '{loc}.kind' missing (one of {', '.join(POLICY_KINDS)})"
    elif typ == "union_tag_invalid":
        text = f"{loc}.kind: {short_repr(e['input'].get('kind'))} unknown (expected one of {', '.join(POLICY_KINDS)})"
    elif typ == "literal_error" and e["loc"][-1:] == ("[key]",):
        text = f"{loc}: unknown graph role {short_repr(e['input'])} (expected one of {list(ROLE_TENSORS)})"
    elif typ == "value_error" and not e["loc"]:
        text = msg
    else:
        text = f"{loc}: {msg}" + (f" (got {short_repr(e['input'])})" if typ != "value_error" and not isinstance(e["input"], dict) else "")
    more = f" (and {len(errors) - 1} more problem{'s' if len(errors) > 2 else ''})" if len(errors) > 1 else ""
    return BundleError(f"{where}: {text}{more}")


def parse_manifest(data: Any, where: Path | str = MANIFEST) -> Manifest:
    """Validate a manifest (the parsed JSON) against the contract; BundleError naming ``where``."""
    _require(isinstance(data, dict), Path(where), "manifest must be a JSON object")
    fv = data.get("format_version")
    if fv == 1:
        raise BundleError(f"{where}: format_version 1 (manifest and provenance in one file) is no longer read; "
                          f"convert it in place with `scenepolicy export migrate-manifest {Path(where).parent}` "
                          "(the graphs stay as they are)")
    _require(fv == FORMAT_VERSION, Path(where), f"format_version {fv!r} unsupported (this build reads {FORMAT_VERSION})")
    try:
        return Manifest.model_validate_json(json.dumps(data))
    except ValidationError as e:
        raise explain(e, where) from None


def read_manifest(root: str | Path) -> Manifest:
    """The manifest of the bundle folder ``root``, checked against the contract (the graphs are not
    opened); BundleError naming the file and what to fix."""
    root = Path(root)
    _require(root.is_dir(), root, "bundle folder not found (make one with `scenepolicy export`)")
    mpath = root / MANIFEST
    _require(mpath.is_file(), mpath, "manifest.json missing: not a scenepolicy bundle")
    try:
        data = json.loads(mpath.read_text())
    except json.JSONDecodeError as e:
        raise BundleError(f"{mpath}: not valid JSON ({e})") from None
    return parse_manifest(data, mpath)


def load_bundle(root: str | Path, verify_hashes: bool = True) -> Bundle:
    """Read and check a bundle; raise BundleError naming the file and what to fix."""
    root = Path(root)
    m = read_manifest(root)
    for role, g in m.graphs.items():
        f = root / g.file
        _require(f.is_file(), f, f"file of graph {role!r} missing")
        if verify_hashes:
            actual = sha256_file(f)
            _require(
                actual == g.sha256,
                f,
                f"sha256 mismatch for graph {role!r}: manifest says {g.sha256[:12]}..., file is {actual[:12]}... "
                "(the file was changed after export: re-export the bundle)",
            )
    return Bundle(root=root, manifest=m)
