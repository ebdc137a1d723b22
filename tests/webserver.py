"""A real `twip-web` over a real folder, for the browser tests (Playwright + Debian's chromium).

`folder(d)` fills `d` with the sample trials and two short simulated recordings
made by the real `twip-record`: one with camera frames and a long note, one on
the speed bump; `serve(d)` starts `twip-web` on a free port with a token and
waits until it answers; `wait_analysed(url)` waits until the background indexer
has analysed every trial (`/api/status`), for tests that read the analysed rows.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from .conftest import ROOT, SAMPLES

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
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
LONG_NOTE = (
    "a long note that would wrap its row over several lines: battery at 7.9 V, the left "
    "wheel's tyre replaced this morning, floor mopped, camera refocused, operator new to the "
    "rig, two false starts before this one, room at 23 °C, the end of the note is HERE"
)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def record(d: Path, *args: str) -> None:
    """A short simulated trial into `d`, by the real recorder."""
    cmd = [sys.executable, "-m", "recorder.cli", "--port", "sim", "--out", str(d), *args]
    r = subprocess.run(cmd, env=env(), capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr


def folder(d: Path) -> Path:
    for p in SAMPLES.glob("*.mcap"):
        shutil.copy(p, d / p.name)
    record(d / "cam", "--camera", "sim", "--duration", "2", "--seed", "2", "--note", LONG_NOTE)
    return d


@contextmanager
def serve(d: Path) -> Iterator[str]:
    port = free_port()
    cmd = [sys.executable, "-m", "web.cli", "--trials", str(d), "--port", str(port)]
    proc = subprocess.Popen([*cmd, "--token", TOKEN], env=env(), stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    auth = {"Authorization": f"Bearer {TOKEN}"}
    deadline = time.monotonic() + 120
    try:
        while True:
            try:
                req = urllib.request.Request(url + "/api/trials", headers=auth)
                urllib.request.urlopen(req, timeout=120).read()
                break
            except OSError:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise AssertionError("twip-web did not start") from None
                time.sleep(0.2)
        yield url
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def wait_analysed(url: str, timeout_s: float = 120) -> dict[str, int]:
    """Wait until `/api/status` says every trial is analysed (no "analysing…" row left)."""
    req = urllib.request.Request(url + "/api/status", headers={"Authorization": f"Bearer {TOKEN}"})
    deadline = time.monotonic() + timeout_s
    while True:
        with urllib.request.urlopen(req, timeout=60) as r:
            status: dict[str, int] = json.loads(r.read())
        if status["trials"] > 0 and status["analysed"] == status["trials"]:
            return status
        assert time.monotonic() < deadline, f"the indexer did not finish: {status}"
        time.sleep(0.1)
