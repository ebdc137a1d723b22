"""What the routes share: the app's trial cache, and a requested path confined to the folder."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from fastapi import Depends, HTTPException, Query, Request

from web.cache import TrialCache, inside
from web.views import SORT_ALIASES, TrialQuery


def get_cache(request: Request) -> TrialCache:
    cache: TrialCache = request.app.state.cache
    return cache


Cache = Annotated[TrialCache, Depends(get_cache)]
Success = Literal["", "yes", "no"]
Status = Literal["", "finished", "unfinished", "starting", "broken"]
Sort = Literal[
    "",
    "file",
    "scenario",
    "payload_g",
    "controller",
    "success",
    "peak",
    "peak_pitch_deg",
    "recovery",
    "recovery_s",
    "status",
]
Order = Literal["", "asc", "desc"]
NUMBER = r"^\s*([-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?)?\s*$"  # or empty: any


def trial_query(
    scenario: str | None = None,
    payload_g: Annotated[
        str | None, Query(pattern=NUMBER, description="grams, a number (e.g. 20)")
    ] = None,
    controller: str | None = None,
    success: Annotated[Success | None, Query(description="yes or no")] = None,
    status: Annotated[Status | None, Query(description="the file's status")] = None,
    sort: Annotated[
        Sort | None, Query(description="a column; the JSON field names are accepted too")
    ] = None,
    order: Annotated[Order | None, Query(description="asc (default) or desc")] = None,
) -> TrialQuery:
    """The filters and sort; a value outside the accepted ones is a 422 that lists them."""
    key = SORT_ALIASES.get(sort, sort) if sort else None
    return TrialQuery(scenario, payload_g, controller, success, status, key, order or None)


# the trials list's filters and sort, as query parameters
Filters = Annotated[TrialQuery, Depends(trial_query)]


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
