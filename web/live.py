"""A trial being recorded, live: the page `/live/{file}` and its stream `/api/live/{file}`.

The server follows the growing trial file itself (recorder/tail.py), so it
works for any recorder writing into the folder and never talks to it; the
page gets Server-Sent Events (web/livefeed.py lists them) and fetches camera
frames from `/api/live/{file}/frame`. Paths are confined to the folder as on
every route (web/deps.py) and the token rules of web/security.py apply: an
EventSource cannot set headers, so the browser's stream carries the cookie
the server set when the page was opened with `?token=`; other clients send
`Authorization: Bearer`.

A stream ends with `finished`: `complete` true when the file got its footer
(the recording is over and the file whole), false when the file stopped
growing for `IDLE_END_S` without one (a recorder killed: the trial page shows
what it holds). The page then turns into the trial page.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Annotated, Any
from urllib.parse import quote

from fastapi import APIRouter, HTTPException, Query, Request
from fastapi.responses import HTMLResponse, Response, StreamingResponse

from recorder.errors import TwipError
from web.cache import one_line
from web.deps import Cache, trial_file
from web.frames import frame_near
from web.livefeed import FrameRing, LiveFeed
from web.templating import render

router = APIRouter()
POLL_S = 0.1  # how often a stream looks at its file
KEEPALIVE_S = 5.0  # a comment this often: a closed connection is noticed, proxies keep it
IDLE_END_S = 30.0
MAX_STREAMS = 64  # open live streams per server (each holds a file open and polls it)
NEWEST_NS = 1 << 62  # a publish time after any frame: the frame nearest it is the last


def _rings(request: Request) -> dict[Path, FrameRing]:
    rings: dict[Path, FrameRing] | None = getattr(request.app.state, "live_frames", None)
    if rings is None:
        rings = request.app.state.live_frames = {}
    return rings


def sse(event: str, data: Any) -> str:
    """One Server-Sent Event: its name and its data as one line of JSON."""
    return f"event: {event}\ndata: {json.dumps(data, separators=(',', ':'))}\n\n"


async def _stream(feed: LiveFeed, done: Any) -> AsyncIterator[str]:
    try:
        yield "retry: 2000\n\n"
        last_size, grew, quiet = -1, time.monotonic(), time.monotonic()
        while True:
            try:
                events = await asyncio.to_thread(feed.step)
            except (OSError, TwipError) as e:  # the file shrank, was replaced by junk, ...
                reason = f"the file cannot be followed any more: {one_line(e)}"
                yield sse("finished", {"complete": False, "url": feed.url, "reason": reason})
                return
            if events:
                yield "".join(sse(name, data) for name, data in events)
                quiet = time.monotonic()
            if feed.finished:
                return
            now = time.monotonic()
            size = await asyncio.to_thread(feed.size)
            if size != last_size:
                last_size, grew = size, now
            elif now - grew >= IDLE_END_S:
                reason = (
                    f"the file has not grown for {IDLE_END_S:g} s and has no footer: "
                    "the recorder stopped without finishing it"
                )
                yield sse("finished", {"complete": False, "url": feed.url, "reason": reason})
                return
            if now - quiet >= KEEPALIVE_S:
                yield ": keepalive\n\n"
                quiet = now
            await asyncio.sleep(POLL_S)
    finally:
        done()


@router.get(
    "/api/live/{rel:path}/frame",
    summary="The newest camera frame of a trial being recorded (or frame n of the stream)",
    responses={200: {"content": {"image/jpeg": {}}}},
)
def api_live_frame(
    request: Request,
    rel: str,
    cache: Cache,
    n: Annotated[int | None, Query(description="the frame's number in a `frame` event")] = None,
) -> Response:
    p = trial_file(cache, rel)
    ring = _rings(request).get(p)
    jpeg = ring.get(n) if ring is not None else None
    if jpeg is None:
        jpeg = _newest_frame(p)
    if not jpeg:
        raise HTTPException(404, f"{rel}: no camera frame yet")
    return Response(jpeg, media_type="image/jpeg", headers={"Cache-Control": "no-store"})


def _newest_frame(p: Path) -> bytes | None:
    """The file's last camera frame, read from the file (no stream is following it)."""
    try:
        return frame_near(p, NEWEST_NS)  # JPEG as stored, or H.264 decoded from its keyframe
    except Exception:  # an unreadable file or frame: no frame
        return None


@router.get(
    "/api/live/{rel:path}",
    summary="A trial being recorded, as Server-Sent Events (text/event-stream)",
    response_class=StreamingResponse,
    responses={200: {"content": {"text/event-stream": {}}}},
)
def api_live(request: Request, rel: str, cache: Cache) -> StreamingResponse:
    """Events `meta`, `telemetry` (lists of samples with `log_time`, host epoch ns),
    `link`, `frame`, `pose`, `target`, `event`, `warning`, and last `finished`."""
    p = trial_file(cache, rel)
    rings = _rings(request)
    if sum(r.users for r in rings.values()) >= MAX_STREAMS:
        raise HTTPException(503, f"{MAX_STREAMS} live streams are open already; try again later")
    ring = rings.setdefault(p, FrameRing())
    try:
        feed = LiveFeed(p, rel, ring)
    except (OSError, TwipError) as e:
        if not ring.users:
            del rings[p]
        raise HTTPException(404, f"{rel}: cannot be followed: {one_line(e)}") from e
    ring.users += 1

    def done() -> None:
        feed.close()
        ring.users -= 1
        if ring.users <= 0 and rings.get(p) is ring:
            del rings[p]

    return StreamingResponse(
        _stream(feed, done),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"},
    )


@router.get("/live/{rel:path}", include_in_schema=False, response_class=HTMLResponse)
def live_page(request: Request, rel: str, cache: Cache) -> HTMLResponse:
    trial_file(cache, rel)
    q = quote(rel)
    urls = {"stream": f"/api/live/{q}", "trial": f"/trial/{q}", "frame": f"/api/live/{q}/frame"}
    row = next((r for r in cache.scan() if r.rel == rel), None)
    stale = None  # a file that is not being recorded now: the page says so, not "receiving"
    if row is not None and not row.live:
        stale = (
            "This file is finished: not being recorded."
            if row.finished
            else "Not recording: this file is unfinished but not growing (its recorder stopped "
            "or was killed, or it was copied here). What follows is its last data, not live."
        )
    ctx = {"name": rel, "urls": urls, "stale": stale}
    return render(request, "live.html", f"{Path(rel).name} (live)", ctx)
