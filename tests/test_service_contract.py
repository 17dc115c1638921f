"""The service's contract: the OpenAPI schema (stable operation ids, each field in one place with
one type, the error codes as an enum, examples that are real answers, the API key schemes, the API's version),
the documentation pages served offline, the ``serve`` flags generated from the settings, the
routers' layout, and session states written by the previous version. Through FastAPI's
TestClient and through real HTTP (``scenepolicy serve`` on a free loopback port)."""

from __future__ import annotations

import argparse
import io
import json
import os
import re
import secrets
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import jsonschema
import numpy as np
import pytest
from fastapi.testclient import TestClient
from PIL import Image

from scenepolicy.service.app import create_app
from scenepolicy.service.schemas import ERRORS, ErrorCode
from scenepolicy.versions import API_VERSION
from scenepolicy.service.settings import Settings

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = Path(__file__).resolve().parent / "fixtures"

OPERATION_IDS = {
    ("post", "/v1/node"): "postNode",
    ("post", "/v1/node/{node_id}/view"): "postView",
    ("post", "/v1/robots/{robot_id}/nodes"): "postRobotNode",
    ("post", "/v1/robots/{robot_id}/nodes/{node_id}/view"): "postRobotView",
    ("get", "/v1/robots/{robot_id}/map"): "getMap",
    ("get", "/v1/robots/{robot_id}/map.svg"): "getMapSvg",
    ("delete", "/v1/robots/{robot_id}"): "deleteRobot",
    ("get", "/v1/labels"): "getLabels",
    ("get", "/v1/robots"): "getRobots",
    ("get", "/v1/robots/{robot_id}/map/nodes"): "getMapNodes",
    ("get", "/healthz"): "getHealth",
    ("get", "/readyz"): "getReadiness",
    ("get", "/metrics"): "getMetrics",
}


def png(seed: int, size: int = 40) -> bytes:
    buf = io.BytesIO()
    Image.fromarray((np.random.default_rng(seed).random((size, size, 3)) * 255).astype(np.uint8)).save(buf, "PNG")
    return buf.getvalue()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def app_client(shared_bundle):
    with TestClient(create_app(Settings(bundle=shared_bundle))) as c:
        yield c


@pytest.fixture(scope="module")
def http_server(shared_bundle, tmp_path_factory):
    """``scenepolicy serve`` on a free loopback port (this module's own: only what these tests need)."""
    port = _free_port()
    log = open(tmp_path_factory.mktemp("contract") / "server.log", "wb")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-m", "scenepolicy.cli", "serve", "--bundle", str(shared_bundle),
                             "--host", "127.0.0.1", "--port", str(port), "--log-level", "warning"],
                            cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while True:
        assert proc.poll() is None, f"server exited: {Path(log.name).read_text()[-2000:]}"
        try:
            if httpx.get(url + "/readyz", timeout=1).status_code == 200:
                break
        except httpx.HTTPError:
            pass
        assert time.monotonic() < deadline, "server not ready in 60 s"
        time.sleep(0.1)
    with httpx.Client(base_url=url, timeout=10) as c:
        yield c
    proc.terminate()
    proc.wait(10)
    log.close()


@pytest.fixture(params=["testclient", "http"])
def api(request):
    """The same checks through FastAPI's TestClient and through real HTTP."""
    return request.getfixturevalue("app_client" if request.param == "testclient" else "http_server")


@pytest.fixture(scope="module")
def spec(app_client):
    return app_client.get("/openapi.json").json()


def operations(spec):
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            yield method, path, op


# ---- operation ids ---------------------------------------------------------------------------------
def test_operation_ids_are_stable_and_readable(api):
    spec = api.get("/openapi.json").json()
    got = {(m, p): op.get("operationId") for m, p, op in operations(spec)}
    assert got == OPERATION_IDS
    assert len(set(got.values())) == len(got)
    assert all(re.fullmatch(r"[a-z]+(?:[A-Z][a-z]*)*", v) for v in got.values())


# ---- one place per field, one type -------------------------------------------------------------------
def _type(schema: dict) -> str:
    branches = [b for b in schema.get("anyOf", [schema]) if b.get("type") != "null"]
    assert len(branches) == 1, schema
    return branches[0]["type"] + ("/binary" if branches[0].get("format") == "binary" else "")


def test_each_field_has_one_place_and_one_type(spec):
    types: dict[str, set[str]] = {}
    for method, path, op in operations(spec):
        places: dict[str, str] = {}
        for prm in op.get("parameters", []):
            assert prm["name"] not in places, (path, prm["name"])
            places[prm["name"]] = prm["in"]
            types.setdefault(prm["name"], set()).add(_type(prm["schema"]))
        body = op.get("requestBody", {}).get("content", {})
        for media, content in body.items():
            for name, prop in content["schema"].get("properties", {}).items():
                assert name not in places, f"{method} {path}: {name} is a {places[name]} parameter and a {media} field"
                places[name] = media
                types.setdefault(name, set()).add(_type(prop))
    one_type = {name: ts for name, ts in types.items() if len(ts) != 1}
    assert not one_type, one_type
    assert types["new_path"] == types["abandon_pending"] == {"boolean"}
    assert types["price"] == {"number"} and types["pose"] == {"string"}
    form = spec["paths"]["/v1/node"]["post"]
    assert "parameters" not in form  # the multipart route: form fields only
    assert set(form["requestBody"]["content"]) == {"multipart/form-data"}
    assert {p["name"] for p in spec["paths"]["/v1/node/{node_id}/view"]["post"]["parameters"]} == {"node_id"}


def test_the_form_parser_and_the_schema_name_the_same_fields(spec):
    from scenepolicy.service.multipart import FIELDS
    from scenepolicy.service.schemas import NodeForm, ViewForm

    node = spec["paths"]["/v1/node"]["post"]["requestBody"]["content"]["multipart/form-data"]["schema"]
    view = spec["paths"]["/v1/node/{node_id}/view"]["post"]["requestBody"]["content"]["multipart/form-data"]["schema"]
    assert set(node["properties"]) == set(FIELDS) == set(NodeForm.model_fields)
    assert set(view["properties"]) == set(ViewForm.model_fields) == {"robot_id", "session_id", "image"}
    assert node["required"] == view["required"] == ["robot_id", "image"]
    raw = {p["name"] for p in spec["paths"]["/v1/robots/{robot_id}/nodes"]["post"]["parameters"] if p["in"] == "query"}
    assert raw == set(FIELDS) - {"robot_id", "image"}


def test_boolean_form_fields_are_sent_as_true_and_false(app_client):
    """What a schema-driven client sends for the boolean form fields is understood."""
    for value, first in (("true", True), ("false", False)):
        robot = f"flags-{value}"
        assert app_client.post("/v1/node", data={"robot_id": robot}, files={"image": ("i.png", png(1))}).status_code == 200
        r = app_client.post("/v1/node", data={"robot_id": robot, "new_path": value, "abandon_pending": "true"},
                            files={"image": ("i.png", png(2))})
        assert r.status_code == 200 and r.json()["first_node"] is first, r.text


# ---- error codes ------------------------------------------------------------------------------------
def test_error_body_error_is_an_enum_of_the_codes(spec):
    body = spec["components"]["schemas"]["ErrorBody"]
    ref = body["properties"]["error"]["$ref"].split("/")[-1]
    enum = spec["components"]["schemas"][ref]
    assert enum["type"] == "string" and enum["enum"] == list(ERRORS)
    assert [c.name for c in ErrorCode] == [c.value for c in ErrorCode] == list(ERRORS)  # one name per error


# ---- examples ---------------------------------------------------------------------------------------
def _validator(spec: dict, schema: dict) -> jsonschema.Draft202012Validator:
    text = json.dumps({**schema, "$defs": spec["components"]["schemas"]}).replace('"#/components/schemas/', '"#/$defs/')
    return jsonschema.Draft202012Validator(json.loads(text))


def _documented_examples(spec: dict):
    """(where, example, schema) for every example of the schema: in schema objects (lists) and in
    media type objects (named Example Objects)."""
    def walk(node, where):
        if isinstance(node, dict):
            if isinstance(node.get("examples"), list) and ("type" in node or "properties" in node or "anyOf" in node):
                bare = {k: v for k, v in node.items() if k != "examples"}
                for i, ex in enumerate(node["examples"]):
                    yield f"{where}.examples[{i}]", ex, bare
            if isinstance(node.get("examples"), dict) and "schema" in node:
                for name, ex in node["examples"].items():
                    yield f"{where}.examples.{name}", ex["value"], node["schema"]
            for k, v in node.items():
                if k != "examples":
                    yield from walk(v, f"{where}.{k}")
        elif isinstance(node, list):
            for i, v in enumerate(node):
                yield from walk(v, f"{where}[{i}]")

    yield from walk(spec, "$")


def test_every_documented_example_validates_against_its_schema(spec):
    found = list(_documented_examples(spec))
    assert len(found) > 100, len(found)
    bad = []
    for where, example, schema in found:
        errors = sorted(_validator(spec, schema).iter_errors(example), key=str)
        if errors:
            bad.append(f"{where}: {errors[0].message}")
    assert not bad, "\n".join(bad[:20])
    codes = {ex["error"] for where, ex, _ in found if ".responses." in where and isinstance(ex, dict) and "error" in ex}
    assert codes >= set(ERRORS) - {"not_found", "method_not_allowed"}


def _shape(x):
    if isinstance(x, dict):
        return {k: _shape(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_shape(v) for v in x[:1]]
    return "number" if isinstance(x, (int, float)) and not isinstance(x, bool) else type(x).__name__


def test_examples_have_the_shape_of_real_answers(api, spec):
    """The view_pending example and a real view_pending answer; real errors validate against the
    documented schema of their route and status."""
    robot = "shape-" + secrets.token_hex(4)
    sent = 0
    while True:  # the tiny bundle rotates on one of these images
        r = api.post("/v1/node", data={"robot_id": robot, "node_id": f"n{sent}", "abandon_pending": "true"},
                     files={"image": ("i.png", png(100 + sent))})
        assert r.status_code == 200, r.text
        sent += 1
        if r.json()["status"] == "awaiting_view":
            break
        assert sent < 30, "no rotate answer"
    pending = api.post("/v1/node", data={"robot_id": robot, "node_id": "x"}, files={"image": ("i.png", png(7))})
    assert pending.status_code == 409
    responses = spec["paths"]["/v1/node"]["post"]["responses"]
    example = responses["409"]["content"]["application/json"]["examples"]["view_pending"]["value"]
    assert _shape(example) == _shape(pending.json())
    real = [
        ("/v1/node", "409", pending),
        ("/v1/node", "422", api.post("/v1/node", data={"robot_id": robot, "pose": "1,2"}, files={"image": ("i.png", png(8))})),
        ("/v1/robots/{robot_id}/nodes", "422", api.post(f"/v1/robots/{robot}/nodes", params={"pose": "1"}, content=png(8),
                                                        headers={"content-type": "image/png"})),
        ("/v1/robots/{robot_id}/nodes", "415", api.post(f"/v1/robots/{robot}/nodes", content=b"x",
                                                        headers={"content-type": "text/plain"})),
        ("/v1/robots/{robot_id}/map", "404", api.get("/v1/robots/nobody/map")),
    ]
    for path, status, resp in real:
        assert str(resp.status_code) == status, resp.text
        ops = spec["paths"][path]
        schema = next(iter(ops.values()))["responses"][status]["content"]["application/json"]["schema"]
        _validator(spec, schema).validate(resp.json())


# ---- API keys: fastapi.security schemes, always declared; optional while the server has no keys ------
OPS_ROUTES = ("/healthz", "/readyz", "/metrics")
KEY_SCHEMES = [{"ApiKey": []}, {"Bearer": []}]


def _check_schemes(spec) -> None:
    schemes = spec["components"]["securitySchemes"]
    assert schemes["ApiKey"]["type"] == "apiKey" and schemes["ApiKey"]["in"] == "header"
    assert schemes["ApiKey"]["name"] == "X-API-Key"
    assert schemes["Bearer"]["type"] == "http" and schemes["Bearer"]["scheme"] == "bearer"


def test_key_schemes_declared_and_optional_without_keys(api):
    spec = api.get("/openapi.json").json()
    _check_schemes(spec)
    for method, path, op in operations(spec):
        want = None if path in OPS_ROUTES else [*KEY_SCHEMES, {}]  # {}: no key is fine too
        assert op.get("security") == want, (method, path)
    assert "optional" in spec["info"]["description"]
    assert all("optional" in s["description"] for s in spec["components"]["securitySchemes"].values())
    # a client generated from this schema may send a key: the keyless server answers it all the same
    assert api.get("/v1/labels", headers={"X-API-Key": "any-key-at-all"}).status_code == 200
    assert api.get("/v1/labels", headers={"Authorization": "Bearer any-key-at-all"}).status_code == 200


def test_key_schemes_required_with_keys(shared_bundle):
    with TestClient(create_app(Settings(bundle=shared_bundle, api_keys=["contract-key-1234"]))) as c:
        assert c.get("/openapi.json").status_code == 401  # the schema needs a key too (unless --public-docs)
        keyed = c.get("/openapi.json", headers={"X-API-Key": "contract-key-1234"}).json()
    _check_schemes(keyed)
    for method, path, op in operations(keyed):  # /metrics needs a key once the server has keys
        assert op.get("security") == (None if path in ("/healthz", "/readyz") else KEY_SCHEMES), (method, path)
    assert "optional" not in keyed["info"]["description"]
    assert "optional" not in json.dumps(keyed["components"]["securitySchemes"])


# ---- versions: the API's own in info.version, the bundle's beside it ------------------------------------
def test_info_version_is_the_api_version(api, shared_bundle):
    spec = api.get("/openapi.json").json()
    assert re.fullmatch(r"\d+\.\d+\.\d+", API_VERSION)
    assert spec["info"]["version"] == API_VERSION
    bundle_version = json.loads((shared_bundle / "manifest.json").read_text())["version"]
    assert bundle_version != API_VERSION  # the check below could not tell them apart otherwise
    assert spec["info"]["x-bundle-version"] == bundle_version
    assert api.get("/readyz").json()["bundle"]["version"] == bundle_version
    assert all(p.startswith(f"/v{API_VERSION.split('.')[0]}/") for p in spec["paths"] if p not in OPS_ROUTES)


def test_the_sdk_speaks_the_api_version():
    import scenepolicy_client

    assert scenepolicy_client.API_VERSION == API_VERSION


# ---- /docs and /redoc offline -----------------------------------------------------------------------
EXTERNAL = re.compile(r"""(?:src|href|url)\s*[=:(]\s*['"]?\s*(?:https?:)?//""", re.I)


@pytest.mark.parametrize("page,asset_words", [("/docs", {"swagger-ui-bundle.js": "SwaggerUIBundle", "swagger-ui.css": ".swagger-ui"}),
                                              ("/redoc", {"redoc.standalone.js": "Redoc"})])
def test_docs_pages_load_everything_from_the_service(api, page, asset_words):
    r = api.get(page)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    html = r.text
    assert not EXTERNAL.search(html), EXTERNAL.search(html).group(0)
    assert "cdn." not in html and "://" not in html
    refs = re.findall(r"""(?:src|href|spec-url)=["']([^"']+)["']""", html) + re.findall(r"""url:\s*['"]([^'"]+)['"]""", html)
    assert "/openapi.json" in refs
    for name, word in asset_words.items():
        url = next(u for u in refs if u.endswith("/" + name))
        a = api.get(url)
        assert a.status_code == 200 and len(a.content) > 10_000 and word in a.text[:2_000_000], (url, a.status_code)
    for url in refs:
        assert api.get(url).status_code == 200, url
    assert api.get("/docs/assets/nothing.js").status_code == 404


def test_docs_say_what_is_missing_without_the_assets(shared_bundle, monkeypatch):
    from scenepolicy.service.routes import docs

    monkeypatch.setattr(docs, "assets_dir", lambda: None)
    with TestClient(create_app(Settings(bundle=shared_bundle))) as c:
        for page in ("/docs", "/redoc"):
            r = c.get(page)
            assert r.status_code == 200 and "fastapi-offline" in r.text and "://" not in r.text
        assert c.get("/docs/assets/swagger-ui-bundle.js").status_code == 404


# ---- settings declared once: the serve flags -----------------------------------------------------------
def _serve_parser() -> argparse.ArgumentParser:
    from scenepolicy.service import cli

    p = argparse.ArgumentParser()
    cli.add_arguments(p)
    return p


def test_every_setting_is_a_flag_with_its_description_and_default():
    from scenepolicy.service import cli

    parser = _serve_parser()
    actions = {a.dest: a for a in parser._actions}
    help_text = parser.format_help()
    for name, field in Settings.model_fields.items():
        assert name in actions, f"setting {name} has no flag"
        a = actions[name]
        assert cli.flag_of(name) in a.option_strings
        assert field.description and field.description.split(";")[0][:20] in " ".join(a.help.split()), name
        assert f"SCENEPOLICY_{name.upper()}" in a.help and "default" in a.help
    assert set(actions) - {"help", "api_key_file"} == set(Settings.model_fields)
    for old in ("--bundle", "--host", "--port", "--workers", "--store", "--threads", "--api-key", "--api-key-file",
                "--keys-file", "--ttl", "--max-sessions", "--providers", "--log-level"):  # the flags of earlier versions
        assert old in help_text


@pytest.fixture
def own_environment():
    """settings_from writes the flags into os.environ: restore it afterwards."""
    saved = dict(os.environ)
    for name in Settings.model_fields:
        os.environ.pop(f"SCENEPOLICY_{name.upper()}", None)
    try:
        yield
    finally:
        os.environ.clear()
        os.environ.update(saved)


def test_flags_become_settings(own_environment, tmp_path):
    from scenepolicy.service import cli

    os.environ["SCENEPOLICY_MAX_WIDTH"] = "1000"  # the environment stands where no flag is given
    keys = tmp_path / "keys.txt"
    keys.write_text("# comment\nfile-key-12345678\n")
    args = _serve_parser().parse_args(["--bundle", "b", "--port", "9000", "--ttl", "12.5", "--max-body-bytes", "2048",
                                       "--providers", "CPUExecutionProvider, CUDAExecutionProvider",
                                       "--api-key", "flag-key-12345678", "--api-key-file", str(keys),
                                       "--store-prefix", "x:", "--lock-lease-s", "4"])
    s = cli.settings_from(args)
    assert (s.bundle, s.port, s.ttl_s, s.max_body_bytes, s.store_prefix, s.lock_lease_s) == (Path("b"), 9000, 12.5, 2048, "x:", 4.0)
    assert s.providers == ["CPUExecutionProvider", "CUDAExecutionProvider"] and s.max_width == 1000
    assert s.api_keys == ["flag-key-12345678", "file-key-12345678"]
    assert os.environ["SCENEPOLICY_TTL_S"] == "12.5"  # worker processes read the same settings
    with pytest.raises(Exception, match="bad setting: port"):
        cli.settings_from(_serve_parser().parse_args(["--port", "70000"]))


# ---- layout: routers per resource, create_app assembles ----------------------------------------------
def test_routes_live_in_their_routers(spec):
    from scenepolicy.service import app as app_module
    from scenepolicy.service.routes import docs, fleet, health, labels, maps, nodes

    owners = {}
    for module in (nodes, maps, labels, health, docs, fleet):
        for route in module.router.routes:
            for method in route.methods:
                owners[(method.lower(), route.path)] = module.__name__.rsplit(".", 1)[-1]
    assert {k for k in owners if owners[k] != "docs"} == set(OPERATION_IDS)
    assert owners[("post", "/v1/node")] == owners[("post", "/v1/robots/{robot_id}/nodes/{node_id}/view")] == "nodes"
    assert owners[("get", "/v1/robots/{robot_id}/map")] == owners[("delete", "/v1/robots/{robot_id}")] == "maps"
    assert {owners[("get", p)] for p in ("/healthz", "/readyz", "/metrics")} == {"health"}
    assert owners[("get", "/v1/robots")] == owners[("get", "/v1/robots/{robot_id}/map/nodes")] == "fleet"
    assert [r.path for r in fleet.ui_router.routes] == ["/ui"]  # not in the schema (an HTML page)
    assert {p for (_, p), o in owners.items() if o == "docs"} == {"/docs", "/redoc", "/docs/assets/{name}"}
    assert "@app." not in Path(app_module.__file__).read_text()  # create_app only assembles


# ---- session states of the previous version ---------------------------------------------------------
@pytest.fixture(scope="module")
def old_sessions():
    return json.loads((FIXTURES / "sessions_v1.json").read_text())["sessions"]


def test_states_of_the_previous_version_round_trip(old_sessions):
    from scenepolicy.service.state import LookPending, MapRecord, PendingView, SessionState

    kinds = set()
    for robot, s in old_sessions.items():
        state = SessionState.from_bytes(s["state"].encode())
        assert json.loads(state.to_bytes()) == json.loads(s["state"]), robot
        kinds.add(type(state.pending).__name__)
        for rec in s["records"]:
            assert json.loads(MapRecord.model_validate_json(rec).model_dump_json(exclude_unset=True)) == json.loads(rec)
        again = SessionState.from_bytes(state.to_bytes())
        assert again.to_bytes() == state.to_bytes()
    assert kinds == {PendingView.__name__, LookPending.__name__, "NoneType"}


@pytest.mark.parametrize("robot", ["shared-pending", "two-pending", "gated-pending"])
def test_sessions_of_the_previous_version_go_on(robot, old_sessions, shared_bundle, two_input_bundle, gated_bundle):
    """A state the previous version stored: the same map, then its pending view and a next node."""
    bundle = {"shared": shared_bundle, "two": two_input_bundle, "gated": gated_bundle}[robot.split("-")[0]]
    s = old_sessions[robot]
    with TestClient(create_app(Settings(bundle=bundle))) as c:
        store = c.app.state.core.store
        ids = [json.loads(r)["node"]["node_id"] for r in s["records"]]
        with store.transaction(robot) as txn:
            txn.save(s["state"].encode(), [r.encode() for r in s["records"]], ids, session_id="old-session")
        got = c.get(f"/v1/robots/{robot}/map").json()
        expected = dict(s["map"], session_id="old-session")  # the map now says of every node whether it is unknown
        expected["nodes"] = [dict(n, unknown=n.get("unknown", False)) for n in expected["nodes"]]
        assert got == expected
        pending = got["pending"]["node_id"]
        v = c.post(f"/v1/node/{pending}/view", data={"robot_id": robot, "session_id": "old-session"},
                   files={"image": ("v.png", png(5))})
        assert v.status_code == 200, v.text
        while v.json()["status"] == "awaiting_view":  # a gated node may look further
            v = c.post(f"/v1/node/{pending}/view", data={"robot_id": robot}, files={"image": ("v.png", png(6))})
            assert v.status_code == 200, v.text
        n = c.post("/v1/node", data={"robot_id": robot, "node_id": "next", "abandon_pending": "true"},
                   files={"image": ("i.png", png(9))})
        assert n.status_code == 200 and n.json()["index"] == v.json()["index"] + 1 and not n.json()["first_node"], n.text
        m = c.get(f"/v1/robots/{robot}/map").json()
        assert [x["node_id"] for x in m["nodes"]][:len(got["nodes"]) + 1] == [*(x["node_id"] for x in got["nodes"]), pending]
        assert m["nodes"][:len(got["nodes"])] == got["nodes"]


@pytest.mark.parametrize("store", ["memory", "redis"])
@pytest.mark.parametrize("kind", ["two_input", "gated"])
def test_the_stores_round_trip_the_typed_state(store, kind, request, two_input_bundle, gated_bundle):
    """What a store keeps is the typed state's JSON: it loads back to the same bytes, and the map
    read from its records is the map the API answers."""
    from scenepolicy.service import session
    from scenepolicy.service.state import MapRecord, SessionState

    extra = {}
    if store == "redis":
        extra = dict(store=request.getfixturevalue("redis_server").url, store_prefix=f"typed{time.monotonic_ns()}:")
    bundle = two_input_bundle if kind == "two_input" else gated_bundle
    robot = f"typed-{kind}"
    with TestClient(create_app(Settings(bundle=bundle, **extra))) as c:
        for i in range(7):
            f = {"robot_id": robot, "node_id": f"n{i}", "abandon_pending": "true", "pose": f"{i},0,{10 * i}"}
            if i == 4:
                f["new_path"] = "true"
            assert c.post("/v1/node", data=f, files={"image": ("i.png", png(40 + i))}).status_code == 200
        snap = c.app.state.core.store.snapshot(robot)
        state = SessionState.from_bytes(snap.blob)
        assert state.to_bytes() == snap.blob and state.pending is not None and state.prev is not None
        for rec in snap.records:
            assert MapRecord.model_validate_json(rec).model_dump_json(exclude_unset=True).encode() == rec
        api_map = c.get(f"/v1/robots/{robot}/map").json()
        mine = json.loads(json.dumps(c.app.state.core.map_of(session.full_state(snap.blob, snap.records))))
        shown = [{k: n.get(k, False) if k == "unknown" else n[k] for k in api}  # the API shows fewer fields; unknown
                 for n, api in zip(mine.pop("nodes"), api_map["nodes"])]  # is stored only when true
        assert shown == api_map.pop("nodes") and len(shown) >= 5
        assert mine == {k: v for k, v in api_map.items() if k != "session_id"}
