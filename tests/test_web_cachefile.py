"""The cache file is derived data: damaged or deleted, before or while twip-web runs, the
dashboard goes on (the file moved aside and made again), and SIGTERM stops it cleanly."""

from __future__ import annotations

import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

from web.store import Store

from .conftest import ROOT, SAMPLES
from .test_web_index import copies
from .webserver import free_port

CACHE = ".twip-cache.sqlite"


def _get(url: str, timeout: float = 60) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=timeout) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def _json(url: str) -> Any:
    code, body = _get(url)
    assert code == 200, (url, code, body[:300])
    return json.loads(body)


def _start(d: Path, log: Path) -> tuple[subprocess.Popen[bytes], str]:
    port = free_port()
    env = {k: v for k, v in os.environ.items() if k != "TWIP_WEB_TOKEN"}
    env["PYTHONPATH"] = str(ROOT)
    cmd = [sys.executable, "-m", "web.cli", str(d), "--port", str(port), "--workers", "1"]
    with log.open("wb") as err:
        proc = subprocess.Popen(cmd, env=env, stderr=err)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    while True:
        assert proc.poll() is None, log.read_text()
        try:
            urllib.request.urlopen(url + "/openapi.json", timeout=30).read()
            return proc, url
        except OSError:
            assert time.monotonic() < deadline, "twip-web did not start"
            time.sleep(0.1)


def _children(pid: int) -> list[int]:
    """Every process descending from `pid` (its workers, the resource tracker)."""
    parents: dict[int, int] = {}
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                stat = (p / "stat").read_text()
            except OSError:
                continue
            parents[int(p.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    out, todo = [], [pid]
    while todo:
        n = todo.pop()
        kids = [c for c, pp in parents.items() if pp == n]
        out += kids
        todo += kids
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _wait(what: Any, timeout_s: float = 120.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = what()
        if got:
            return got
        time.sleep(0.2)
    raise AssertionError(f"not within {timeout_s} s")


def _analysed(url: str) -> bool:
    s = _json(url + "/api/status")
    return bool(s["trials"] and s["analysed"] == s["trials"])


def _stop_cleanly(proc: subprocess.Popen[bytes]) -> None:
    kids = _children(proc.pid)
    assert kids, "no worker processes seen"
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) in (0, -signal.SIGTERM)  # uvicorn re-raises it once done
    left = _wait(lambda: not any(_alive(k) for k in kids) or None, 20)
    assert left, [k for k in kids if _alive(k)]


def test_a_cache_deleted_and_damaged_while_it_runs(tmp_path: Path) -> None:
    d = tmp_path / "trials"
    d.mkdir()
    samples = sorted(SAMPLES.glob("*.mcap"))[:4]
    for p in samples:
        shutil.copy(p, d / p.name)
    proc, url = _start(d, tmp_path / "log")
    try:
        _wait(lambda: _analysed(url))
        (d / CACHE).unlink()  # deleted: made again, with what the server knows
        touched = d / samples[0].name
        os.utime(touched)  # analysed again: a write to the store
        time.sleep(1.5)
        _wait(lambda: _analysed(url))
        code, _ = _get(url + "/trial/" + samples[0].name)
        assert code == 200
        assert _wait(lambda: (d / CACHE).exists())
        with sqlite3.connect(str(d / CACHE)) as db:
            n = _wait(lambda: db.execute("SELECT count(*) FROM analyses").fetchone()[0] >= 4)
        assert n

        (d / CACHE).write_bytes(b"this is not a database at all" * 200)  # damaged
        os.utime(d / samples[1].name)  # analysed again: written to the damaged file
        time.sleep(1.5)  # the listing is reused for up to 1 s
        _wait(lambda: _analysed(url))
        code, _ = _get(url + "/trial/" + samples[1].name)
        assert code == 200
        cond = _json(url + "/api/conditions")
        assert sum(c["n"] for c in cond["conditions"]) == len(samples)
        assert _get(url + "/conditions")[0] == 200
        assert _wait(lambda: (d / (CACHE + ".damaged")).exists(), 30)
        with sqlite3.connect(str(d / CACHE)) as db:  # a database again
            assert db.execute("SELECT count(*) FROM analyses").fetchone()[0] >= 1
        _stop_cleanly(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    log = (tmp_path / "log").read_text()
    assert "the indexer failed" not in log, log
    assert "Traceback" not in log, log
    assert "was deleted" in log and "damaged" in log


def test_a_damaged_cache_at_start_is_moved_aside_with_a_notice(tmp_path: Path) -> None:
    d = tmp_path / "trials"
    d.mkdir()
    p = sorted(SAMPLES.glob("*.mcap"))[0]
    shutil.copy(p, d / p.name)
    (d / CACHE).write_bytes(b"garbage" * 1000)
    proc, url = _start(d, tmp_path / "log")
    try:
        _wait(lambda: _analysed(url))
        rows = _json(url + "/api/trials")["trials"]
        assert rows[0]["status"] == "finished" and rows[0]["trial"] is not None
        _stop_cleanly(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    log = (tmp_path / "log").read_text()
    assert "Traceback" not in log, log
    notices = [ln for ln in log.splitlines() if "is damaged" in ln]
    assert len(notices) == 1 and "moved aside" in notices[0], log
    assert (d / (CACHE + ".damaged")).read_bytes() == b"garbage" * 1000


def test_the_store_survives_deletion_damage_and_a_read_only_folder(tmp_path: Path) -> None:
    said: list[str] = []
    rec = ("a.mcap", 1, 2, "k", "{}", None, 1, None)
    s = Store(tmp_path / CACHE, refill=lambda: [rec], notice=said.append)
    s.put([("b.mcap", 1, 2, "k", "{}", None, 1, None)])
    assert len(s.records("k")) == 1
    (tmp_path / CACHE).unlink()
    s.put([("c.mcap", 1, 2, "k", "{}", None, 1, None)])  # made again: refilled, then written
    assert sorted(r[0] for r in s.records("k")) == ["a.mcap", "c.mcap"]
    assert (tmp_path / CACHE).exists() and "deleted" in said[-1]
    (tmp_path / CACHE).write_bytes(b"x" * 5000)
    assert [r[0] for r in s.records("k")] == ["a.mcap"]  # moved aside, refilled
    assert "damaged" in said[-1]
    ro = tmp_path / "ro"
    ro.mkdir()
    (ro / CACHE).write_bytes(b"x" * 5000)
    ro.chmod(0o555)
    try:
        if os.access(ro, os.W_OK):  # root writes anyway: the file is moved aside
            Store(ro / CACHE, notice=said.append).put([rec])
        else:
            m = Store(ro / CACHE, notice=said.append)
            m.put([rec])
            assert m.in_memory and [r[0] for r in m.records("k")] == ["a.mcap"]
    finally:
        ro.chmod(0o755)


def test_sigterm_stops_it_while_a_page_waits_for_the_analyses(tmp_path: Path) -> None:
    d = tmp_path / "trials"
    d.mkdir()
    copies(d, 150)
    proc, url = _start(d, tmp_path / "log")
    try:
        assert not _analysed(url)  # the conditions will wait for the indexer
        waiting = threading.Thread(target=_get, args=(url + "/api/conditions", 120), daemon=True)
        waiting.start()
        time.sleep(0.5)
        t0 = time.monotonic()
        _stop_cleanly(proc)
        assert time.monotonic() - t0 < 20
    finally:
        if proc.poll() is None:
            proc.kill()
