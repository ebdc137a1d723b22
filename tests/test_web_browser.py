"""The real dashboard: `twip-web` under uvicorn, driven in headless Chromium by Playwright.

The server runs with a token, so the browser gets in by the cookie set from
`?token=`, and every page runs under the Content-Security-Policy: a violation
(an inline script, say) would show in the console and fail the test.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import time
import urllib.request
from collections.abc import Iterator

import pytest

from .conftest import SAMPLES

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run installs it)"
    ),
]
TOKEN = "browser-test-token"
ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    from .conftest import ROOT

    d = tmp_path_factory.mktemp("web")
    for p in SAMPLES.glob("*.mcap"):
        shutil.copy(p, d / p.name)
    port = free_port()
    import os
    import sys

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    record_cmd = [sys.executable, "-m", "recorder.cli", "--port", "sim", "--camera", "sim"]
    auth_args = ["--token", TOKEN]
    cam = subprocess.run(  # a short recording with camera frames, for the slider
        [*record_cmd, "--duration", "2", "--out", str(d / "cam"), "--seed", "2"],
        env=env,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert cam.returncode == 0, cam.stderr
    proc = subprocess.Popen(
        [sys.executable, "-m", "web.cli", "--trials", str(d), "--port", str(port), *auth_args],
        env=env,
        stderr=subprocess.DEVNULL,
    )
    url = f"http://127.0.0.1:{port}"
    auth = {"Authorization": f"Bearer {TOKEN}"}
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            req = urllib.request.Request(url + "/api/trials", headers=auth)
            urllib.request.urlopen(req, timeout=60).read()
            break
        except OSError:
            time.sleep(0.2)
    else:
        proc.kill()
        raise AssertionError("twip-web did not start")
    yield url
    proc.terminate()
    proc.wait(timeout=10)


def test_pages_render_and_filtering_works(server: str) -> None:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = browser.new_page()
        console: list[str] = []
        page.on("console", lambda m: console.append(m.text))
        refused = page.goto(server + "/")
        assert refused is not None and refused.status == 401  # no token, no cookie
        page.goto(server + f"/?token={TOKEN}")  # sets the cookie
        rows = page.locator("table#trials tr")
        total = rows.count() - 1
        assert total >= 10
        assert "of" in page.inner_text("#count")
        page.select_option("#f-controller", "pid")
        page.click("#apply")
        page.wait_for_url("**controller=pid**")
        pid_rows = page.locator("table#trials tr").count() - 1
        assert 0 < pid_rows < total
        cells = page.locator("table#trials tr td:nth-child(4)").all_inner_texts()
        assert set(cells) == {"pid"}
        # a trial page with its plots
        page.click("table#trials tr:nth-child(2) td a")
        page.wait_for_selector("#plot-pitch svg")
        assert page.locator("#plot-pwm svg").count() == 1
        assert page.locator("table#events tr").count() > 2
        assert page.locator("#metrics").inner_text().count("Peak pitch (°)") == 1
        # the conditions page
        page.goto(server + "/conditions")
        assert "LQR vs PID" in page.content()
        assert page.locator("table").first.locator("tr").count() > 3
        # the camera slider: its script is a file the CSP allows
        page.goto(server + "/?scenario=flat")
        page.click("table#trials a[href*='cam/']")
        page.wait_for_selector("#frame-t")
        # the slider's script is deferred: it listens only once the document has loaded
        page.wait_for_load_state("load")
        page.fill("#frame-t", "1.5")
        # (no wait_for_function: its string predicate is an eval, which the CSP refuses)
        with page.expect_response(lambda r: r.url.endswith("/frame?t=1.5")) as frame:
            page.dispatch_event("#frame-t", "change")
        assert frame.value.status == 200
        assert frame.value.headers["content-type"] == "image/jpeg"
        assert page.inner_text("#frame-label") == "1.5 s"
        browser.close()
    csp = [m for m in console if "Content Security Policy" in m]
    assert not csp, csp
