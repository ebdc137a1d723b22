"""What the routes share: the app's trial cache, and a requested path confined to the folder."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from fastapi import Depends, HTTPException, Request

from web.cache import TrialCache, inside
from web.views import TrialQuery


def get_cache(request: Request) -> TrialCache:
    cache: TrialCache = request.app.state.cache
    return cache


Cache = Annotated[TrialCache, Depends(get_cache)]
# the trials list's filters and sort, as query parameters
Filters = Annotated[TrialQuery, Depends()]


def trial_file(cache: TrialCache, rel: str) -> Path:
    """The trial file `rel` inside the folder; 404 for anything else (`web.cache.inside`).

    Called in the route's body, not as a dependency, so that a request with bad
    query parameters is answered 422 whatever its path, as FastAPI does.
    """
    p = inside(cache.root, rel)
    if p is None:
        shown = rel if len(rel) <= 200 else rel[:200] + "…"
        raise HTTPException(404, f"{shown}: no such trial file in the trials folder")
    return p
