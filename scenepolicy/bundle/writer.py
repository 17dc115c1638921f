"""Writing a bundle's manifest: ``write_manifest`` fills in the format version, the action order
and every graph's sha256, validates the result against the contract and writes it as readable
JSON (``json_text``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from scenepolicy.actions import ACTIONS
from scenepolicy.bundle.loader import parse_manifest, sha256_file
from scenepolicy.bundle.schema import FORMAT_VERSION, MANIFEST, Manifest


def json_text(value: Any, indent: int = 0) -> str:
    """JSON with two-space indents, short lists of numbers and names on one line (readable diffs)."""
    pad = " " * indent
    flat = lambda v: not isinstance(v, (dict, list)) or (isinstance(v, list) and all(map(flat, v)))  # noqa: E731
    if isinstance(value, (dict, list)) and value and all(map(flat, value.values() if isinstance(value, dict) else value)) \
            and len(json.dumps(value)) + indent <= 100:
        return json.dumps(value)
    if isinstance(value, dict) and value:
        items = [f'{pad}  {json.dumps(k)}: {json_text(v, indent + 2)}' for k, v in value.items()]
        return "{\n" + ",\n".join(items) + f"\n{pad}}}"
    if isinstance(value, list) and value:
        return "[\n" + ",\n".join(f"{pad}  {json_text(v, indent + 2)}" for v in value) + f"\n{pad}]"
    return json.dumps(value)


def manifest_text(manifest: Manifest) -> str:
    return json_text(manifest.model_dump(mode="json", exclude_none=True)) + "\n"


def write_manifest(root: str | Path, manifest: Manifest | dict[str, Any]) -> Path:
    """Fill in format_version, actions and each graph's sha256, validate against ``Manifest``,
    then write manifest.json. (``scenepolicy.export.provenance.write_bundle_files`` also reads
    each graph's tensors and opset from its file and writes provenance.json and the NOTICE.)"""
    root = Path(root)
    m = manifest.model_dump(mode="json", exclude_none=True) if isinstance(manifest, Manifest) else dict(manifest)
    m["format_version"] = FORMAT_VERSION
    m["actions"] = list(ACTIONS)
    m["graphs"] = {role: {**g, "sha256": sha256_file(root / g["file"])} for role, g in m["graphs"].items()}
    path = root / MANIFEST
    path.write_text(manifest_text(parse_manifest(m, path)))
    return path
