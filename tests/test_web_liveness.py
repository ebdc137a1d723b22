"""What the list calls live, starting and damaged: a recording that grows is live (starting
before its first chunk, not broken), a recording left behind or garbage is not, and a file
whose reading lost data says so in its row."""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

from fastapi.testclient import TestClient

from analysis.loader import load_trial
from recorder import contract
from recorder.quickinfo import progress
from recorder.writer import TrialWriter
from web.app import create_app
from web.cache import TrialCache
from web.views import table_row

from .conftest import SAMPLES
from .hostile import chunks

UNFINISHED = SAMPLES / "unfinished_speed_bump_20g_lqr.mcap"


def _starting(path: Path) -> TrialWriter:
    """A recording just begun: header and metadata written, no chunk closed yet."""
    w = TrialWriter(path)
    w.metadata("trial", {"scenario": "flat", "controller": "lqr", "payload_g": "0"})
    now = time.time_ns()
    w.write(contract.TELEMETRY.name, {"t_robot_ms": 0, "seq": 0, "pitch_deg": 0.0}, now, now)
    return w


def _row(cache: TrialCache, name: str) -> dict[str, object]:
    return next(table_row(r) for r in cache.rows() if r.rel == name)


def test_a_recording_before_its_first_chunk_is_starting_not_broken(tmp_path: Path) -> None:
    w = _starting(tmp_path / "rec.mcap")
    try:
        assert (tmp_path / "rec.mcap").stat().st_size > 0
        cache = TrialCache(tmp_path)
        row = _row(cache, "rec.mcap")
        assert row["live"] is True and row["status"] == "starting", row
        page = TestClient(create_app(tmp_path)).get("/").text
        assert "no whole chunk of data yet" in page and "<td class=l>broken<" not in page
    finally:
        w.abandon()


def test_a_left_behind_recording_garbage_and_empty_files_are_not_live(tmp_path: Path) -> None:
    shutil.copy(UNFINISHED, tmp_path / "killed.mcap")  # a fresh mtime, messages months old
    (tmp_path / "garbage.mcap").write_bytes(b"not an mcap file at all" * 10)
    (tmp_path / "empty.mcap").write_bytes(b"")
    now = time.time()
    for n in ("killed.mcap", "garbage.mcap", "empty.mcap"):
        os.utime(tmp_path / n, (now, now))
    p = progress(tmp_path / "killed.mcap")
    assert p.magic and p.newest_ns is not None and now - p.newest_ns / 1e9 > 60
    assert not progress(tmp_path / "garbage.mcap").magic
    cache = TrialCache(tmp_path)
    rows = {r.rel: r for r in cache.rows()}
    assert {r: rows[r].live for r in rows} == dict.fromkeys(rows, False)
    assert rows["killed.mcap"].status == "unfinished"
    assert rows["garbage.mcap"].status == "broken" and rows["empty.mcap"].status == "broken"
    client = TestClient(create_app(tmp_path))
    rows_json = {t["file"]: t for t in client.get("/api/trials").json()["trials"]}
    assert not any(t["live"] for t in rows_json.values())


def test_a_left_behind_recording_that_grows_again_is_live(tmp_path: Path) -> None:
    data = UNFINISHED.read_bytes()
    cut = chunks(data)[2][0]  # up to the third chunk
    f = tmp_path / "grows.mcap"
    f.write_bytes(data[:cut])
    cache = TrialCache(tmp_path)
    assert not _row(cache, "grows.mcap")["live"]  # old messages, not seen growing
    with f.open("ab") as out:
        out.write(data[cut : chunks(data)[3][0]])
    assert _row(cache, "grows.mcap")["live"]  # it grew while listed


def test_a_file_with_damaged_data_says_so_in_its_row(tmp_path: Path) -> None:
    src = SAMPLES / "20260101-000000_speed_bump_20g_lqr_t01.mcap"
    data = bytearray(src.read_bytes())
    off, n = chunks(bytes(data))[1]
    data[off + n // 2] ^= 0xFF
    (tmp_path / "damaged.mcap").write_bytes(bytes(data))
    shutil.copy(SAMPLES / "20260101-000000_seesaw_20g_lqr_t01.mcap", tmp_path / "intact.mcap")
    warned = load_trial(tmp_path / "damaged.mcap").warnings
    assert any("damaged" in w or "CRC" in w for w in warned), warned
    cache = TrialCache(tmp_path)
    assert _row(cache, "damaged.mcap")["damaged"] == "damaged data"
    assert _row(cache, "intact.mcap")["damaged"] is None
    page = TestClient(create_app(tmp_path)).get("/").text
    assert page.count("damaged data</span>") == 1


def test_the_live_page_of_a_file_not_growing_says_so(tmp_path: Path) -> None:
    shutil.copy(UNFINISHED, tmp_path / "killed.mcap")  # fresh mtime, not growing
    w = _starting(tmp_path / "rec.mcap")
    try:
        client = TestClient(create_app(tmp_path))
        left = client.get("/live/killed.mcap").text
        assert "not growing" in left and "data-stale=" in left and "id=live-badge" not in left
        now = client.get("/live/rec.mcap").text
        assert "not growing" not in now and "id=live-badge" in now
    finally:
        w.abandon()
