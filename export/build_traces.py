"""Records of the build machine taken out of a graph before it ships, and what names such a record.

torch's exporters leave, on every node, the Python stack that built it (``doc_string`` from the
TorchScript exporter; ``metadata_props`` such as ``pkg.torch.onnx.stack_trace`` and
``pkg.torch.onnx.fx_node`` from the dynamo exporter), and int8 quantisation copies them along.
They name files on the machine that ran the export (its checkout and virtual environment) and play
no part in inference. ``write_bundle_files``, the last step of every export path, strips them:
every doc string anywhere in the model, every node's metadata, and any other metadata entry (of
the model, a graph, a value, a function) whose key or value names a file (``build_paths``).
"""

from __future__ import annotations

import re
from pathlib import Path

# A path is read as a token: text between spaces, quotes, brackets, commas and semicolons.
_TOKEN = re.compile(r"[^\s\"'`<>|,;()\[\]]+")
_URL = re.compile(r"[A-Za-z][A-Za-z0-9+.-]*://")
_WINDOWS = re.compile(r"[A-Za-z]:[\\/]|\\\\[A-Za-z0-9]")
# folders that only a machine's own files are in, wherever they appear in a token ("../../tmp/x" too)
_MARKERS = ("/work/", "/home/", "/tmp/", "/root/", "/Users/", "site-packages", "dist-packages")


def build_paths(text: str) -> list[str]:
    """The paths in ``text`` that name a machine's own files: absolute paths (``/srv/x``, also after
    ``--flag=``; ``C:\\x``, ``D:/x``, ``\\\\host\\share``; ``file://`` URLs) and any token that
    passes through a home, temp, checkout or package folder (``../../tmp/x``, ``site-packages``).
    URLs of other schemes (``http://host/path``) and relative paths are not files of the machine;
    a route such as ``/v1/node`` is reported like any absolute path (the caller knows its routes)."""
    found = []
    for token in _TOKEN.findall(text):
        if _URL.match(token):
            if token.lower().startswith("file:"):
                found.append(token)
            continue
        piece = token.rsplit("=", 1)[-1]  # --out=/srv/x, key=/srv/x
        absolute = (piece.startswith("/") and len(piece) > 1 and piece[1] != "/") or _WINDOWS.match(piece)
        if absolute:
            found.append(piece)
        elif any(m in token for m in _MARKERS):
            found.append(token)
    return found


def _names_a_path(entry) -> bool:
    return bool(build_paths(entry.key) or build_paths(entry.value))


def _messages(message):
    """``message`` and every protobuf message inside it (graphs, nodes, values, tensors, attributes,
    subgraphs, functions)."""
    from google.protobuf.message import Message

    yield message
    for field, value in message.ListFields():
        if field.message_type is None:
            continue
        for item in (value if not isinstance(value, Message) else [value]):
            if isinstance(item, Message):
                yield from _messages(item)


def strip_build_traces(path: str | Path) -> bool:
    """Clear the doc strings, the node metadata and the metadata naming a file in the ONNX file at
    ``path``; rewrites it only when there was something to clear. Returns whether it did."""
    import onnx

    model = onnx.load(str(path))
    changed = False
    for message in _messages(model):
        fields = message.DESCRIPTOR.fields_by_name
        if "doc_string" in fields and message.doc_string:
            message.doc_string, changed = "", True
        if "metadata_props" not in fields:
            continue
        node = message.DESCRIPTOR.name == "NodeProto"  # a node's records are its exporter's, all of them
        drop = [i for i, entry in enumerate(message.metadata_props) if node or _names_a_path(entry)]
        for i in reversed(drop):
            del message.metadata_props[i]
        changed = changed or bool(drop)
    if changed:
        onnx.save_model(model, str(path), save_as_external_data=False)
    return changed
