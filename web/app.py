"""The lab's dashboard: trials, conditions, one trial's plots; a JSON API under /api/.

Only files inside the trials folder are ever read or served: every path goes
through `web.cache.inside` (web/deps.py), which resolves it (following
symlinks) and answers 404 for anything outside, for anything that is not a
regular `.mcap` file, and for nothing at all. All user text (notes, names, file
names) is escaped: the pages are Jinja2 templates with autoescaping on. Every
response carries the security headers of web/security.py, and with a token
every request must bring it.

Layout: web/api.py and web/pages.py are the routes; web/views.py builds their
data from the cache's rows and the analysis (pure, no HTML); web/trialfiles.py
reads one trial file; web/templates/ are the pages and web/static/ their one
script; web/cache.py is the cache (web/rows.py its rows, web/folder.py the folder's
listing), web/indexer.py the background analyses; web/security.py the headers
and the token.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from analysis.labels import glossary
from analysis.metrics import MetricParams
from recorder.errors import ConfigError
from web import api, live, pages
from web.cache import TrialCache
from web.indexer import Indexer
from web.security import Guard, token_problem

STATIC = Path(__file__).resolve().parent / "static"


def create_app(
    trials_dir: str | Path,
    params: MetricParams | None = None,
    token: str | None = None,
    workers: int | None = None,
) -> FastAPI:
    """The dashboard of the trial files under `trials_dir`; with `token`, only for its holders.

    While the app runs (its lifespan: under uvicorn, or `with TestClient(app)`),
    a background indexer with `workers` processes (default: one per core)
    analyses the files; without it, a list analyses new files before answering.
    """
    root = Path(trials_dir)
    if not root.is_dir():
        raise ConfigError(f"trials folder {root}: not a folder")
    if token is not None and (why := token_problem(token)):
        raise ConfigError(f"--token: {why}")
    cache = TrialCache(root, params)

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        indexer = Indexer(cache, workers)
        indexer.start()
        try:
            yield
        finally:
            indexer.stop()

    app = FastAPI(
        lifespan=lifespan,
        title="twip dashboard",
        version="1",
        description="Trial summaries, conditions and plots of a folder of trial files.\n\n"
        "The JSON keeps the field names; the pages show them as these labels:\n\n" + glossary(),
        docs_url=None,  # web/pages.py serves /docs with its own CSP
        redoc_url=None,
    )
    app.state.cache = cache
    app.include_router(api.router)
    app.include_router(pages.router)
    app.include_router(live.router)  # /live/{file} and /api/live/{file} (web/live.py)
    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    app.add_middleware(Guard, token=token)
    return app
