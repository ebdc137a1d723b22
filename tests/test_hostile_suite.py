"""A folder of hostile trial files beside good ones, through every reader twip has.

twip-report --json, every dashboard endpoint and twip-record --recover: no
traceback, no 500, no hang, every good file reported, every bad one named
with its reason, bounded memory.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest

from .conftest import ROOT, SAMPLES, cli
from .hostile import make_hostile, report_measured

pytestmark = pytest.mark.slow
# good trials with a disturbance (so each has a peak to report)
GOOD = (
    sorted(SAMPLES.glob("2026*_speed_bump_*.mcap"))[:3] + sorted(SAMPLES.glob("2026*_seesaw_*"))[:1]
)


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, str]]:
    d = tmp_path_factory.mktemp("hostile")
    made = make_hostile(d, GOOD[0])
    for g in GOOD:
        shutil.copy(g, d / g.name)
    return d, made


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}


def test_report_keeps_every_good_trial_and_names_every_bad_file(
    folder: tuple[Path, dict[str, str]],
) -> None:
    d, made = folder
    t0 = time.monotonic()
    r, rss_mb = report_measured([str(d), "--json", "-"], d.parent / "rss.txt", 300, _env())
    elapsed = time.monotonic() - t0
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    assert r.returncode == 1, r.stderr[-2000:]  # some files failed, the rest reported
    rep = json.loads(r.stdout)  # strict JSON: NaN would not parse as the contract's JSON
    json.dumps(rep, allow_nan=False)
    names = {Path(t["file"]).name: t for t in rep["trials"]}
    errors = {Path(e["file"]).name: e["error"] for e in rep["errors"]}
    mentioned = " ".join(w for t in rep["trials"] for w in t["warnings"])
    for g in GOOD:
        assert g.name in names, f"good trial {g.name} lost"
        assert names[g.name]["peak_pitch_deg"] is not None
    for name in made:
        if name == "self.mcap":  # a dangling self-loop: listed or not, never a crash
            continue
        if name in names:  # salvaged: then it says what was wrong with it
            assert names[name]["warnings"], f"{name} ({made[name]}) reported without a warning"
        elif not errors.get(name):
            # a damaged copy of a good trial (same trial_id) is counted once: the kept
            # row names it
            assert name in mentioned, f"{name} ({made[name]}) neither reported nor named"
    listing = sorted(f"{p.name}:{p.stat().st_size}" for p in d.iterdir() if p.is_file())
    peaks = (d.parent / "rss.txt").read_text()  # KB: the peak, the report's own, its workers'
    assert rss_mb < 500, f"max RSS {rss_mb:.0f} MB (KB: {peaks}); folder: {listing}"
    assert elapsed < 120, f"{elapsed:.0f} s"


def test_damaged_middle_chunk_keeps_the_rest(folder: tuple[Path, dict[str, str]]) -> None:
    d, _ = folder
    good, bad = d / GOOD[0].name, d / "flip_middle_chunk.mcap"
    r = subprocess.run(  # alone: beside its intact original it would be counted once
        [*cli("twip-report"), str(bad), "--json", "-"],
        capture_output=True,
        text=True,
        timeout=120,
        env=_env(),
        cwd=ROOT,
    )
    rep = json.loads(r.stdout)
    assert len(rep["trials"]) == 1, rep["errors"]
    w = " ".join(rep["trials"][0]["warnings"])
    assert "chunk" in w and "unfinished" not in w, w
    from analysis import load_trial

    full = len(load_trial(good).telemetry)
    kept = len(load_trial(bad).telemetry)
    assert kept >= 0.9 * full, (kept, full)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def dashboard(folder: tuple[Path, dict[str, str]]) -> Iterator[str]:
    d, _ = folder
    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "web.cli", "--trials", str(d), "--port", str(port)],
        env=_env(),
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    while True:
        try:
            urllib.request.urlopen(url + "/api/trials", timeout=60).read()
            break
        except (OSError, urllib.error.HTTPError) as e:
            if time.monotonic() > deadline or proc.poll() is not None:
                proc.kill()
                err = proc.stderr.read() if proc.stderr else ""
                raise AssertionError(f"twip-web did not answer: {err}") from e
            time.sleep(0.5)
    yield url
    proc.terminate()
    proc.communicate(timeout=10)  # reads and closes the stderr pipe


def _status(url: str) -> int:
    try:
        with urllib.request.urlopen(url, timeout=120) as r:
            r.read()
            return int(r.status)
    except urllib.error.HTTPError as e:
        return int(e.code)


def test_dashboard_never_answers_500(folder: tuple[Path, dict[str, str]], dashboard: str) -> None:
    _, made = folder
    names = [*made, *(g.name for g in GOOD)]
    bad: list[str] = []
    for page in ("/", "/conditions", "/api/trials", "/api/conditions", "/?success=yes"):
        if (s := _status(dashboard + page)) >= 500:
            bad.append(f"{page}: {s}")
    for n in names:
        q = urllib.parse.quote(n)
        for path in (
            f"/trial/{q}",
            f"/api/trials/{q}",
            f"/api/trials/{q}/telemetry.csv",
            f"/api/trials/{q}/frame?t=1.0",
            f"/files/{q}",
        ):
            if (s := _status(dashboard + path)) >= 500:
                bad.append(f"{path}: {s}")
    long = "/trial/" + "a" * 5000 + ".mcap"
    if (s := _status(dashboard + long)) != 404:
        bad.append(f"very long path: {s}")
    assert not bad, "\n".join(bad)
    trials = json.loads(urllib.request.urlopen(dashboard + "/api/trials", timeout=60).read())
    rows = trials if isinstance(trials, list) else trials.get("trials", [])
    shown = {Path(r["file"]).name for r in rows}
    for g in GOOD:
        assert g.name in shown


def test_recover_never_crashes_and_keeps_only_what_it_can_verify(
    folder: tuple[Path, dict[str, str]], tmp_path: Path
) -> None:
    d, made = folder
    for name in made:
        src = d / name
        if not src.is_file() or src.is_symlink():
            continue
        out = tmp_path / f"{name}.out.mcap"
        r = subprocess.run(
            [*cli("twip-record"), "--recover", str(src), "--output", str(out)],
            capture_output=True,
            text=True,
            timeout=120,
            env=_env(),
            cwd=ROOT,
        )
        assert "Traceback" not in r.stderr, f"{name}: {r.stderr[-2000:]}"
        assert r.returncode in (0, 1), f"{name}: exit {r.returncode}"
        if r.returncode == 1:
            assert r.stderr.strip(), f"{name}: failed without a reason"
        if out.exists():
            from mcap.reader import make_reader

            with out.open("rb") as f:  # the official reader, with CRC checks
                for _schema, ch, msg in make_reader(f, validate_crcs=True).iter_messages():
                    if ch.message_encoding == "json":  # strict JSON only: no NaN, no garbage
                        json.loads(msg.data, parse_constant=_refuse)


def _refuse(name: str) -> None:
    raise AssertionError(f"non-finite {name} in a recovered file")
