"""Exporter debug records taken out of a graph before it ships.

torch's exporters leave, on every node, the Python stack that built it (``doc_string`` from the
TorchScript exporter; ``metadata_props`` such as ``pkg.torch.onnx.stack_trace`` and
``pkg.torch.onnx.fx_node`` from the dynamo exporter), and int8 quantisation copies them along.
They name files on the machine that ran the export (its checkout and virtual environment) and play
no part in inference. ``write_bundle_files``, the last step of every export path, strips them.
"""

from __future__ import annotations

from pathlib import Path


def _graphs(graph):
    """``graph`` and every subgraph held by its nodes' attributes (If, Loop, Scan bodies)."""
    yield graph
    for node in graph.node:
        for attr in node.attribute:
            if attr.HasField("g"):
                yield from _graphs(attr.g)
            for sub in attr.graphs:
                yield from _graphs(sub)


def strip_build_traces(path: str | Path) -> bool:
    """Clear the doc strings and per-node metadata of the ONNX file at ``path``; rewrites it only when
    there was something to clear. Returns whether it did."""
    import onnx

    model = onnx.load(str(path))
    changed = bool(model.doc_string)
    model.doc_string = ""
    for graph in [g for root in [model.graph] for g in _graphs(root)] + [f for f in model.functions]:
        if graph.doc_string:
            graph.doc_string, changed = "", True
        for node in graph.node:
            if node.doc_string or len(node.metadata_props):
                changed = True
                node.doc_string = ""
                del node.metadata_props[:]
    if changed:
        onnx.save_model(model, str(path), save_as_external_data=False)
    return changed
