"""Nothing that ships names a file of the machine that built it: no ONNX graph or JSON file of
models/default or tests/ (the 2.0.0 bundle, the fixtures), no other file of those bundles and no
graph a fresh export writes holds an absolute path or a package folder (export/build_traces.py:
``build_paths`` says what names one, ``strip_build_traces``, the export's last step, takes the
exporters' records out of every graph)."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

import requires
from scenepolicy.export.build_traces import build_paths

ROOT = Path(__file__).resolve().parents[1]
SHIPPED_DIRS = (ROOT / "models" / "default", ROOT / "tests")
BUNDLE_DIRS = (ROOT / "models" / "default", ROOT / "tests" / "default_2_0_0")  # every file of these ships
SKIP_DIRS = {"__pycache__", ".pytest_cache"}

# The API's own routes, as the service's route decorators declare them: "/v1/robots/{robot_id}/map"
# and its kind are URL paths of the service, not files.
_ROUTE = re.compile(r"@\w+\.(?:get|post|put|patch|delete)\(\s*\"(/[^\"]*)\"")
ROUTES = [re.compile(re.sub(r"\\\{[^}]*\\\}", "[^/]+", re.escape(r)))
          for f in sorted((ROOT / "service").rglob("*.py")) for r in _ROUTE.findall(f.read_text())]


def _shipped() -> list[Path]:
    """Every ONNX and JSON file under SHIPPED_DIRS, and every file of the bundle folders (their NOTICE too)."""
    found = {p for d in SHIPPED_DIRS for p in d.rglob("*") if p.suffix in (".onnx", ".json")}
    found |= set().union(*(d.iterdir() for d in BUNDLE_DIRS))
    return sorted(p for p in found if p.is_file() and not SKIP_DIRS & set(p.relative_to(ROOT).parts))


def _not_routes(paths: list[str]) -> list[str]:
    return [p for p in paths if not any(r.fullmatch(p) for r in ROUTES)]


def _json_strings(value, where: str = ""):
    """(where, text) for every key and string value in a JSON document."""
    if isinstance(value, str):
        yield where, value
    elif isinstance(value, dict):
        for k, v in value.items():
            yield f"{where}.{k}", k
            yield from _json_strings(v, f"{where}.{k}")
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _json_strings(v, f"{where}[{i}]")


def _proto_strings(message, where: str = "model"):
    """(where, text) for every string field anywhere in a protobuf message (an ONNX model: node and
    graph names, doc strings, metadata, attributes, subgraphs and functions alike)."""
    from google.protobuf.message import Message

    for field, value in message.ListFields():
        items = [value] if isinstance(value, (str, bytes, int, float, Message)) else list(value)
        for i, item in enumerate(items):
            at = f"{where}.{field.name}[{i}]"
            if isinstance(item, Message):
                yield from _proto_strings(item, at)
            elif isinstance(item, str):
                yield at, item
            elif field.name in ("s", "strings"):  # string attributes and string tensors hold bytes
                yield at, item.decode("utf-8", "replace")


def _onnx_findings(path: Path) -> list[str]:
    onnx = requires.module("onnx", requires.TRAIN_EXTRA)
    model = onnx.load(str(path), load_external_data=False)
    found = [f"{at}: {p!r}" for at, text in _proto_strings(model) for p in _not_routes(build_paths(text))]
    raw = path.read_bytes()  # weights are bytes no field walk reads: the package folders' names, as a backstop
    return found + [f"bytes: {m.decode()!r}" for m in (b"site-packages", b"dist-packages", b'File "/') if m in raw]


def _text_findings(path: Path) -> list[str]:
    text = path.read_text(encoding="utf-8", errors="replace")
    if path.suffix == ".json":
        return [f"{at}: {p!r}" for at, s in _json_strings(json.loads(text)) for p in _not_routes(build_paths(s))]
    return [f"line {n}: {p!r}" for n, line in enumerate(text.splitlines(), 1) for p in _not_routes(build_paths(line))]


SHIPPED = _shipped()


def test_the_check_covers_the_shipped_bundles_and_fixtures():
    names = {p.relative_to(ROOT).as_posix() for p in SHIPPED}
    assert {"models/default/manifest.json", "models/default/provenance.json", "models/default/NOTICE",
            "models/default/backbone.int8.onnx", "tests/default_2_0_0/gate_backbone.onnx",
            "tests/default_manifest_format1.json", "tests/fixtures/sessions_v1.json"} <= names
    assert any(r.fullmatch("/v1/robots/r1/nodes/n7/view") for r in ROUTES) and any(r.fullmatch("/healthz") for r in ROUTES)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_shipped_file_names_no_build_machine_path(path):
    findings = _onnx_findings(path) if path.suffix == ".onnx" else _text_findings(path)
    assert findings == [], f"{path.relative_to(ROOT)} names the build machine's files: {findings[:5]}"


@pytest.mark.parametrize("text, expected", [
    ("/work/shared/data/places5/train", ["/work/shared/data/places5/train"]),
    ("10% of /home/ana/photos held out", ["/home/ana/photos"]),
    ("scenepolicy export --out /srv/build/models/default", ["/srv/build/models/default"]),
    ("--classifier-bundle=/opt/b", ["/opt/b"]),
    ("data/homes/test, /mnt/photos/val", ["/mnt/photos/val"]),
    ("../../tmp/pytest-of-ci/bundle", ["../../tmp/pytest-of-ci/bundle"]),
    ("lib/python3.11/site-packages/torch", ["lib/python3.11/site-packages/torch"]),
    ('File "/usr/lib/python3.11/site-packages/torch/onnx/_internal.py", line 3', ["/usr/lib/python3.11/site-packages/torch/onnx/_internal.py"]),
    (r"C:\Users\ana\venv\Lib\site-packages\torch", [r"C:\Users\ana\venv\Lib\site-packages\torch"]),
    ("D:/builds/bundle", ["D:/builds/bundle"]),
    (r"\\fileserver\share\models", [r"\\fileserver\share\models"]),
    ("file:///root/model.onnx", ["file:///root/model.onnx"]),
])
def test_build_paths_names_absolute_paths_and_package_folders(text, expected):
    assert build_paths(text) == expected


@pytest.mark.parametrize("text", [
    "data/homes/test, ../shared/data/places5/val", "runs/gated/best.pt", "http://127.0.0.1:40027/openapi.json",
    "acc / runs per node", "0.42 runs/node", "N/A", "gated_fixture._TinyGate/conv: torch.nn.modules.conv.Conv2d",
    "p_net_0_weight: PARAMETER target='net.0.weight'", "// a comment", "{s40: VR[1, 4096]}", "docs/results/frontier.png",
])
def test_build_paths_leaves_relative_paths_urls_and_prose_alone(text):
    assert build_paths(text) == []


def test_api_routes_are_not_taken_for_files():
    assert build_paths("POST /v1/node/{node_id}/view") == ["/v1/node/{node_id}/view"]
    assert _not_routes(build_paths("POST /v1/node/n1/view, GET /v1/robots/r1/map.svg and /healthz")) == []
    assert _not_routes(build_paths("GET /v1/nodes/../../etc/passwd")) == ["/v1/nodes/../../etc/passwd"]


def _model_with_records(onnx):
    """A graph carrying a doc string or a path in every place a proto has one: model, graph, inputs,
    outputs, value infos, initializers, node attributes, an If's subgraphs, a function."""
    from onnx import TensorProto, helper

    trace = 'File "/home/build/venv/lib/python3.11/site-packages/torch/nn/modules/linear.py", line 125'

    def doc(proto):
        proto.doc_string = trace
        return proto

    branch = lambda name: helper.make_graph([doc(helper.make_node("Identity", ["x"], [name]))], name, [],  # noqa: E731
                                            [doc(helper.make_tensor_value_info(name, TensorProto.FLOAT, [1]))])
    cond = doc(helper.make_node("If", ["flag"], ["y"], then_branch=branch("t"), else_branch=branch("e")))
    cond.attribute[0].doc_string = trace
    helper.set_metadata_props(cond, {"pkg.torch.onnx.stack_trace": trace})
    twice = helper.make_function("local", "Twice", ["a"], ["b"], [helper.make_node("Add", ["a", "a"], ["b"], doc_string=trace)],
                                 [helper.make_opsetid("", 18)], doc_string=trace)
    call = helper.make_node("Twice", ["y"], ["z"], domain="local")
    weight = doc(helper.make_tensor("w", TensorProto.FLOAT, [1], [1.0]))
    graph = helper.make_graph([cond, call, helper.make_node("Mul", ["z", "w"], ["out"])], "g",
                              [doc(helper.make_tensor_value_info("flag", TensorProto.BOOL, [])),
                               helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])],
                              [doc(helper.make_tensor_value_info("out", TensorProto.FLOAT, [1]))], [weight],
                              doc_string=trace, value_info=[doc(helper.make_tensor_value_info("y", TensorProto.FLOAT, [1]))])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18), helper.make_opsetid("local", 1)],
                              functions=[twice], doc_string=trace)
    helper.set_metadata_props(model.graph, {"pkg.torch.export.ExportedProgram.graph_signature": "x: USER_INPUT",
                                      "source": "/work/main/runs/gated/best.pt"})
    helper.set_metadata_props(model.graph.value_info[0], {"pkg.torch.onnx.original_node_name": "y",
                                                    "pkg.torch.onnx.stack_trace": trace})
    helper.set_metadata_props(model, {"onnx.infer": "onnxruntime.quant", "exported_from": "C:\\build\\models"})
    return model


def test_strip_build_traces_clears_every_doc_string_and_every_record_naming_a_path(tmp_path):
    onnx = requires.module("onnx", requires.TRAIN_EXTRA)
    ort = requires.module("onnxruntime", requires.TRAIN_EXTRA)
    import numpy as np

    from scenepolicy.export.build_traces import strip_build_traces

    path = tmp_path / "records.onnx"
    onnx.save_model(_model_with_records(onnx), str(path))
    feed = {"flag": np.array(True), "x": np.array([1.5], np.float32)}
    before = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(None, feed)
    assert _onnx_findings(path)

    assert strip_build_traces(path) is True
    assert _onnx_findings(path) == []
    model = onnx.load(str(path))
    assert [at for at, text in _proto_strings(model) if at.endswith(("doc_string[0]",)) and text] == []
    # records that name no file stay: they are not the build machine's
    assert {p.key: p.value for p in model.metadata_props} == {"onnx.infer": "onnxruntime.quant"}
    assert {p.key for p in model.graph.metadata_props} == {"pkg.torch.export.ExportedProgram.graph_signature"}
    assert {p.key for p in model.graph.value_info[0].metadata_props} == {"pkg.torch.onnx.original_node_name"}
    after = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(None, feed)
    assert [a.tolist() for a in after] == [b.tolist() for b in before] == [[3.0]]
    assert strip_build_traces(path) is False


@pytest.mark.parametrize("path", [p for p in SHIPPED if p.suffix == ".onnx"], ids=lambda p: p.relative_to(ROOT).as_posix())
def test_shipped_graphs_are_as_the_export_path_leaves_them(path, tmp_path):
    """The export's last step would change nothing in a shipped graph: its bytes (and sha256) are final."""
    requires.module("onnx", requires.TRAIN_EXTRA)
    from scenepolicy.export.build_traces import strip_build_traces

    copy = shutil.copy2(path, tmp_path / path.name)
    assert strip_build_traces(copy) is False
    assert Path(copy).read_bytes() == path.read_bytes()


def test_an_export_writes_graphs_that_name_no_build_machine_path(shared_bundle, gated_bundle, tmp_path):
    """The tiny bundles go through the real export path (torch's exporters, then write_bundle_files):
    their graphs name no file, and no doc string or node record is left for the last step to strip."""
    requires.module("onnx", requires.TRAIN_EXTRA)
    from scenepolicy.export.build_traces import strip_build_traces

    graphs = sorted(Path(shared_bundle).glob("*.onnx")) + sorted(Path(gated_bundle).glob("*.onnx"))
    assert len(graphs) >= 5
    assert {g.name: _onnx_findings(g) for g in graphs} == {g.name: [] for g in graphs}
    for i, g in enumerate(graphs):
        assert strip_build_traces(shutil.copy2(g, tmp_path / f"{i}_{g.name}")) is False, g
