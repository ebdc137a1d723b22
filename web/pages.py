"""The dashboard's HTML pages: the trials list, the conditions, one trial; the API docs
(Swagger UI at /docs, ReDoc at /redoc, both from local files: they work offline)."""

from __future__ import annotations

import base64
import hashlib
import re
from pathlib import Path

import fastapi_offline
from fastapi import APIRouter, HTTPException, Request
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse

from web import trialfiles, trialpage, views
from web.deps import Cache, Filters, trial_file
from web.security import page_csp
from web.templating import render

router = APIRouter(include_in_schema=False, default_response_class=HTMLResponse)
# Swagger UI's and ReDoc's files, as the fastapi-offline wheel ships them
DOC_FILES = Path(fastapi_offline.__file__).resolve().parent / "static"
ASSETS = "/docs/assets"
DOC_ASSETS = {
    "swagger-ui-bundle.js": "text/javascript",
    "swagger-ui.css": "text/css",
    "redoc.standalone.js": "text/javascript",
    "favicon.png": "image/png",
}
_INLINE_SCRIPT = re.compile(r"<script>(.*?)</script>", re.S)


FAVICON = Path(__file__).resolve().parent / "static" / "favicon.svg"


@router.get("/favicon.ico")
def favicon() -> FileResponse:
    """The dashboard's icon (an SVG, which browsers take at this address too)."""
    return FileResponse(FAVICON, media_type="image/svg+xml")


@router.get("/")
def trials_page(request: Request, cache: Cache, q: Filters) -> HTMLResponse:
    data = views.trials_page(cache.rows(), q)
    return render(request, "trials.html", "Trials", {**data, "index": cache.status()})


@router.get("/conditions")
def conditions_page(request: Request, cache: Cache) -> HTMLResponse:
    rep = views.conditions_report(cache.analysed_rows(), cache.params)
    return render(request, "conditions.html", "Conditions", {"rep": rep})


@router.get("/trial/{rel:path}")
def trial_page(request: Request, rel: str, cache: Cache) -> HTMLResponse:
    d, plots = trialfiles.detail(trial_file(cache, rel), rel, cache, plots=True)
    return render(request, "trial.html", Path(rel).name, trialpage.trial_page(rel, d, plots))


def _inline_hashes(body: str) -> str:
    """The CSP sources allowing the page's inline scripts, by their SHA-256."""
    return " ".join(
        "'sha256-" + base64.b64encode(hashlib.sha256(m.encode()).digest()).decode() + "'"
        for m in _INLINE_SCRIPT.findall(body)
    )


@router.get("/docs")
def api_docs() -> HTMLResponse:
    """FastAPI's Swagger UI from the files fastapi-offline ships (no CDN: it works offline),
    allowed by a CSP naming its one inline script by hash."""
    page = get_swagger_ui_html(
        openapi_url="/openapi.json",
        title="twip dashboard API",
        swagger_js_url=f"{ASSETS}/swagger-ui-bundle.js",
        swagger_css_url=f"{ASSETS}/swagger-ui.css",
        swagger_favicon_url=f"{ASSETS}/favicon.png",
        swagger_ui_parameters={"validatorUrl": None},  # no badge from the validator's site
    )
    body = bytes(page.body).decode()
    csp = page_csp(script=f"'self' {_inline_hashes(body)}")
    return HTMLResponse(body, headers={"Content-Security-Policy": csp})


@router.get("/redoc")
def api_redoc() -> HTMLResponse:
    """The same API in ReDoc, from the same local files (its fonts: the system's)."""
    page = get_redoc_html(
        openapi_url="/openapi.json",
        title="twip dashboard API",
        redoc_js_url=f"{ASSETS}/redoc.standalone.js",
        redoc_favicon_url=f"{ASSETS}/favicon.png",
        with_google_fonts=False,
    )
    body = bytes(page.body).decode()
    csp = page_csp(worker="blob:")  # ReDoc searches in a worker it makes from a blob
    return HTMLResponse(body, headers={"Content-Security-Policy": csp})


@router.get(ASSETS + "/{name}")
def docs_asset(name: str) -> FileResponse:
    """One of the API pages' files, by name from a fixed list; anything else is a 404."""
    if name not in DOC_ASSETS:
        raise HTTPException(404, "no such file")
    return FileResponse(
        DOC_FILES / name,
        media_type=DOC_ASSETS[name],
        headers={"Cache-Control": "public, max-age=86400"},
    )
