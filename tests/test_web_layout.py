"""The dashboard as people read it, in headless Chromium at a 1400 px wide window.

The real `twip-web` serves the samples and a real recording with a long note
(tests/webserver.py). Checked in the browser: a trials row is at most 40 px
tall (notes cut to one line, the full text on hover), the trial page's pitch
plot is at least 900 px wide, a tipped trial says so in words on its row and its
page, no page shows a raw field name (`pwm_loaded_increase_pct`), and the API
pages (/docs, /redoc) render their operations with every request off this
machine refused.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any
from urllib.parse import urlparse

import pytest

from analysis.labels import FIELDS

from .webserver import ARGS, CHROMIUM, LONG_NOTE, TOKEN, folder, serve, wait_analysed

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run installs it)"
    ),
]
WIDE = {"width": 1400, "height": 900}
# the table's field names people must never read: every snake_case key
RAW = re.compile(r"(?<![\w.-])(" + "|".join(k for k in FIELDS if "_" in k) + r")(?![\w-])")
TIPPED = "20260101-000000_flat_0g_pid_published_t01.mcap"


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    d = folder(tmp_path_factory.mktemp("layout"))
    with serve(d) as url:
        wait_analysed(url)  # the rows read here are the analysed ones, not "analysing…"
        yield url


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


def _page(browser: Any, server: str, console: list[str]) -> Any:
    page = browser.new_page(viewport=WIDE)
    page.on("console", lambda m: console.append(m.text))
    page.goto(server + f"/?token={TOKEN}")  # sets the cookie
    return page


def _no_raw_names(text: str, where: str) -> None:
    found = sorted(set(RAW.findall(text)))
    assert not found, f"{where} shows field names {found}"


def test_trials_rows_are_one_line_and_speak_in_words(browser: Any, server: str) -> None:
    console: list[str] = []
    page = _page(browser, server, console)
    rows = page.locator("table#trials tr:has(td)")
    n = rows.count()
    assert n >= 16
    heights = [rows.nth(i).bounding_box()["height"] for i in range(n)]
    assert max(heights) <= 40, heights
    table = page.locator("table#trials").bounding_box()
    assert table["x"] + table["width"] <= WIDE["width"], table  # no sideways scrolling
    # the long note: cut to one line, the full text on hover
    cell = page.locator("table#trials td.note", has_text="a long note")
    assert cell.get_attribute("title") == LONG_NOTE
    assert cell.evaluate("e => e.scrollWidth > e.clientWidth")  # clipped, not wrapped
    assert cell.bounding_box()["height"] <= 40
    # a tipped trial says so on its row
    tipped = page.locator(f'table#trials tr:has(td[title="{TIPPED}"])')  # the name may be cut
    for _ in range(600):  # the page reloads itself once every trial is analysed
        if re.search(r"tipped over at \d+\.\d+ s", tipped.inner_text()):
            break
        page.wait_for_timeout(100)
    assert re.search(r"tipped over at \d+\.\d+ s", tipped.inner_text())
    # human headings with units
    head = page.locator("table#trials tr").first.inner_text()
    assert "Peak pitch (°)" in head and "PWM increase with load (%)" in head
    _no_raw_names(page.inner_text("body"), "the trials list")
    assert not [m for m in console if "Content Security Policy" in m]


def test_trial_page_plots_are_wide_and_a_tipped_trial_says_so(browser: Any, server: str) -> None:
    console: list[str] = []
    page = _page(browser, server, console)
    page.goto(server + f"/trial/{TIPPED}")
    page.wait_for_selector("#plot-pitch svg")
    assert re.fullmatch(r"Not a success: tipped over at \d+\.\d+ s", page.inner_text("#outcome"))
    box = page.locator("#plot-pitch svg").bounding_box()
    assert box["width"] >= 900, box
    assert page.locator("#plot-pwm svg").bounding_box()["width"] >= 900
    metrics = page.inner_text("#metrics")
    assert "Lost frames\t0" in metrics and "Tipped over\tyes" in metrics
    _no_raw_names(page.inner_text("body"), "the tipped trial's page")
    # a recording with link health and the clock: counts read as whole numbers
    page.goto(server + "/?scenario=flat")
    page.click("table#trials a[href*='cam/']")
    page.wait_for_selector("#link")
    link = page.inner_text("#link")
    assert re.search(r"Robot reboots\t0\n", link + "\n"), link
    assert re.search(r"Lost frames\t\d+\n", link + "\n"), link
    assert ".00" not in "".join(ln for ln in link.splitlines() if "frames" in ln.lower())
    _no_raw_names(page.inner_text("body"), "a trial page with link health")
    page.goto(server + "/conditions")
    _no_raw_names(page.inner_text("body"), "the conditions page")
    assert not [m for m in console if "Content Security Policy" in m]


@pytest.mark.parametrize(("path", "operation"), [("/docs", ".opblock"), ("/redoc", "h2")])
def test_api_pages_render_with_no_network(
    browser: Any, server: str, path: str, operation: str
) -> None:
    """Every request to another host is refused: the API pages use only the app's files."""
    ctx = browser.new_context(viewport=WIDE)
    refused: list[str] = []

    def local_only(route: Any) -> None:
        if urlparse(route.request.url).hostname == "127.0.0.1":
            route.continue_()
        else:
            refused.append(route.request.url)
            route.abort("internetdisconnected")

    ctx.route("**/*", local_only)
    page = ctx.new_page()
    console: list[str] = []
    page.on("console", lambda m: console.append(m.text))
    page.goto(server + f"{path}?token={TOKEN}")
    page.wait_for_selector(operation, timeout=30_000)
    text = page.inner_text("body")
    assert "/api/trials" in text and "twip dashboard API" in (page.title() + text)
    assert "PWM increase with load" in text  # the field glossary of the API's description
    if path == "/docs":
        assert page.locator(".opblock").count() >= 5  # GET /api/trials, /api/conditions, ...
    else:
        assert page.locator("h2").count() >= 5  # one per operation
    assert refused == [], refused
    blocked = [m for m in console if "Content Security Policy" in m]
    # ReDoc's "powered by" badge names an image on its site: the CSP stops it unfetched
    blocked = [m for m in blocked if not (path == "/redoc" and "logo-mini.svg" in m)]
    assert not blocked, console
    ctx.close()


def test_static_assets_of_the_docs_are_a_fixed_list(server: str) -> None:
    import urllib.error
    import urllib.request

    auth = {"Authorization": f"Bearer {TOKEN}"}
    css = urllib.request.Request(server + "/docs/assets/swagger-ui.css", headers=auth)
    with urllib.request.urlopen(css) as ok:
        assert ok.status == 200 and ok.headers["content-type"].startswith("text/css")
        assert len(ok.read()) > 10_000
    for name in ("..%2F__init__.py", "core.py", "nothing.js"):
        req = urllib.request.Request(server + "/docs/assets/" + name, headers=auth)
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(req)
        assert e.value.code == 404, name
        e.value.close()
