"""The lab's dashboard: trials, conditions, one trial's plots; a JSON API under /api/.

Only files inside the trials folder are ever read or served: every path goes
through `web.cache.inside` (web/deps.py), which resolves it (following
symlinks) and answers 404 for anything outside, for anything that is not an
`.mcap` file, and for nothing at all. All user text (notes, names, file names)
is escaped: the pages are Jinja2 templates with autoescaping on.

Layout: web/api.py and web/pages.py are the routes; web/views.py builds their
data from the cache's rows and the analysis (pure, no HTML); web/trialfiles.py
reads one trial file; web/templates/ are the pages; web/cache.py is the cache.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI

from analysis.metrics import MetricParams
from web import api, pages
from web.cache import TrialCache


def create_app(trials_dir: str | Path, params: MetricParams | None = None) -> FastAPI:
    """The dashboard of the trial files under `trials_dir`."""
    root = Path(trials_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"trials folder {root} does not exist")
    app = FastAPI(
        title="twip dashboard",
        version="1",
        description="Trial summaries, conditions and plots of a folder of trial files.",
    )
    app.state.cache = TrialCache(root, params)
    app.include_router(api.router)
    app.include_router(pages.router)
    return app
