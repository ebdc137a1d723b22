"""The dashboard's HTML pages: the trials list, the conditions, one trial."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse

from web import trialfiles, views
from web.deps import Cache, Filters, trial_file
from web.templating import render

router = APIRouter(include_in_schema=False, default_response_class=HTMLResponse)


@router.get("/")
def trials_page(request: Request, cache: Cache, q: Filters) -> HTMLResponse:
    return render(request, "trials.html", "Trials", views.trials_page(cache.rows(), q))


@router.get("/conditions")
def conditions_page(request: Request, cache: Cache) -> HTMLResponse:
    rep = views.conditions_report(cache.rows(), cache.params)
    return render(request, "conditions.html", "Conditions", {"rep": rep})


@router.get("/trial/{rel:path}")
def trial_page(request: Request, rel: str, cache: Cache) -> HTMLResponse:
    d, plots = trialfiles.detail(trial_file(cache, rel), rel, cache, plots=True)
    return render(request, "trial.html", Path(rel).name, views.trial_page(rel, d, plots))
