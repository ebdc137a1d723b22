"""The dashboard's JSON API and pages with FastAPI's test client; safety cases."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

import web.cache
from recorder import contract
from recorder.writer import TrialWriter
from web.app import create_app

from .conftest import ROOT, SAMPLES


@pytest.fixture(scope="module")
def camera_trial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short real recording with the simulated camera (frames on /camera/image)."""
    out = tmp_path_factory.mktemp("cam")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "recorder.cli",
            "--port",
            "sim",
            "--camera",
            "sim",
            "--duration",
            "2",
            "--out",
            str(out),
            "--seed",
            "1",
            "--note",
            "<script>alert('x')</script> & co",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    return next(out.glob("*.mcap"))


@pytest.fixture
def trials(tmp_path: Path, camera_trial: Path) -> Path:
    d = tmp_path / "trials"
    (d / "lab_a").mkdir(parents=True)
    for p in sorted(SAMPLES.glob("*.mcap")):
        shutil.copy(p, d / p.name)
    shutil.copy(camera_trial, d / "lab_a" / camera_trial.name)
    (d / "broken.mcap").write_bytes(b"not an mcap file at all")
    secret = tmp_path / "secret.mcap"
    shutil.copy(next(SAMPLES.glob("*seesaw_20g_lqr_t01.mcap")), secret)
    (d / "link_out.mcap").symlink_to(secret)  # a symlink leading out of the folder
    (tmp_path / "outside.txt").write_text("private")
    return d


@pytest.fixture
def client(trials: Path) -> TestClient:
    return TestClient(create_app(trials))


def test_trials_list_filters_sorts_and_shows_broken(client: TestClient, trials: Path) -> None:
    r = client.get("/api/trials")
    assert r.status_code == 200
    rows = r.json()["trials"]
    files = {t["file"] for t in rows}
    assert "link_out.mcap" not in files  # never followed out of the folder
    assert any(f.startswith("lab_a/") for f in files)
    broken = next(t for t in rows if t["file"] == "broken.mcap")
    assert broken["status"] == "broken" and "not an MCAP" in broken["error"]
    assert next(t for t in rows if t["file"].startswith("unfinished"))["status"] == "unfinished"
    pid = client.get("/api/trials", params={"controller": "pid"}).json()["trials"]
    assert pid and all(t["trial"]["controller"] == "pid" for t in pid)
    ok = client.get("/api/trials", params={"success": "no"}).json()["trials"]
    assert ok and all(t["trial"]["success"] is False for t in ok)
    s = client.get(
        "/api/trials",
        params={"scenario": "speed_bump", "payload_g": "20", "sort": "peak", "order": "desc"},
    ).json()["trials"]
    peaks = [t["trial"]["peak_pitch_deg"] for t in s]
    assert len(s) >= 4 and peaks == sorted(peaks, reverse=True)


def test_conditions_and_a_trial(client: TestClient, camera_trial: Path) -> None:
    c = client.get("/api/conditions").json()
    assert {x["controller"] for x in c["conditions"]} >= {"lqr", "pid"}
    assert c["comparisons"] and any(e["file"] == "broken.mcap" for e in c["errors"])
    rel = f"lab_a/{camera_trial.name}"
    d = client.get(f"/api/trials/{rel}").json()
    assert d["status"] == "finished" and d["camera_frames"] > 30
    assert d["link"]["frames_ok"] > 0 and any(e["kind"] == "start" for e in d["events"])
    img = client.get(f"/api/trials/{rel}/frame", params={"t": 1.0})
    assert img.status_code == 200 and img.headers["content-type"] == "image/jpeg"
    assert img.content[:2] == b"\xff\xd8"
    csv = client.get(f"/api/trials/{rel}/telemetry.csv")
    assert csv.status_code == 200 and csv.text.startswith("t_s,t_robot_ms,seq,pitch_deg")
    mcap = client.get(f"/files/{rel}")
    assert mcap.status_code == 200 and mcap.content == camera_trial.read_bytes()
    page = client.get(f"/trial/{rel}")
    assert page.status_code == 200 and page.text.count("<svg") >= 2
    assert "id=frame" in page.text


def test_user_text_is_escaped(client: TestClient, camera_trial: Path) -> None:
    for url in ("/", f"/trial/lab_a/{camera_trial.name}"):
        text = client.get(url).text
        assert "<script>alert" not in text
        assert "&lt;script&gt;alert(&#x27;x&#x27;)&lt;/script&gt; &amp; co" in text


@pytest.mark.parametrize(
    "url",
    [
        "/files/../secret.mcap",
        "/files/..%2Fsecret.mcap",
        "/files/%2e%2e/secret.mcap",
        "/files/%2E%2E%2Fsecret.mcap",
        "/files//etc/passwd",
        "/files/%2Fetc%2Fpasswd",
        "/files/link_out.mcap",
        "/files/../outside.txt",
        "/api/trials/..%2Fsecret.mcap",
        "/api/trials/link_out.mcap/telemetry.csv",
        "/api/trials/..%2Fsecret.mcap/frame?t=1",
        "/trial/..%2F..%2Fetc%2Fpasswd",
        "/files/",
        "/files/lab_a",
        "/files/nothing.mcap",
    ],
)
def test_nothing_outside_the_folder_is_served(client: TestClient, url: str) -> None:
    r = client.get(url)
    assert r.status_code == 404, (url, r.status_code)
    assert "private" not in r.text


def test_broken_file_page_is_not_a_server_error(client: TestClient) -> None:
    r = client.get("/trial/broken.mcap")
    assert r.status_code == 200 and "broken" in r.text and "not an MCAP" in r.text
    assert client.get("/api/trials/broken.mcap").json()["status"] == "broken"


def _write_trial(path: Path, frames: int) -> None:
    w = TrialWriter(path)
    w.metadata("trial", {"scenario": "flat", "controller": "lqr", "payload_g": "0"})
    for i in range(frames):
        msg = {"t_robot_ms": i * 40, "seq": i, "pitch_deg": 0.0, "pwm_left": 0, "pwm_right": 0}
        w.write(contract.TELEMETRY.name, msg, i * 40_000_000 + 1, i * 40_000_000 + 1)
    w.close()


def test_new_files_appear_without_a_restart_and_the_cache_is_used(
    client: TestClient, trials: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    loaded: list[str] = []  # every file the cache reads, broken ones included
    analysed: list[str] = []
    real_load, real_analyse = web.cache.load_trial, web.cache.analyse

    def load_spy(path: Any, *args: Any, **kw: Any) -> Any:
        loaded.append(Path(path).relative_to(trials).as_posix())
        return real_load(path, *args, **kw)

    def analyse_spy(trial: Any, *args: Any, **kw: Any) -> Any:
        analysed.append(Path(trial.path).relative_to(trials).as_posix())
        return real_analyse(trial, *args, **kw)

    monkeypatch.setattr(web.cache, "load_trial", load_spy)
    monkeypatch.setattr(web.cache, "analyse", analyse_spy)

    first = client.get("/api/trials").json()
    files = sorted(t["file"] for t in first["trials"])
    assert sorted(loaded) == files and "broken.mcap" in loaded  # each file read once
    assert sorted(analysed) == sorted(f for f in files if f != "broken.mcap")
    loaded.clear()
    analysed.clear()

    assert client.get("/api/trials").json() == first  # the same answer, from the cache
    client.get("/")
    assert loaded == [] and analysed == []
    # a restarted dashboard reads the SQLite file, not the trials
    assert (trials / ".twip-cache.sqlite").exists()
    assert TestClient(create_app(trials)).get("/api/trials").json() == first
    assert loaded == [] and analysed == []

    _write_trial(trials / "new.mcap", 60)  # appears without a restart, analysed once
    assert client.get("/api/trials").json()["count"] == first["count"] + 1
    assert client.get("/api/trials").json()["count"] == first["count"] + 1
    assert loaded == ["new.mcap"] and analysed == ["new.mcap"]

    _write_trial(trials.parent / "longer.mcap", 90)  # a file that changes is analysed again, once
    os.replace(trials.parent / "longer.mcap", trials / "new.mcap")
    size = (trials / "new.mcap").stat().st_size
    for _ in range(2):
        new = next(t for t in client.get("/api/trials").json()["trials"] if t["file"] == "new.mcap")
        assert new["size"] == size
    assert loaded == analysed == ["new.mcap", "new.mcap"]


def test_openapi_schema(client: TestClient) -> None:
    spec = client.get("/openapi.json").json()
    assert {"/api/trials", "/api/conditions", "/api/trials/{rel}"} <= set(spec["paths"])
