"""The dashboard on a hostile trials folder: never a 500, broken files named, one row per trial.

Every file here is built by the test: symlink loops, a FIFO, a folder named
x.mcap, a name that is not UTF-8, garbage, truncated and byte-flipped copies
of real trials, and valid MCAP files whose messages hold wrong types, NaN,
infinities, 1e308 or no JSON at all. Each is fetched through every endpoint of
the real app (FastAPI's TestClient re-raises any server exception, so a 500
fails the test with its traceback).
"""

from __future__ import annotations

import json
import os
import shutil
import threading
import uuid
import warnings
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np
import pytest
from fastapi.testclient import TestClient

import web.cache
from analysis.loader import load_trial
from analysis.metrics import MetricParams
from recorder import contract
from recorder.writer import TrialWriter
from web import trialfiles, trialpage
from web.app import create_app
from web.cache import TrialCache
from web.templating import environment

from .conftest import SAMPLES

GOOD = sorted(SAMPLES.glob("2026*.mcap"))
TEL = contract.TELEMETRY.name


def _strict(text: str) -> Any:
    def refuse(c: str) -> Any:
        raise AssertionError(f"non-JSON constant {c} in a response")

    return json.loads(text, parse_constant=refuse)


def _raw_trial(path: Path, messages: list[bytes], meta: dict[str, str] | None = None) -> None:
    """A valid MCAP trial file whose telemetry messages are exactly these bytes."""
    w = TrialWriter(path)
    w.metadata("trial", meta or {"scenario": "flat", "controller": "lqr", "payload_g": "0"})
    for i, data in enumerate(messages):
        w.write_bytes(TEL, data, i * 40_000_000 + 1, i * 40_000_000 + 1)
    w.close()


def _telemetry(n: int, **over: Any) -> list[bytes]:
    out = []
    for i in range(n):
        m: dict[str, Any] = {
            "t_robot_ms": i * 40,
            "seq": i % 256,
            "pitch_deg": 0.5,
            "pwm_left": 10,
            "pwm_right": 10,
        }
        m.update({k: (v(i) if callable(v) else v) for k, v in over.items()})
        out.append(json.dumps(m).encode())
    return out


def build_hostile(d: Path) -> dict[str, str]:
    """The hostile files under `d`; returns the good ones among them, {name: "good"}."""
    what: dict[str, str] = {}
    d.mkdir(parents=True, exist_ok=True)
    sample = GOOD[0].read_bytes()
    (d / "loop_a.mcap").symlink_to("loop_b.mcap")
    (d / "loop_b.mcap").symlink_to("loop_a.mcap")
    (d / "self.mcap").symlink_to("self.mcap")
    (d / "dangling.mcap").symlink_to("nowhere/none.mcap")
    (d / "sub").mkdir()
    (d / "sub" / "up").symlink_to("..")  # a folder loop
    os.mkfifo(d / "fifo.mcap")
    (d / "folder.mcap").mkdir()
    (d / "empty.mcap").write_bytes(b"")
    (d / "garbage.mcap").write_bytes(os.urandom(4096))
    (d / "truncated.mcap").write_bytes(sample[: len(sample) // 2])
    flipped = bytearray(sample)
    for k in range(64):
        flipped[len(sample) // 2 + k * 7] ^= 0xFF
    (d / "flipped.mcap").write_bytes(bytes(flipped))
    zeroed = bytearray(sample)
    zeroed[len(sample) // 3 : len(sample) // 3 + 512] = bytes(512)
    (d / "zeroed.mcap").write_bytes(bytes(zeroed))
    os.close(os.open(os.fsencode(d) + b"/not_utf8_\xff.mcap", os.O_CREAT | os.O_WRONLY, 0o644))
    _raw_trial(d / "str_pitch.mcap", _telemetry(80, pitch_deg="abc"))
    _raw_trial(d / "no_pitch.mcap", [b'{"t_robot_ms": %d, "seq": 1}' % (i * 40) for i in range(80)])
    _raw_trial(d / "nan_pitch.mcap", _telemetry(80, pitch_deg=float("nan")))
    _raw_trial(d / "inf_pitch.mcap", [b'{"t_robot_ms":0,"seq":0,"pitch_deg":Infinity}'] * 50)
    _raw_trial(
        d / "extreme.mcap",
        _telemetry(200, pitch_deg=lambda i: 1e308 * (-1) ** i, pwm_left=lambda i: 1e308),
    )
    _raw_trial(d / "not_json.mcap", [b"\xff\xfe not json"] * 30)
    _raw_trial(d / "array.mcap", [b"[1, 2, 3]"] * 30)
    _raw_trial(d / "time_str.mcap", _telemetry(60, t_robot_ms=lambda i: f"t{i}"))
    _raw_trial(d / "huge_int.mcap", _telemetry(60, t_robot_ms=lambda i: 10**30 + i))
    _raw_trial(
        d / "bad_meta.mcap",
        _telemetry(100),
        {"scenario": "<b>x</b>", "controller": "pid", "payload_g": "abc", "trial_index": "-x"},
    )
    _raw_trial(d / "nan_meta.mcap", _telemetry(100), {"payload_g": "nan", "scenario": "flat"})
    w = TrialWriter(d / "weird_events.mcap")
    w.metadata("trial", {"scenario": "speed_bump", "controller": "lqr", "payload_g": "20"})
    for i, data in enumerate(_telemetry(100)):
        w.write_bytes(TEL, data, i * 40_000_000 + 1, i * 40_000_000 + 1)
    w.write_bytes(contract.TRIAL_EVENT.name, b'{"kind": 5, "t_robot_ms": "soon"}', 9, 9)
    w.write_bytes(contract.ROBOT_EVENT.name, b'{"code": null}', 10, 10)
    w.write_bytes(contract.LINK_STATS.name, b'{"frames_ok": "many", "lost_frames": 1e308}', 11, 11)
    w.write_bytes(contract.CLOCK_SYNC.name, b'{"drift_ppm": "x", "residual_ms": null}', 12, 12)
    w.close()
    shutil.copy(GOOD[1], d / 'we"ird é name.mcap')
    for p in GOOD[:3]:
        shutil.copy(p, d / p.name)
    what.update({p.name: "good" for p in GOOD[:3]})
    what['we"ird é name.mcap'] = "good"
    return what


@pytest.fixture(scope="module")
def hostile(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, str]]:
    d = tmp_path_factory.mktemp("hostile") / "trials"
    return d, build_hostile(d)


def _endpoints(rel: str) -> list[str]:
    q = quote(rel)
    return [
        f"/trial/{q}",
        f"/api/trials/{q}",
        f"/api/trials/{q}/telemetry.csv",
        f"/api/trials/{q}/frame?t=1",
        f"/api/trials/{q}/frame?t=nan",
        f"/files/{q}",
    ]


def test_every_endpoint_on_every_hostile_file(hostile: tuple[Path, dict[str, str]]) -> None:
    d, what = hostile
    client = TestClient(create_app(d))  # re-raises any server exception
    listed = _strict(client.get("/api/trials").text)["trials"]
    files = {t["file"]: t for t in listed}
    copies = {d: t for t in listed for d in t.get("duplicates") or []}
    for name in what:
        if name in copies:  # a copy of a good sample (same trial_id): counted once
            assert copies[name]["status"] == "finished", (name, copies[name])
            continue
        assert files[name]["status"] == "finished", (name, files[name])
    for gone in ("loop_a.mcap", "self.mcap", "dangling.mcap", "fifo.mcap", "folder.mcap"):
        assert gone not in files  # only regular files are trial files
    assert not any("up/" in f or "not_utf8" in f for f in files)
    for broken in ("empty.mcap", "garbage.mcap", "not_json.mcap"):
        t = files[broken]
        assert t["status"] == "broken" and t["error"] and "\n" not in t["error"], t
        assert len(t["error"]) <= web.cache.MAX_REASON
    page = client.get("/").text
    assert "garbage.mcap" in page and "&lt;b&gt;x&lt;/b&gt;" in page
    for url in ("/", "/conditions", "/api/conditions", "/api/trials?sort=payload_g&order=desc"):
        r = client.get(url)
        assert r.status_code == 200, url
    _strict(client.get("/api/conditions").text)
    for sort in ("file", "scenario", "payload_g", "controller", "success", "peak", "recovery"):
        assert client.get("/", params={"sort": sort}).status_code == 200
    assert client.get("/api/trials", params={"payload_g": "1e999"}).json()["count"] == 0
    names = [*files, "loop_a.mcap", "self.mcap", "fifo.mcap", "folder.mcap", "sub/up/empty.mcap"]
    for rel in names:
        for url in _endpoints(rel):
            r = client.get(url)
            assert r.status_code in (200, 404, 422), (url, r.status_code, r.text[:300])
            if r.headers["content-type"].startswith("application/json"):
                _strict(r.text)
    for rel in ("fifo.mcap", "folder.mcap", "loop_a.mcap", "self.mcap"):
        assert client.get(f"/files/{rel}").status_code == 404
    good = next(iter(what))
    assert client.get(f"/files/{quote(good)}").content == (d / good).read_bytes()
    odd = client.get("/files/" + quote('we"ird é name.mcap'))
    assert (
        odd.status_code == 200
        and "filename*=utf-8''we%22ird%20%C3%A9" in odd.headers["content-disposition"]
    )


@pytest.mark.parametrize("n", [255, 300, 5000, 60_000])
def test_a_very_long_path_is_404(hostile: tuple[Path, dict[str, str]], n: int) -> None:
    client = TestClient(create_app(hostile[0]))
    for prefix in ("/trial/", "/files/", "/api/trials/"):
        r = client.get(prefix + "a" * n + ".mcap")
        assert r.status_code == 404, (prefix, n, r.status_code)
    deep = "/".join(["d" * 200] * 30) + ".mcap"
    assert client.get("/trial/" + deep).status_code == 404
    for odd in ("%FF.mcap", "%ff%fe.mcap", "a%00b.mcap", "..%5c..%5cetc", "%2e%2e/" * 100 + "x"):
        for prefix in ("/trial/", "/files/", "/api/trials/"):
            r = client.get(prefix + odd)
            assert r.status_code == 404 and "no such trial file" in r.json()["detail"], odd


def test_extreme_values_show_the_page_without_the_failing_plot(
    hostile: tuple[Path, dict[str, str]],
) -> None:
    client = TestClient(create_app(hostile[0]))
    for rel in ("extreme.mcap", "nan_pitch.mcap", "str_pitch.mcap", "weird_events.mcap"):
        r = client.get(f"/trial/{rel}")
        assert r.status_code == 200 and rel in r.text
        d = _strict(client.get(f"/api/trials/{rel}").text)
        assert d["status"] in ("finished", "broken")
        # every plot is either drawn or named with its reason
        for key, reason in d.get("plot_errors", {}).items():
            assert f"id=plot-error-{key}" in r.text and reason


def test_a_plot_that_fails_is_left_out_with_its_reason() -> None:
    """Extreme values (a real recording, or a file an older loader accepted): LinAlgError."""
    trial = load_trial(next(SAMPLES.glob("2026*speed_bump_20g_lqr_t01.mcap")))
    tel = trial.telemetry
    tel["pitch_deg"] = np.where(np.arange(len(tel)) % 2 == 0, 1e308, -1e308)
    with warnings.catch_warnings():  # numpy's overflow warnings, as in the server
        warnings.simplefilter("ignore", RuntimeWarning)
        svgs, errors = trialfiles.plot_svgs(trial, MetricParams())
    assert "pwm" in svgs and "pitch" not in svgs
    assert errors == {"pitch": "could not draw: LinAlgError: Singular matrix"}
    d = {"status": "finished", "plot_errors": errors, "camera_frames": 0}
    html = (
        environment()
        .get_template("trial.html")
        .render(title="x", **trialpage.trial_page("x.mcap", d, svgs))
    )
    assert "The pitch plot is left out: could not draw: LinAlgError" in html
    assert "id=plot-pwm" in html and "id=plot-pitch" not in html


def test_a_file_deleted_between_listing_and_reading(tmp_path: Path) -> None:
    d = tmp_path / "trials"
    d.mkdir()
    for p in GOOD[:2]:
        shutil.copy(p, d / p.name)
    cache = TrialCache(d)
    listed = cache.files()
    (d / GOOD[0].name).unlink()  # gone after listing, before analysis
    row = cache._analyse(*listed[0])
    assert row.status == "broken" and row.error and "No such file or directory" in row.error
    client = TestClient(create_app(d))
    p = d / GOOD[1].name
    fd, size = trialfiles.open_trial(p)
    os.close(fd)
    assert size == p.stat().st_size
    p.unlink()
    with pytest.raises(OSError):
        trialfiles.open_trial(p)
    for url in _endpoints(GOOD[1].name):
        assert client.get(url).status_code == 404


def _trial(path: Path, trial_id: str | None, finished: bool = True, frames: int = 100) -> None:
    w = TrialWriter(path)
    meta = {"scenario": "flat", "controller": "lqr", "payload_g": "0", "trial_index": "1"}
    if trial_id:
        meta["trial_id"] = trial_id
    w.metadata("trial", meta)
    for i, data in enumerate(_telemetry(frames, pitch_deg=lambda i: 0.1 * (i % 5))):
        w.write_bytes(TEL, data, i * 40_000_000 + 1, i * 40_000_000 + 1)
    if finished:
        w.close()
    else:
        with w._lock:
            w._flush_locked()
        w.abandon()


def test_a_trial_is_counted_once(tmp_path: Path) -> None:
    d = tmp_path / "trials"
    d.mkdir()
    a, b = str(uuid.uuid4()), str(uuid.uuid4())
    _trial(d / "a.mcap", a, finished=False)  # killed; then recovered
    _trial(d / "a.recovered.mcap", a)
    _trial(d / "b_copy.mcap", b, finished=False)
    _trial(d / "b.mcap", b)
    _trial(d / "c.mcap", None)
    _trial(d / "d.mcap", None)
    client = TestClient(create_app(d))
    rows = {t["file"]: t for t in client.get("/api/trials").json()["trials"]}
    assert set(rows) == {"a.recovered.mcap", "b.mcap", "c.mcap", "d.mcap"}
    assert rows["a.recovered.mcap"]["duplicates"] == ["a.mcap"]
    assert rows["a.recovered.mcap"]["trial_id"] == a
    assert rows["b.mcap"]["duplicates"] == ["b_copy.mcap"]
    assert "used b.mcap" in rows["b.mcap"]["note"] and "b_copy.mcap" in rows["b.mcap"]["note"]
    assert rows["c.mcap"]["duplicates"] == [] and rows["c.mcap"]["note"] is None
    cond = client.get("/api/conditions").json()["conditions"]
    assert sum(c["n"] for c in cond) == 4
    assert "used a.recovered.mcap" in client.get("/").text
    dup = client.get("/api/trials/a.mcap").json()
    assert dup["status"] == "unfinished" and dup["duplicate_of"] == "a.recovered.mcap"
    assert "a duplicate of a.recovered.mcap" in client.get("/trial/a.mcap").text


def test_the_cache_key_has_the_version_and_the_parameters(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    d = tmp_path / "trials"
    d.mkdir()
    shutil.copy(GOOD[0], d / GOOD[0].name)
    analysed: list[str] = []
    real = web.cache.analyse

    def spy(trial: Any, *a: Any, **kw: Any) -> Any:
        analysed.append(Path(trial.path).name)
        return real(trial, *a, **kw)

    monkeypatch.setattr(web.cache, "analyse", spy)
    TrialCache(d).rows()
    TrialCache(d).rows()
    assert analysed == [GOOD[0].name]  # cached
    other = MetricParams(**{**MetricParams().as_dict(), "band_deg": 7.0})
    TrialCache(d, other).rows()
    assert len(analysed) == 2  # other metric parameters: analysed again
    monkeypatch.setattr(web.cache, "SOFTWARE", "twip 99.0")  # an upgrade
    TrialCache(d).rows()
    assert len(analysed) == 3
    TrialCache(d).rows()
    assert len(analysed) == 3


def test_concurrent_first_requests_analyse_each_file_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    d = tmp_path / "trials"
    d.mkdir()
    for p in GOOD:
        shutil.copy(p, d / p.name)
    loaded: list[str] = []
    real = web.cache.load_trial

    def spy(path: Any, *a: Any, **kw: Any) -> Any:
        loaded.append(Path(path).name)
        return real(path, *a, **kw)

    monkeypatch.setattr(web.cache, "load_trial", spy)
    cache = TrialCache(d)
    results: list[int] = []
    start = threading.Barrier(12)

    def request() -> None:
        start.wait()
        results.append(len(cache.rows()))

    threads = [threading.Thread(target=request) for _ in range(12)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=600)
    assert results == [len(GOOD)] * 12
    assert sorted(loaded) == sorted(p.name for p in GOOD)  # each file analysed once
