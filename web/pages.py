"""The dashboard's HTML pages: the trials list, the conditions, one trial; the API docs."""

from __future__ import annotations

import base64
import hashlib
import re
from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse

from web import trialfiles, views
from web.deps import Cache, Filters, trial_file
from web.security import page_csp
from web.templating import render

router = APIRouter(include_in_schema=False, default_response_class=HTMLResponse)
SWAGGER_CDN = "https://cdn.jsdelivr.net"
_INLINE_SCRIPT = re.compile(r"<script>(.*?)</script>", re.S)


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
    return render(request, "trial.html", Path(rel).name, views.trial_page(rel, d, plots))


@router.get("/docs")
def api_docs() -> HTMLResponse:
    """FastAPI's Swagger UI, allowed by a CSP naming its one inline script by hash."""
    page = get_swagger_ui_html(openapi_url="/openapi.json", title="twip dashboard API")
    body = bytes(page.body).decode()
    hashes = " ".join(
        "'sha256-" + base64.b64encode(hashlib.sha256(m.encode()).digest()).decode() + "'"
        for m in _INLINE_SCRIPT.findall(body)
    )
    csp = page_csp(
        script=f"{SWAGGER_CDN} {hashes}", style=f"{SWAGGER_CDN} 'unsafe-inline'", img="https: data:"
    )
    return HTMLResponse(body, headers={"Content-Security-Policy": csp})
