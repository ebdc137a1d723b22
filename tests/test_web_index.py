"""The dashboard that answers at once: the cheap trial list, the background indexer, /api/status.

Real `twip-web` servers (uvicorn, started by `python -m web.cli`) on real
folders of trial files; the quick reader (recorder/quickinfo.py) on finished,
unfinished, damaged and foreign files.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from analysis.loader import load_trial
from analysis.report import analyse
from recorder import contract
from recorder.quickinfo import FOOTER_BYTES, QuickInfo, quick_info
from recorder.writer import TrialWriter
from web import indexer

from .conftest import ROOT, SAMPLES

GOOD = sorted(SAMPLES.glob("2026*.mcap"))
UNFINISHED = SAMPLES / "unfinished_speed_bump_20g_lqr.mcap"


# ----------------------------------------------------------------------------- the quick reader


def _recorded(path: Path) -> dict[str, str]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}["trial"]


def test_quick_info_reads_the_trial_record_through_the_summary() -> None:
    for p in GOOD:
        q = quick_info(p)
        assert q.finished is True
        assert q.trial == _recorded(p)  # the same record mcap's own reader gives


def test_quick_info_of_an_unfinished_file_reads_its_start() -> None:
    q = quick_info(UNFINISHED)
    assert q.finished is False
    assert q.trial is not None and q.trial["scenario"] == "speed_bump"
    assert q.trial["trial_id"] == load_trial(UNFINISHED).trial_meta["trial_id"]


def test_quick_info_of_damaged_and_foreign_files(tmp_path: Path) -> None:
    src = GOOD[0].read_bytes()
    want = _recorded(GOOD[0])
    # a summary pointing nowhere: the start of the file still has the record
    foot = len(src) - FOOTER_BYTES
    bad_summary = bytearray(src)
    bad_summary[foot + 9 : foot + 17] = (len(src) * 7).to_bytes(8, "little")
    (tmp_path / "bad_summary.mcap").write_bytes(bytes(bad_summary))
    q = quick_info(tmp_path / "bad_summary.mcap")
    assert q.finished is True and q.trial == want
    # cut anywhere: unfinished, the record found at the start once it is whole
    for cut in (4, 20, 200, 2000, len(src) // 2, len(src) - 3):
        (tmp_path / "cut.mcap").write_bytes(src[:cut])
        q = quick_info(tmp_path / "cut.mcap")
        assert q.finished is False
        assert q.trial == (want if cut >= 2000 else None), cut
    for name, data in {
        "garbage.mcap": b"not an mcap file at all" * 10,
        "empty.mcap": b"",
        "magic_only.mcap": src[:8],
        "zeros.mcap": bytes(100_000),
        "huge_length.mcap": src[:8] + b"\x01" + b"\xff" * 8 + src[17:4000],
    }.items():
        (tmp_path / name).write_bytes(data)
        q = quick_info(tmp_path / name)
        assert q.trial is None and q.finished is False, name
    # a finished file with no metadata at all
    w = TrialWriter(tmp_path / "nometa.mcap")
    w.write(contract.TELEMETRY.name, {"t_robot_ms": 0, "seq": 0, "pitch_deg": 0.0}, 1, 1)
    w.close()
    assert quick_info(tmp_path / "nometa.mcap") == QuickInfo(True, None)
    with pytest.raises(OSError):
        quick_info(tmp_path / "missing.mcap")


# ----------------------------------------------------------------------------- a real server


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def get(url: str) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=120) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def get_json(url: str) -> Any:
    code, body = get(url)
    assert code == 200, (url, code, body[:300])
    return json.loads(body)


@pytest.fixture
def serve() -> Iterator[Callable[..., str]]:
    procs: list[subprocess.Popen[bytes]] = []

    def start(folder: Path, *args: str) -> str:
        port = free_port()
        env = {k: v for k, v in os.environ.items() if k != "TWIP_WEB_TOKEN"}
        env["PYTHONPATH"] = str(ROOT)
        proc = subprocess.Popen(
            [sys.executable, "-m", "web.cli", "--trials", str(folder), "--port", str(port), *args],
            env=env,
            stderr=subprocess.DEVNULL,
        )
        procs.append(proc)
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            assert proc.poll() is None, "twip-web exited"
            try:
                urllib.request.urlopen(url + "/openapi.json", timeout=30).read()
                return url
            except OSError:
                time.sleep(0.05)
        raise AssertionError("twip-web did not start")

    yield start
    for p in procs:
        p.terminate()
        p.wait(timeout=30)


def wait_until(what: Callable[[], Any], timeout_s: float = 240.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = what()
        if got:
            return got
        time.sleep(0.1)
    raise AssertionError(f"not within {timeout_s} s")


def copies(d: Path, n: int) -> list[Path]:
    """`n` copies of the sample trials; a copy is the same trial (one row per trial_id),
    so each gets an id of its own (the same length: no offset moves)."""
    out = []
    for i in range(n):
        src = GOOD[i % len(GOOD)]
        data = src.read_bytes()
        old = _recorded(src)["trial_id"].encode()
        new = f"{i:08d}{old.decode()[8:]}".encode()
        p = d / f"{i:03d}_{src.name}"
        p.write_bytes(data.replace(old, new))
        out.append(p)
    return out


def all_analysed(url: str) -> dict[str, int] | None:
    s = get_json(url + "/api/status")
    return s if s["analysed"] == s["trials"] else None


def test_the_list_answers_before_the_analyses_and_fills_in(
    tmp_path: Path, serve: Callable[..., str]
) -> None:
    files = copies(tmp_path, 40)
    url = serve(tmp_path, "--workers", "1")
    first = get_json(url + "/api/trials")
    assert first["count"] == 40
    pending = [t for t in first["trials"] if not t["analysed"]]
    assert pending, "every file analysed before the first list: nothing was measured"
    for t in pending:  # what is known already: the file and its trial metadata
        assert t["trial"] is None and t["error"] is None and t["status"] == "finished"
        src = GOOD[int(t["file"][:3]) % len(GOOD)]
        meta = _recorded(src)
        assert t["metadata"]["scenario"] == meta["scenario"]
        assert t["metadata"]["controller"] == meta["controller"]
        assert t["metadata"]["payload_g"] == float(meta["payload_g"])
        assert t["trial_id"] and t["trial_id"].endswith(meta["trial_id"][8:])
        assert t["live"] is False
    page = get(url + "/")[1].decode()
    assert "analysing…" in page and "id=index-status" in page and "/static/status.js" in page
    assert "analysed " in page  # the progress line, while the indexer works
    # filters work on the metadata already
    lqr = get_json(url + "/api/trials?controller=lqr")
    assert lqr["count"] == sum(1 for p in files if "_lqr_" in p.name)

    seen = []
    while True:  # the progress only grows, up to every trial
        s = get_json(url + "/api/status")
        assert set(s) == {"trials", "analysed"} and s["trials"] == 40
        seen.append(s["analysed"])
        if s["analysed"] == 40:
            break
        assert len(seen) < 4000, seen[-5:]
        time.sleep(0.05)
    assert seen == sorted(seen) and seen[0] < 40

    done = get_json(url + "/api/trials")
    assert all(t["analysed"] and t["trial"] is not None for t in done["trials"])
    one = next(t for t in done["trials"] if t["file"].startswith("003_"))
    want = analyse(load_trial(files[3])).as_dict()
    assert one["trial"]["peak_pitch_deg"] == pytest.approx(want["peak_pitch_deg"])
    assert one["trial"]["success"] == want["success"]
    page = get(url + "/")[1].decode()
    assert "analysing…" not in page and "analysed " not in page
    assert (tmp_path / ".twip-cache.sqlite").exists()


def test_a_trial_page_and_the_conditions_while_indexing(
    tmp_path: Path, serve: Callable[..., str]
) -> None:
    copies(tmp_path, 40)
    url = serve(tmp_path, "--workers", "1")
    last = "039_" + GOOD[39 % len(GOOD)].name
    d = get_json(url + f"/api/trials/{last}")  # analysed now, before its turn
    assert d["trial"] is not None and d["trial"]["file"] == last
    s = get_json(url + "/api/status")
    assert s["analysed"] < s["trials"]  # the rest is still being indexed
    cond = get_json(url + "/api/conditions")  # waits for every analysis
    assert sum(c["n"] for c in cond["conditions"]) == 40
    assert all_analysed(url)


def _write_trial(
    path: Path, frames: int, scenario: str = "flat", finish: bool = True, t0_ns: int = 0
) -> None:
    w = TrialWriter(path)
    w.metadata("trial", {"scenario": scenario, "controller": "lqr", "payload_g": "0"})
    for i in range(frames):
        msg = {"t_robot_ms": i * 40, "seq": i % 256, "pitch_deg": 0.1 * (i % 7)}
        msg |= {"pwm_left": 0, "pwm_right": 0}
        t = t0_ns + i * 40_000_000 + 1
        w.write(contract.TELEMETRY.name, msg, t, t)
    if finish:
        w.close()
    else:  # what a recording looks like meanwhile: data flushed, no footer yet
        with w._lock:
            w._flush_locked()
        w.abandon()


def _row(url: str, name: str) -> dict[str, Any] | None:
    rows = get_json(url + "/api/trials")["trials"]
    return next((t for t in rows if t["file"] == name), None)


def test_files_added_changed_broken_and_deleted_while_it_runs(
    tmp_path: Path, serve: Callable[..., str]
) -> None:
    for p in GOOD[:3]:
        shutil.copy(p, tmp_path / p.name)
    url = serve(tmp_path, "--workers", "2")
    wait_until(lambda: all_analysed(url))

    _write_trial(tmp_path / "new.mcap", 60)  # listed at once, analysed without a restart
    new = _row(url, "new.mcap")
    assert new is not None and (new["analysed"] or new["metadata"]["scenario"] == "flat")
    new = wait_until(lambda: (r := _row(url, "new.mcap")) and r["analysed"] and r)
    assert new["trial"]["scenario"] == "flat" and new["status"] == "finished"
    assert get_json(url + "/api/status") == {"trials": 4, "analysed": 4}

    _write_trial(tmp_path / "longer.tmp", 90, scenario="seesaw")  # changed: analysed again
    os.replace(tmp_path / "longer.tmp", tmp_path / "new.mcap")
    size = (tmp_path / "new.mcap").stat().st_size
    again = wait_until(
        lambda: (r := _row(url, "new.mcap")) and r["analysed"] and r["size"] == size and r
    )
    assert again["trial"]["scenario"] == "seesaw"

    (tmp_path / "broken.mcap").write_bytes(b"not an mcap file at all")  # shown with its reason
    broken = wait_until(lambda: (r := _row(url, "broken.mcap")) and r["analysed"] and r)
    assert broken["status"] == "broken" and "not an MCAP" in broken["error"]
    assert "not an MCAP" in get(url + "/")[1].decode()

    (tmp_path / GOOD[0].name).unlink()  # gone from the list
    assert _row(url, GOOD[0].name) is None
    assert get_json(url + "/api/status") == {"trials": 4, "analysed": 4}


def test_a_file_being_recorded_is_live_and_listed_first(
    tmp_path: Path, serve: Callable[..., str]
) -> None:
    for p in GOOD[:2]:
        shutil.copy(p, tmp_path / p.name)
    _write_trial(tmp_path / "killed.mcap", 50, finish=False)  # unfinished long ago
    old = time.time() - 3600
    os.utime(tmp_path / "killed.mcap", (old, old))
    url = serve(tmp_path, "--workers", "1")
    # unfinished, just written, its messages of now
    _write_trial(tmp_path / "zz_recording.mcap", 50, finish=False, t0_ns=time.time_ns() - 2 * 10**9)
    rows = get_json(url + "/api/trials")["trials"]
    assert rows[0]["file"] == "zz_recording.mcap" and rows[0]["live"] is True
    assert rows[0]["status"] == "unfinished"
    by = {t["file"]: t for t in rows}
    assert by["killed.mcap"]["live"] is False and by["killed.mcap"]["status"] == "unfinished"
    assert not any(by[p.name]["live"] for p in GOOD[:2])
    assert [t["file"] for t in rows[1:]] == sorted(t["file"] for t in rows[1:])
    # an explicit sort is the sort asked for
    named = get_json(url + "/api/trials?sort=file&order=asc")["trials"]
    assert [t["file"] for t in named] == sorted(by)
    # stopping: ten seconds without a write and it is no longer live
    os.utime(tmp_path / "zz_recording.mcap", (old, old))  # seen within a second or two
    wait_until(lambda: (r := _row(url, "zz_recording.mcap")) and r["live"] is False, 30)


def test_the_fast_json_is_the_json_of_the_rows() -> None:
    from web.rowjson import row_json, trials_json, trials_json_bytes
    from web.rows import Row

    entry = {"file": "a.mcap", "peak_pitch_deg": 1.5, "notes": 'é "q" <x>', "n": None}
    rows = [
        Row(
            "a.mcap",
            10,
            1,
            entry,
            None,
            True,
            "id-1",
            ('b "c".mcap',),
            entry_json=json.dumps(entry),
        ),
        Row("ü/b.mcap", 5, 2, None, "not an MCAP file\n", False, None),
        Row(
            "c.mcap",
            7,
            3,
            None,
            None,
            False,
            None,
            (),
            True,
            False,
            {"scenario": "flat", "payload_g": 20},
        ),
        Row("d.mcap", 7, 3, entry, None, True, None),  # no cached text: encoded
    ]
    for r in rows:
        assert json.loads(trials_json_bytes([r]))["trials"][0] == row_json(r)
    assert json.loads(trials_json_bytes(rows)) == trials_json(rows)
    assert list(json.loads(trials_json_bytes(rows))["trials"][0]) == list(row_json(rows[0]))


@pytest.mark.parametrize(
    ("value", "says"),
    [("0", "0 is not a number of processes (1..256)"), ("two", "'two' is not a number")],
)
def test_bad_workers_is_one_line_and_exit_2(tmp_path: Path, value: str, says: str) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "web.cli", "--trials", str(tmp_path), "--workers", value],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        timeout=60,
    )
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.strip().count("\n") == 0 and "--workers" in r.stderr and says in r.stderr


def _children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out.extend(int(c) for c in (task / "children").read_text().split())
    return out


def _server_pid(port: int) -> int | None:
    for p in Path("/proc").iterdir():
        try:
            if (
                p.name.isdigit()
                and f"--port\x00{port}\x00".encode() in (p / "cmdline").read_bytes()
            ):
                return int(p.name)
        except OSError:
            continue
    return None


def _busy_worker(server_pid: int) -> int | None:
    """An analysis worker of the server that is using the CPU now."""
    for pid in _children(server_pid):
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if b"spawn_main" in cmd and state == "R":
            return pid
    return None


def test_a_worker_killed_mid_analysis_is_replaced_and_nothing_is_lost(
    tmp_path: Path, serve: Callable[..., str]
) -> None:
    """The worker is caught on the CPU (an analysis takes milliseconds: /proc is watched
    without pause), frozen there with SIGSTOP, seen holding the indexer up, then killed."""
    import signal

    n = 200  # a second or so of analyses: time enough to catch the worker at one
    copies(tmp_path, n)
    url = serve(tmp_path, "--workers", "1")
    port = int(url.rsplit(":", 1)[1])
    server = wait_until(lambda: _server_pid(port), 10)
    deadline = time.monotonic() + 120
    while (victim := _busy_worker(server)) is None:
        assert time.monotonic() < deadline, "the worker was never seen analysing"
    os.kill(victim, signal.SIGSTOP)  # frozen mid-analysis
    try:
        time.sleep(2 * indexer.FLUSH_S)  # what was analysed before is committed
        before = get_json(url + "/api/status")["analysed"]
        time.sleep(4 * indexer.FLUSH_S)
        held = get_json(url + "/api/status")["analysed"]
        assert held == before < n  # its analysis never finishes: the indexer waits on it
    finally:
        os.kill(victim, signal.SIGKILL)  # as the OOM killer would
    final = wait_until(lambda: all_analysed(url))
    assert final == {"trials": n, "analysed": n}
    rows = get_json(url + "/api/trials")["trials"]
    assert all(t["status"] == "finished" and t["trial"] is not None for t in rows)
    assert victim not in _children(server)  # replaced


def test_a_killed_server_leaves_no_worker_behind(tmp_path: Path, serve: Callable[..., str]) -> None:
    import signal

    copies(tmp_path, 200)
    url = serve(tmp_path, "--workers", "2")
    server = wait_until(lambda: _server_pid(int(url.rsplit(":", 1)[1])), 10)
    workers = wait_until(lambda: _workers(server), 60)
    os.kill(server, signal.SIGKILL)  # no shutdown at all: the workers must notice alone
    gone = wait_until(lambda: not any(Path(f"/proc/{w}").exists() for w in workers), 20)
    assert gone


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _workers(server_pid: int) -> list[int]:
    out: list[int] = []
    for pid in _children(server_pid):
        with contextlib.suppress(OSError):
            if b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes():
                out.append(pid)
    return out


@pytest.mark.slow
@pytest.mark.skipif(
    CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run installs it)"
)
def test_the_progress_updates_in_a_browser_and_the_metrics_fill_in(
    tmp_path: Path, serve: Callable[..., str]
) -> None:
    """The indexer is held (its worker stopped with SIGSTOP) at a state part-way, so
    the page is seen showing it, whatever the speed of the analysis."""
    import signal

    from playwright.sync_api import Error as PlaywrightError
    from playwright.sync_api import sync_playwright

    copies(tmp_path, 60)
    url = serve(tmp_path, "--workers", "1")
    server = wait_until(lambda: _server_pid(int(url.rsplit(":", 1)[1])), 10)
    worker = wait_until(lambda: _workers(server), 60)[0]
    os.kill(worker, signal.SIGSTOP)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(
                executable_path=CHROMIUM, args=["--no-sandbox", "--disable-gpu"]
            )
            page = browser.new_page()
            console: list[str] = []
            page.on("console", lambda m: console.append(m.text))
            page.goto(url + "/")
            first = page.inner_text("#index-status")
            assert first.startswith("analysed ") and " of 60" in first
            at_load = page.locator("tr.analysing").count()
            assert at_load > 0
            time.sleep(0.5)  # what the worker finished before it stopped reaches the cache
            held = get_json(url + "/api/status")["analysed"]
            while held == get_json(url + "/api/status")["analysed"]:  # a little further
                os.kill(worker, signal.SIGCONT)
                time.sleep(0.02)
                os.kill(worker, signal.SIGSTOP)
                time.sleep(0.5)  # what it finished reaches the cache
            part = get_json(url + "/api/status")
            assert 0 < part["analysed"] < 60, part
            want = f"analysed {part['analysed']} of 60"
            # the line shows it without a reload (the rows are still the first ones)
            wait_until(lambda: page.inner_text("#index-status").startswith(want), 30)
            assert page.locator("tr.analysing").count() == at_load
            os.kill(worker, signal.SIGCONT)
            deadline = time.monotonic() + 240
            while page.locator("tr.analysing").count() > 0:  # the script reloads at the end
                assert time.monotonic() < deadline
                with contextlib.suppress(PlaywrightError):  # the page reloading meanwhile
                    page.wait_for_timeout(200)
            page.wait_for_load_state("load")
            assert page.inner_text("#index-status") == ""
            assert page.locator("table#trials tr").count() == 61
            assert "analysing…" not in page.content()
            browser.close()
    finally:
        with contextlib.suppress(OSError):
            os.kill(worker, signal.SIGCONT)
    assert not [m for m in console if "Content Security Policy" in m], console
