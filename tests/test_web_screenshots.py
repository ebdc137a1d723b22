"""The screenshots in docs/web.md, taken from the real server in headless Chromium.

Always run (the pages must render and the PNGs be written); they land in
docs/images/ only when asked:

    TWIP_SCREENSHOTS=1 python -m pytest tests/test_web_screenshots.py -n 0

otherwise in a temporary folder. The live page's screenshot (docs/images/live.png)
is taken by the live page's own test.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from pathlib import Path

import pytest

from .conftest import ROOT
from .webserver import ARGS, CHROMIUM, TOKEN, folder, serve

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run installs it)"
    ),
]
WIDE = {"width": 1400, "height": 900}
SHOWN = "20260101-000000_speed_bump_20g_lqr_t01.mcap"  # a disturbance, its recovery marked


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    d = folder(tmp_path_factory.mktemp("shots"))
    with serve(d) as url:
        yield url


@pytest.fixture
def out(tmp_path: Path) -> Path:
    if os.environ.get("TWIP_SCREENSHOTS") == "1":
        d = ROOT / "docs" / "images"
        d.mkdir(parents=True, exist_ok=True)
        return d
    return tmp_path


def _png_size(p: Path) -> tuple[int, int]:
    head = p.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", p
    w, h = struct.unpack(">II", head[16:24])
    return int(w), int(h)


def test_screenshots_of_the_trials_list_and_a_trial_page(server: str, out: Path) -> None:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = browser.new_page(viewport=WIDE)
        page.goto(server + f"/?token={TOKEN}")
        page.wait_for_selector("table#trials")
        page.screenshot(path=str(out / "trials.png"))
        page.goto(server + f"/trial/{SHOWN}")
        page.wait_for_selector("#plot-pwm svg")
        page.screenshot(path=str(out / "trial.png"), full_page=True)
        browser.close()
    w, h = _png_size(out / "trials.png")
    assert (w, h) == (1400, 900)
    w, h = _png_size(out / "trial.png")
    assert w == 1400 and h > 900  # the whole page: facts, plots, link health, events
