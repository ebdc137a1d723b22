"""Live trials in the dashboard: `/api/live/{file}` (Server-Sent Events) and `/live/{file}`.

End to end: `twip-record --port sim --scenario speed_bump --camera sim` writes into
the folder a real `twip-web` serves (with a token, as off loopback), a real SSE
client and real headless Chromium watch it. In process: the stream of a file
that stops growing without a footer, and the frame endpoint.
"""

from __future__ import annotations

import os
import shutil
import statistics
import subprocess
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from recorder import contract
from recorder.mcapscan import scan_file
from web import live
from web.app import create_app

from .conftest import ROOT, SAMPLES
from .livehelp import recording, sse, wait_for_new_file, web

TOKEN = "live-test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
SCREENSHOTS = os.environ.get("TWIP_SCREENSHOTS") == "1"
FIELDS = ("log_time", "t_robot_ms", "seq", "pitch_deg", "pwm_left", "pwm_right")


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Path]]:
    d = tmp_path_factory.mktemp("live")
    with web(d, TOKEN) as url:
        yield url, d


def _file_telemetry(p: Path) -> int:
    scan = scan_file(str(p), want=lambda t: t == contract.TELEMETRY.name)
    return sum(len(v) for v in scan.data.values())


@pytest.mark.slow
@pytest.mark.parametrize("codec", contract.CAMERA_CODECS)
def test_sse_streams_the_recording_and_ends_with_finished(
    served: tuple[str, Path], codec: str
) -> None:
    """Either camera codec (H.264 is the default): the frames come as JPEGs all the same."""
    url, d = served
    out = d / f"sse-{codec}"
    with recording(out, "--camera-codec", codec) as rec:
        p = wait_for_new_file(out, rec)
        rel = f"{out.name}/{p.name}"
        events: list[tuple[str, Any, int]] = list(sse(f"{url}/api/live/{rel}", AUTH))
        _, err = rec.communicate(timeout=120)
        assert rec.returncode == 0, err
    topic = contract.CAMERA_VIDEO_TOPIC if codec == "h264" else contract.CAMERA_IMAGE_TOPIC
    channels = scan_file(str(p), want=lambda _t: False).channels.values()
    assert [c.topic for c in channels if c.topic in contract.CAMERA_TOPICS] == [topic]
    names = [e for e, _, _ in events]
    assert names[-1] == "finished"
    fin = events[-1][1]
    assert fin == {"complete": True, "url": f"/trial/{rel}", "reason": ""}
    samples = [(s, t) for e, data, t in events if e == "telemetry" for s in data]
    assert all(k in s for s, _ in samples for k in FIELDS)
    # every sample the file holds, in order, once
    assert len(samples) == _file_telemetry(p)
    seqs = [s["t_robot_ms"] for s, _ in samples]
    assert seqs == sorted(seqs)
    # >= 10 samples a second, counted on arrival
    arrivals = [t for _, t in samples]
    live_s = (arrivals[-1] - arrivals[0]) / 1e9
    assert live_s > 5, "the samples arrived at once, not live"
    assert len(samples) / live_s >= 10
    lags = [(t - s["log_time"]) / 1e9 for s, t in samples]
    assert statistics.median(lags) > 0
    # the link status, with rates
    link = [data for e, data, _ in events if e == "link"]
    assert len(link) >= 10
    assert {"lost_frames", "reconnects", "connected", "telemetry_hz", "camera_fps"} <= set(link[-1])
    assert link[-1]["telemetry_hz"] >= 10 and link[-1]["lost_frames"] == 0
    # camera frames: >= 5 a second while it ran, each fetchable as a JPEG
    frames = [data for e, data, _ in events if e == "frame"]
    span = (frames[-1]["log_time"] - frames[0]["log_time"]) / 1e9
    assert span > 5 and len(frames) / span >= 5
    req = urllib.request.Request(url + frames[-1]["url"], headers=AUTH)
    with urllib.request.urlopen(req, timeout=30) as r:
        assert r.headers["content-type"] == "image/jpeg"
        assert r.read(2) == b"\xff\xd8"
    assert names.count("meta") >= 1
    meta = next(data for e, data, _ in events if e == "meta")
    assert meta["trial"]["scenario"] == "speed_bump"
    kinds = [x["kind"] for e, data, _ in events if e == "event" for x in data]
    assert kinds[0] == "start" and kinds[-1] == "end"


@pytest.mark.slow
def test_the_stream_keeps_the_dashboards_rules(served: tuple[str, Path]) -> None:
    url, d = served
    shutil.copy(SAMPLES / "20260101-000000_speed_bump_20g_lqr_t01.mcap", d / "done.mcap")
    with pytest.raises(urllib.error.HTTPError) as e:  # no token: refused
        urllib.request.urlopen(f"{url}/api/live/done.mcap", timeout=30)
    assert e.value.code == 401
    e.value.close()
    for bad in ("../etc/passwd", "nothere.mcap", "%2e%2e/x.mcap"):
        req = urllib.request.Request(f"{url}/api/live/{bad}", headers=AUTH)
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(req, timeout=30)
        assert e.value.code == 404, bad
        e.value.close()
    # a finished file: everything at once, then finished
    events = [e for e, _, _ in sse(f"{url}/api/live/done.mcap", AUTH)]
    assert events[0] == "meta" and events[-1] == "finished"
    assert "telemetry" in events


def test_a_file_that_stops_growing_without_a_footer_ends_the_stream(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    shutil.copy(SAMPLES / "unfinished_speed_bump_20g_lqr.mcap", tmp_path / "killed.mcap")
    monkeypatch.setattr(live, "IDLE_END_S", 0.5)
    client = TestClient(create_app(tmp_path))
    with client.stream("GET", "/api/live/killed.mcap") as r:
        assert r.headers["content-type"].startswith("text/event-stream")
        body = "".join(r.iter_text())
    assert "event: telemetry" in body
    last = body.strip().split("\n\n")[-1]
    assert last.startswith("event: finished")
    assert '"complete":false' in last and "no footer" in last
    # no camera in that file: the frame endpoint says so
    r = client.get("/api/live/killed.mcap/frame")
    assert r.status_code == 404 and "no camera frame" in r.json()["detail"]


@pytest.mark.slow
@pytest.mark.skipif(
    CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run installs it)"
)
def test_the_live_page_scrolls_shows_frames_and_turns_into_the_trial_page(
    served: tuple[str, Path],
) -> None:
    """Chromium on `/live/{file}` while the trial records: the plot advances, the camera
    frame changes, and at the end the page is the trial page. With TWIP_SCREENSHOTS=1 it
    saves docs/images/live.png (docs/web.md)."""
    from playwright.sync_api import sync_playwright

    from .test_web_browser import ARGS

    url, d = served
    out = d / "page"
    console: list[str] = []
    with recording(out) as rec:  # the default codec: H.264
        p = wait_for_new_file(out, rec)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.on("console", lambda m: console.append(m.text))
            # ?token=: the server sets the cookie that the page's EventSource then carries
            page.goto(f"{url}/live/page/{p.name}?token={TOKEN}")
            page.wait_for_load_state("load")
            pitch = page.locator("#live-pitch")
            img = page.locator("#live-frame")
            _wait(lambda: int(pitch.get_attribute("data-samples") or 0) > 10, "telemetry samples")
            _wait(lambda: int(img.get_attribute("data-n") or -1) >= 0, "a camera frame")
            t1, n1, shot1 = (
                _float(pitch.get_attribute("data-t-right")),
                img.get_attribute("data-n"),
                pitch.screenshot(),
            )
            time.sleep(1.5)
            t2, n2, shot2 = (
                _float(pitch.get_attribute("data-t-right")),
                img.get_attribute("data-n"),
                pitch.screenshot(),
            )
            assert t2 > t1 + 1.0, (t1, t2)  # the plot scrolls in real time
            assert shot1 != shot2  # and what it draws moves
            assert n2 != n1  # the camera frame changed
            assert int(pitch.get_attribute("data-shown") or 0) > 10
            assert page.locator("#link-telemetry_hz").inner_text() not in ("", "–")
            assert page.locator("#link-lost_frames").inner_text() == "0"
            # a page opened late catches up: it shows the present, not the file's beginning
            late = browser.new_page(viewport={"width": 1400, "height": 1000})
            late.goto(f"{url}/live/page/{p.name}?token={TOKEN}")  # (a context of its own)
            late_pitch, late_img = late.locator("#live-pitch"), late.locator("#live-frame")
            _wait(lambda: int(late_pitch.get_attribute("data-samples") or 0) > 10, "late samples")
            _wait(lambda: int(late_img.get_attribute("data-n") or -1) >= 0, "a late frame")
            t_late = _float(late_pitch.get_attribute("data-t-right"))
            t_first = _float(pitch.get_attribute("data-t-right"))
            assert abs(t_late - t_first) < 2.0, (t_late, t_first)
            late.close()
            if SCREENSHOTS:  # mid-trial: after the bump (at ~4 s), before the end (12 s)
                _wait(lambda: _float(pitch.get_attribute("data-t-right")) >= 7.0, "7 s of trial")
                page.screenshot(path=str(ROOT / "docs" / "images" / "live.png"), full_page=True)
            page.wait_for_url("**/trial/page/**", timeout=120_000)
            page.wait_for_selector("#plot-pitch svg", timeout=60_000)
            browser.close()
        rec.communicate(timeout=60)
        assert rec.returncode == 0
    csp = [m for m in console if "Content Security Policy" in m]
    assert not csp, csp


def _float(v: str | None) -> float:
    return float(v) if v else 0.0


def _wait(ok: Any, what: str, timeout_s: float = 60) -> None:
    deadline = time.monotonic() + timeout_s
    while not ok():
        assert time.monotonic() < deadline, f"the live page never showed {what}"
        time.sleep(0.1)


def test_bad_foxglove_port_is_refused_before_any_work(tmp_path: Path) -> None:
    import sys

    from .livehelp import ENV

    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "recorder.cli",
            "--port",
            "sim",
            "--out",
            str(tmp_path),
            "--foxglove",
            "70000",
        ],
        env=ENV,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert r.stderr.strip() == "twip-record: --foxglove PORT must be 1-65535, not 70000"
    assert not list(tmp_path.glob("*.mcap"))


def test_a_file_that_shrinks_while_followed_ends_the_stream_with_the_reason(
    tmp_path: Path,
) -> None:
    data = (SAMPLES / "unfinished_speed_bump_20g_lqr.mcap").read_bytes()
    p = tmp_path / "shrinks.mcap"
    p.write_bytes(data)
    client = TestClient(create_app(tmp_path))
    seen: list[str] = []
    with client.stream("GET", "/api/live/shrinks.mcap") as r:
        for line in r.iter_lines():
            seen.append(line)
            if line == "event: telemetry":
                p.write_bytes(data[:1000])  # truncated in place while followed
    named = [x for x in seen if x.startswith("event: ")]
    last = [x for x in seen if x.startswith("data: ")][-1]
    assert named[-1] == "event: finished"
    assert '"complete":false' in last and "shrank" in last, last


def test_a_stream_opened_late_starts_with_the_recent_telemetry_and_every_event(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from web import livefeed

    monkeypatch.setattr(livefeed, "WINDOW_S", 2.0)
    src = SAMPLES / "20260101-000000_speed_bump_20g_lqr_t01.mcap"
    feed = livefeed.LiveFeed(src, src.name, livefeed.FrameRing())
    try:
        events = dict(feed.step())  # one step: the file is read to its end
    finally:
        feed.close()
    tel = events["telemetry"]
    span = (tel[-1]["log_time"] - tel[0]["log_time"]) / 1e9
    assert 1.5 < span <= 2.0
    assert len(tel) < _file_telemetry(src) / 3
    kinds = [e["kind"] for e in events["event"]]
    assert kinds[0] == "start" and kinds[-1] == "end"
    assert events["finished"]["complete"] is True
    assert events["meta"]["trial"]["scenario"] == "speed_bump"
    assert {"telemetry_hz", "lost_frames"} <= set(events["link"])


def test_live_streams_are_capped(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    shutil.copy(SAMPLES / "unfinished_speed_bump_20g_lqr.mcap", tmp_path / "a.mcap")
    monkeypatch.setattr(live, "MAX_STREAMS", 1)
    monkeypatch.setattr(live, "IDLE_END_S", 4.0)
    client = TestClient(create_app(tmp_path))
    with client.stream("GET", "/api/live/a.mcap") as r:
        assert r.status_code == 200
        lines = r.iter_lines()  # (kept: a dropped iterator closes the stream)
        next(lines)
        second = client.get("/api/live/a.mcap")
        assert second.status_code == 503 and "live streams" in second.json()["detail"]
        assert "event: finished" in list(lines)
    with client.stream("GET", "/api/live/a.mcap") as r:  # the first one's end freed its place
        assert r.status_code == 200


def test_the_live_decoder_gives_the_newest_picture_from_the_keyframe_on() -> None:
    """web/frames.py LiveVideo on real H.264 (the recorder's encoder): nothing before the
    first keyframe, each picture the newest fed, a late start decoded from its keyframe."""
    import cv2
    import numpy as np

    from recorder.video import H264Encoder, encode_video_message
    from web.frames import LiveVideo

    enc = H264Encoder(fps=10.0)
    colours = [(40 + 20 * (i % 10), 200 - 15 * (i % 10), 90) for i in range(25)]  # BGR
    msgs = []
    for i, c in enumerate(colours):  # 2.5 s at 10 fps: keyframes at frames 0, 10, 20
        img = np.full((48, 64, 3), c, np.uint8)
        for s in enc.encode(img, 1_000_000_000 + i * 100_000_000):
            msgs.append((s.keyframe, encode_video_message(s.data, s.capture_ns)))
    msgs += [(s.keyframe, encode_video_message(s.data, s.capture_ns)) for s in enc.flush()]
    assert len(msgs) == 25 and [k for k, _ in msgs].count(True) == 3

    def colour(jpeg: bytes | None) -> list[int]:
        assert jpeg is not None and jpeg[:2] == b"\xff\xd8"
        img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        return [int(v) for v in img.reshape(-1, 3).mean(axis=0)]

    def near(got: list[int], want: tuple[int, int, int]) -> bool:
        return all(abs(a - b) <= 8 for a, b in zip(got, want, strict=True))

    live = LiveVideo()
    assert live.picture() is None  # nothing fed
    for i, (_, m) in enumerate(msgs):
        assert live.feed(m)
        if i % 3 == 0:
            assert near(colour(live.picture()), colours[i]), i
    # a stream joining mid-file: no picture until a keyframe, then from it on
    late = LiveVideo()
    assert not late.feed(msgs[5][1]) and late.picture() is None
    for _, m in msgs[6:23]:
        late.feed(m)
    assert near(colour(late.picture()), colours[22])
