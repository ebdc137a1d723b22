"""The JSON API under /api/, and the downloads of trial files."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query
from fastapi.responses import Response, StreamingResponse

from web import rowjson, trialfiles, views
from web.cache import one_line
from web.deps import Cache, Filters, trial_file

router = APIRouter()


@router.get(
    "/api/trials",
    summary="Every trial file with its metadata and headline metrics",
    response_class=Response,
    responses={200: {"content": {"application/json": {}}}},
)
def api_trials(cache: Cache, q: Filters) -> Response:
    cache.rows()  # new and changed files, then the answer for this state of the folder
    body = cache.listing.memo(
        ("api_trials", q), lambda rows: rowjson.trials_json_bytes(views.select_rows(rows, q))
    )
    return Response(body, media_type="application/json")


@router.get("/api/status", summary="How many trials are listed, and how many are analysed")
def api_status(cache: Cache) -> dict[str, int]:
    return cache.status()


@router.get("/api/conditions", summary="Per-condition statistics and LQR-vs-PID comparisons")
def api_conditions(cache: Cache) -> dict[str, Any]:
    return views.conditions_report(cache.analysed_rows(), cache.params)


@router.get(
    "/api/trials/{rel:path}/frame",
    summary="The camera frame nearest a robot time",
    responses={200: {"content": {"image/jpeg": {}}}},
)
def api_frame(
    rel: str, t: Annotated[float, Query(description="robot time, s")], cache: Cache
) -> Response:
    jpeg = trialfiles.nearest_frame(trial_file(cache, rel), t)
    if jpeg is None:
        raise HTTPException(404, f"{rel}: no camera frame near t={t}")
    return Response(jpeg, media_type="image/jpeg")


@router.get("/api/trials/{rel:path}/telemetry.csv", summary="The trial's telemetry as CSV")
def api_csv(rel: str, cache: Cache) -> Response:
    p = trial_file(cache, rel)
    try:
        text, name = trialfiles.telemetry_csv(p, rel)
    except Exception as e:  # a file that cannot be read: 422 with its reason
        trialfiles.log_unexpected(e, p)
        raise HTTPException(422, f"{rel}: {one_line(e)}") from e
    return Response(
        text,
        media_type="text/csv",
        headers={"Content-Disposition": trialfiles.attachment(name)},
    )


@router.get("/api/trials/{rel:path}", summary="One trial: metrics, events, link health")
def api_trial(rel: str, cache: Cache) -> dict[str, Any]:
    return trialfiles.detail(trial_file(cache, rel), rel, cache)[0]


@router.get(
    "/files/{rel:path}",
    summary="Download a trial file",
    responses={200: {"content": {"application/octet-stream": {}}}},
    response_class=StreamingResponse,
)
def download(rel: str, cache: Cache) -> StreamingResponse:
    p = trial_file(cache, rel)
    try:  # opened here: a file deleted since it was listed is a 404, not a failed send
        fd, size = trialfiles.open_trial(p)
    except OSError as e:
        raise HTTPException(404, f"{rel}: no such trial file") from e
    return StreamingResponse(
        trialfiles.stream_fd(fd),
        media_type="application/octet-stream",
        headers={
            "Content-Disposition": trialfiles.attachment(p.name),
            "Content-Length": str(size),
        },
    )
