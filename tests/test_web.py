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
        # escaped as Jinja2 (&#39;) or html.escape (&#x27;) writes a quote
        escaped = "&lt;script&gt;alert(&#39;x&#39;)&lt;/script&gt; &amp; co"
        assert escaped in text or escaped.replace("&#39;", "&#x27;") in text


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


# ----------------------------------------------------------------------------- security


def test_security_headers_on_every_response(client: TestClient, camera_trial: Path) -> None:
    rel = f"lab_a/{camera_trial.name}"
    for url in ("/", f"/trial/{rel}", "/api/trials", "/files/nothing.mcap", "/static/trial.js"):
        r = client.get(url)
        csp = r.headers["content-security-policy"]
        script = next(p for p in csp.split(";") if p.strip().startswith("script-src"))
        assert "'unsafe-inline'" not in script and "frame-ancestors 'none'" in csp, url
        assert r.headers["x-content-type-options"] == "nosniff"
        assert r.headers["x-frame-options"] == "DENY"
        assert r.headers["referrer-policy"] == "no-referrer"
    page = client.get(f"/trial/{rel}").text
    assert "<script>" not in page and "<script src='/static/trial.js'" in page
    js = client.get("/static/trial.js")
    assert js.status_code == 200 and "frameUrl" in js.text
    docs = client.get("/docs")
    assert docs.status_code == 200 and "'sha256-" in docs.headers["content-security-policy"]


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def twip_web(*args: str, env: dict[str, str] | None = None) -> subprocess.Popen[str]:
    e = {k: v for k, v in os.environ.items() if k != "TWIP_WEB_TOKEN"}
    e.update({"PYTHONPATH": str(ROOT), **(env or {})})
    return subprocess.Popen(
        [sys.executable, "-m", "web.cli", *args],
        env=e,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_up(proc: subprocess.Popen[str], url: str, headers: dict[str, str] | None = None) -> None:
    import time
    import urllib.error
    import urllib.request

    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()[1]
        try:
            urllib.request.urlopen(urllib.request.Request(url, headers=headers or {}), timeout=30)
            return
        except urllib.error.HTTPError:
            return  # it answers
        except OSError:
            time.sleep(0.2)
    raise AssertionError("twip-web did not start")


def get(url: str, headers: dict[str, str] | None = None) -> tuple[int, dict[str, str], bytes]:
    import urllib.error
    import urllib.request

    try:
        with urllib.request.urlopen(
            urllib.request.Request(url, headers=headers or {}), timeout=120
        ) as r:
            return r.status, {k.lower(): v for k, v in r.headers.items()}, r.read()
    except urllib.error.HTTPError as e:
        return e.code, {k.lower(): v for k, v in e.headers.items()}, e.read()


@pytest.mark.parametrize(
    ("args", "env", "says"),
    [
        (["--host", "0.0.0.0"], {}, "--host 0.0.0.0 serves every trial to the network"),
        (["--host", "lab-pc.local"], {}, "--host lab-pc.local"),
        (["--host", "0.0.0.0", "--token", ""], {}, "--token: must not be empty"),
        (["--token", "a b"], {}, "--token: must be printable ASCII"),
        (["--port", "0"], {}, "--port: 0 is not a port number (1..65535)"),
        (["--port", "65536"], {}, "--port: 65536 is not a port number"),
        (["--port", "http"], {}, "--port: 'http' is not a port number"),
        (["--trials", "/nonexistent/trials"], {}, "--trials /nonexistent/trials: no such folder"),
        (["--trials", str(ROOT / "README.md")], {}, "README.md: not a folder"),
        (["--host", "0.0.0.0"], {"TWIP_WEB_TOKEN": "x;y"}, "TWIP_WEB_TOKEN: must be printable"),
    ],
)
def test_bad_options_exit_2_with_one_line(
    trials: Path, args: list[str], env: dict[str, str], says: str
) -> None:
    base = ["--trials", str(trials), "--port", str(free_port())]
    proc = twip_web(*base, *args, env={"TWIP_WEB_TOKEN": "", **env})
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2, err
    assert len(err.strip().splitlines()) == 1 and says in err and "Traceback" not in err, err
    assert err.startswith("twip-web: ")


@pytest.mark.parametrize(("host", "via"), [("127.0.0.1", "option"), ("0.0.0.0", "env")])
def test_with_a_token_every_request_needs_it(trials: Path, host: str, via: str) -> None:
    port = free_port()
    token = "s3cret-Token_1"
    args = ["--trials", str(trials), "--host", host, "--port", str(port)]
    if via == "option":
        proc = twip_web(*args, "--token", token)
    else:
        proc = twip_web(*args, env={"TWIP_WEB_TOKEN": token})
    url = f"http://127.0.0.1:{port}"
    try:
        wait_up(proc, url + "/openapi.json")
        for path in ("/", "/api/trials", "/files/broken.mcap", "/static/trial.js", "/docs"):
            code, headers, body = get(url + path)
            assert code == 401, path
            assert (
                b"Authorization: Bearer" in body and headers["x-content-type-options"] == "nosniff"
            )
            code, _, _ = get(url + path, {"Authorization": "Bearer wrong"})
            assert code == 401, path
        code, _, body = get(url + "/api/trials", {"Authorization": f"Bearer {token}"})
        assert code == 200 and b"broken.mcap" in body
        assert get(url + "/?token=wrong")[0] == 401
        code, headers, _ = get(url + f"/?token={token}")
        cookie = headers["set-cookie"]
        assert code == 200 and cookie.startswith(f"twip_token={token};")
        assert "HttpOnly" in cookie and "SameSite=Strict" in cookie
        assert get(url + "/conditions", {"Cookie": f"twip_token={token}"})[0] == 200
        assert get(url + "/conditions", {"Cookie": "twip_token=nope"})[0] == 401
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=30)
    if host == "0.0.0.0":
        assert "twip-web: warning: serving" in err and "to the network" in err
    else:
        assert "warning" not in err
    assert token not in err  # never printed


def test_loopback_without_a_token_stays_open(trials: Path) -> None:
    port = free_port()
    proc = twip_web("--trials", str(trials), "--port", str(port))
    try:
        wait_up(proc, f"http://127.0.0.1:{port}/openapi.json")
        assert get(f"http://127.0.0.1:{port}/api/trials")[0] == 200
    finally:
        proc.terminate()
        proc.communicate(timeout=30)


# ----------------------------------------------------------------------------- single flight


def _server_cpu_s(pid: int) -> float:
    """CPU seconds of the server and of every process under it (its analysis workers)."""
    total = 0.0
    todo = [pid]
    while todo:
        p = todo.pop()
        try:
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
            for task in Path(f"/proc/{p}/task").iterdir():
                todo.extend(int(c) for c in (task / "children").read_text().split())
        except OSError:
            continue  # gone meanwhile
        total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return total


def first_load_cpu(folder: Path, concurrent: int) -> float:
    """CPU seconds the server (and its workers) spend on `concurrent` simultaneous first
    /api/trials, until every file is analysed."""
    import json
    import time
    from concurrent.futures import ThreadPoolExecutor

    port = free_port()
    proc = twip_web("--trials", str(folder), "--port", str(port))
    url = f"http://127.0.0.1:{port}"
    try:
        wait_up(proc, url + "/openapi.json")
        before = _server_cpu_s(proc.pid)
        with ThreadPoolExecutor(concurrent) as pool:
            codes = list(pool.map(lambda _: get(url + "/api/trials")[0], range(concurrent)))
        assert codes == [200] * concurrent
        deadline = time.monotonic() + 300
        while (s := json.loads(get(url + "/api/status")[2]))["analysed"] < s["trials"]:
            assert time.monotonic() < deadline, s
            time.sleep(0.1)
        return _server_cpu_s(proc.pid) - before
    finally:
        proc.terminate()
        proc.communicate(timeout=30)


@pytest.mark.slow
def test_twenty_concurrent_first_loads_cost_about_one(tmp_path: Path) -> None:
    cpu = {}
    for n in (1, 20):
        d = tmp_path / f"fresh{n}"
        d.mkdir()
        for i, p in enumerate(sorted(SAMPLES.glob("2026*.mcap")) * 3):
            shutil.copy(p, d / f"{i:02d}_{p.name}")
        cpu[n] = first_load_cpu(d, n)
    ratio = cpu[20] / cpu[1]
    print(f"first-load CPU: 1 request {cpu[1]:.2f} s, 20 concurrent {cpu[20]:.2f} s: {ratio:.2f}x")
    assert ratio < 3.0, cpu  # one analysis per file (it was 29x)
