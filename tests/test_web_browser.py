"""The real dashboard: `twip-web` under uvicorn, driven in headless Chromium by Playwright."""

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
    proc = subprocess.Popen(
        [sys.executable, "-m", "web.cli", "--trials", str(d), "--port", str(port)],
        env=env,
        stderr=subprocess.DEVNULL,
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            urllib.request.urlopen(url + "/api/trials", timeout=20).read()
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
        page.goto(server + "/")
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
        assert page.locator("#metrics").inner_text().count("peak_pitch_deg") == 1
        # the conditions page
        page.goto(server + "/conditions")
        assert "LQR vs PID" in page.content()
        assert page.locator("table").first.locator("tr").count() > 3
        browser.close()
