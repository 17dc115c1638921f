"""The OpenAPI schema as FastAPI generates it, with the models' examples as written: FastAPI drops
every null from the schema it builds (``exclude_none``), examples included, so an example answer
with ``"angle_deg": null`` would lose a field its schema requires. tests/test_service_contract.py
validates every documented example against its schema."""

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


def install(app: FastAPI) -> None:
    generate = app.openapi

    def openapi() -> dict:
        if app.openapi_schema is None:
            spec = generate()
            for name, examples in _model_examples().items():
                if name in spec.get("components", {}).get("schemas", {}):
                    spec["components"]["schemas"][name]["examples"] = examples
            app.openapi_schema = spec
        return app.openapi_schema

    app.openapi = openapi
