"""``GET /docs``: the API's Swagger UI, served from the package (``swagger-ui-bundle``), never from a CDN: it works
on a lab network with no way out. Without that package ``/docs`` says how to get it."""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response

STATIC = "/docs/static"


def _assets() -> str | None:
    try:
        from swagger_ui_bundle import swagger_ui_path
    except ImportError:
        return None
    return str(swagger_ui_path)


def mount(app: FastAPI) -> None:
    """Add ``/docs`` (and its static files under :data:`STATIC`) to ``app``."""
    assets = _assets()
    files = {p.name: p for p in Path(assets).iterdir() if p.is_file()} if assets is not None else {}

    @app.get(f"{STATIC}/{{name}}", include_in_schema=False)
    def static(name: str) -> Response:        # a route, not a mount: right behind a proxy that strips a prefix
        if name not in files:
            return JSONResponse({"detail": f"no file {name[:60]!r} of the API's page"}, status_code=404)
        return FileResponse(files[name], headers={"Cache-Control": "public, max-age=86400"})

    @app.get("/docs", include_in_schema=False)
    def swagger(request: Request) -> Response:
        if assets is None:
            return JSONResponse({"detail": "the API's page needs swagger-ui-bundle: pip install "
                                           "'fmcw-calib[service]' (the schema is at /openapi.json)"}, status_code=404)
        root = request.scope.get("root_path", "")
        page: HTMLResponse = get_swagger_ui_html(openapi_url=f"{root}/openapi.json", title="fmcw-calib API",
                                                 swagger_js_url=f"{root}{STATIC}/swagger-ui-bundle.js",
                                                 swagger_css_url=f"{root}{STATIC}/swagger-ui.css",
                                                 swagger_favicon_url=f"{root}{STATIC}/favicon-32x32.png")
        page.headers["Cache-Control"] = "no-store"
        return page


__all__ = ["STATIC", "mount"]
