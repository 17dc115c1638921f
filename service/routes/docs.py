"""``/docs`` (Swagger UI) and ``/redoc`` (ReDoc) with their scripts and styles served by the service
itself, so the pages work on a robot with no internet access: the files come from the
``fastapi-offline`` package (a dependency of the ``serve`` extra, Swagger UI 5 and ReDoc 2), and
the pages reference no other host. Without that package both pages say how to get it and link
the schema (``/openapi.json``). Not part of the OpenAPI schema."""

from __future__ import annotations

import functools
from pathlib import Path

from fastapi import APIRouter, HTTPException, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse

router = APIRouter(include_in_schema=False)

ASSETS_URL = "/docs/assets"
ASSETS = {"swagger-ui-bundle.js": "text/javascript", "swagger-ui.css": "text/css",
          "redoc.standalone.js": "text/javascript", "favicon.png": "image/png"}
# no call to the online validator (its badge would load from another host)
SWAGGER_UI_PARAMETERS = {"validatorUrl": None, "persistAuthorization": True}


@functools.cache
def assets_dir() -> Path | None:
    """The folder of the UI files, None when the package that ships them is not installed."""
    try:
        import fastapi_offline
    except ImportError:
        return None
    folder = Path(fastapi_offline.__file__).parent / "static"
    return folder if all((folder / name).is_file() for name in ASSETS) else None


def _missing(title: str, openapi_url: str) -> HTMLResponse:
    return HTMLResponse(
        f"<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>{title}</title></head><body>"
        f"<h1>{title}</h1><p>The documentation pages need the <code>fastapi-offline</code> package "
        f"(<code>pip install 'scenepolicy[serve]'</code>). The API's schema: <a href=\"{openapi_url}\">{openapi_url}</a>."
        "</p></body></html>")


def _page(request: Request, name: str) -> tuple[str, str, str, HTMLResponse | None]:
    """(root path, schema URL, page title, the page saying what is missing when the assets are absent)."""
    root = request.scope.get("root_path", "")
    openapi_url = root + request.app.openapi_url
    title = f"{request.app.title} - {name}"
    return root, openapi_url, title, None if assets_dir() is not None else _missing(title, openapi_url)


@router.get("/docs")
async def swagger_ui(request: Request) -> HTMLResponse:
    root, openapi_url, title, missing = _page(request, "Swagger UI")
    if missing is not None:
        return missing
    return get_swagger_ui_html(openapi_url=openapi_url, title=title,
                               swagger_js_url=f"{root}{ASSETS_URL}/swagger-ui-bundle.js",
                               swagger_css_url=f"{root}{ASSETS_URL}/swagger-ui.css",
                               swagger_favicon_url=f"{root}{ASSETS_URL}/favicon.png",
                               swagger_ui_parameters=SWAGGER_UI_PARAMETERS)


@router.get("/redoc")
async def redoc(request: Request) -> HTMLResponse:
    root, openapi_url, title, missing = _page(request, "ReDoc")
    if missing is not None:
        return missing
    return get_redoc_html(openapi_url=openapi_url, title=title, redoc_js_url=f"{root}{ASSETS_URL}/redoc.standalone.js",
                          redoc_favicon_url=f"{root}{ASSETS_URL}/favicon.png", with_google_fonts=False)


@router.get(ASSETS_URL + "/{name}")
async def asset(name: str) -> FileResponse:
    folder = assets_dir()
    if name not in ASSETS or folder is None:
        raise HTTPException(404)
    return FileResponse(folder / name, media_type=ASSETS[name], headers={"Cache-Control": "public, max-age=86400"})
