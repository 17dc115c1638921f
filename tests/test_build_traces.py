"""Shipped graphs carry no exporter debug records: no stack traces or node metadata naming the build
machine's files (export/build_traces.py, run by every export path's last step)."""

from __future__ import annotations

from pathlib import Path

import pytest

import requires

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted((ROOT / "models" / "default").glob("*.onnx")) + sorted((ROOT / "tests" / "default_2_0_0").glob("*.onnx"))


def _traces(path: Path) -> list[str]:
    onnx = requires.module("onnx", requires.TRAIN_EXTRA)
    model = onnx.load(str(path))
    found = [f"node {n.name}: doc_string" for n in model.graph.node if n.doc_string]
    found += [f"node {n.name}: {p.key}" for n in model.graph.node for p in n.metadata_props]
    return found + (["model doc_string"] if model.doc_string else [])


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_shipped_graphs_name_no_build_machine_files(path):
    data = path.read_bytes()
    assert b'File "/' not in data and b"site-packages" not in data, path
    assert _traces(path) == [], path


def test_an_export_strips_the_exporters_traces(shared_bundle):
    """The tiny bundle goes through the real export path (torch exporters, then write_bundle_files)."""
    graphs = sorted(Path(shared_bundle).glob("*.onnx"))
    assert graphs
    for path in graphs:
        assert _traces(path) == [], path
        assert b'File "/' not in path.read_bytes(), path
