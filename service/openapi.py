"""The OpenAPI schema as FastAPI generates it, with three things added:

- the models' examples as written: FastAPI drops every null from the schema it builds
  (``exclude_none``), examples included, so an example answer with ``"angle_deg": null`` would lose
  a field its schema requires (tests/test_service_contract.py validates every example);
- the API keys as this server takes them: the two schemes are always declared; while the server
  has no keys, every route's requirement also lists ``{}`` (no key) and the text says keys are
  optional, so a client generated from a development server still sends the key a production
  one asks for;
- the bundle's version as ``info.x-bundle-version`` beside ``info.version``, the API's own
  (``scenepolicy.versions.API_VERSION``)."""

from __future__ import annotations

from fastapi import FastAPI
from pydantic import BaseModel

from scenepolicy.service import schemas


def _model_examples() -> dict[str, list]:
    out = {}
    for name in dir(schemas):
        model = getattr(schemas, name)
        if isinstance(model, type) and issubclass(model, BaseModel) and model.__module__ == schemas.__name__:
            extra = model.model_config.get("json_schema_extra")
            if isinstance(extra, dict) and "examples" in extra:
                out[model.__name__] = extra["examples"]
    return out


KEYS_OPTIONAL = ("API keys are optional on this server, which was started without keys: a request with "
                 "or without one is answered alike. A server started with keys (`--api-key`, `--keys-file`) "
                 "needs one on every route but /healthz and /readyz (/metrics also takes `--metrics-key`; the "
                 "documentation and this schema are open with `--public-docs`).")
KEYS_REQUIRED = ("Every route but /healthz and /readyz needs an API key (/metrics also takes the server's "
                 "`--metrics-key`), as `X-API-Key: <key>` "
                 "or `Authorization: Bearer <key>`.")


KEYED_OPS = ("/metrics",)  # ops routes that need a key once the server has keys (SideRouteKeyMiddleware)


def _declare_keys(spec: dict, keys_required: bool) -> None:
    spec["info"]["description"] = f"{spec['info'].get('description', '')}\n\n{KEYS_REQUIRED if keys_required else KEYS_OPTIONAL}"
    if keys_required:
        unauthorized = next((op["responses"]["401"] for ops in spec["paths"].values() for op in ops.values()
                             if "401" in op.get("responses", {})), None)
        for path in KEYED_OPS:
            for op in spec["paths"].get(path, {}).values():
                op["security"] = [{"ApiKey": []}, {"Bearer": []}]
                if unauthorized is not None:
                    op.setdefault("responses", {})["401"] = unauthorized
        return
    for scheme in spec.get("components", {}).get("securitySchemes", {}).values():
        scheme["description"] = f"{scheme.get('description', '')} (optional: this server has no keys)".lstrip()
    for operations in spec["paths"].values():
        for op in operations.values():
            if op.get("security"):
                op["security"].append({})


def install(app: FastAPI) -> None:
    generate = app.openapi
    core = app.state.core

    def openapi() -> dict:
        if app.openapi_schema is None:
            spec = generate()
            for name, examples in _model_examples().items():
                if name in spec.get("components", {}).get("schemas", {}):
                    spec["components"]["schemas"][name]["examples"] = examples
            _declare_keys(spec, core.auth.enabled)
            spec["info"]["x-bundle-version"] = core.runtime.describe()["version"]
            app.openapi_schema = spec
        return app.openapi_schema

    app.openapi = openapi
