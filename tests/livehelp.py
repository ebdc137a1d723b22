"""What the live tests share: a real twip-web server, real recordings, a real SSE client."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from .conftest import ROOT

ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def stop(proc: subprocess.Popen[Any]) -> None:
    """Kill `proc` if it still runs, reap it and close its pipes (a failing test leaks nothing)."""
    if proc.poll() is None:
        proc.kill()
    try:
        proc.wait(timeout=30)
    finally:
        for f in (proc.stdin, proc.stdout, proc.stderr):
            if f is not None:
                f.close()


@contextmanager
def web(folder: Path, token: str | None = None) -> Iterator[str]:
    """`twip-web` serving `folder` for the block: its base URL; stopped and reaped after."""
    proc, url = start_web(folder, token)
    try:
        yield url
    finally:
        stop(proc)


@contextmanager
def recording(out: Path, *extra: str) -> Iterator[subprocess.Popen[str]]:
    """`start_recording` for the block; the recorder is stopped and reaped after."""
    proc = start_recording(out, *extra)
    try:
        yield proc
    finally:
        stop(proc)


def start_web(folder: Path, token: str | None = None) -> tuple[subprocess.Popen[bytes], str]:
    """`twip-web` on a free port, answering; (process, base URL)."""
    port = free_port()
    auth = ["--token", token] if token else []
    cmd = [sys.executable, "-m", "web.cli", "--trials", str(folder), "--port", str(port), *auth]
    proc = subprocess.Popen(cmd, env=ENV, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    deadline = time.monotonic() + 90
    try:
        while time.monotonic() < deadline:
            assert proc.poll() is None, "twip-web exited at start"
            try:
                req = urllib.request.Request(url + "/api/trials", headers=headers)
                with urllib.request.urlopen(req, timeout=60):
                    return proc, url
            except OSError:
                time.sleep(0.2)
        raise AssertionError("twip-web did not start")
    except BaseException:
        stop(proc)
        raise


def start_recording(out: Path, *extra: str) -> subprocess.Popen[str]:
    """`twip-record --port sim --scenario speed_bump --camera sim` into `out`."""
    cmd = [sys.executable, "-m", "recorder.cli", "--port", "sim", "--scenario", "speed_bump"]
    cmd += ["--camera", "sim", "--out", str(out), "--quiet", "--seed", "3", *extra]
    return subprocess.Popen(cmd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for_new_file(out: Path, proc: subprocess.Popen[str], timeout_s: float = 120) -> Path:
    """The trial file the recording creates (it appears once the simulator is up)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = sorted(out.glob("*.mcap"))
        if found:
            return found[-1]
        if proc.poll() is not None:
            raise AssertionError(f"twip-record exited early: {proc.communicate()[1]}")
        time.sleep(0.05)
    raise AssertionError("no trial file appeared")


def sse(url: str, headers: dict[str, str] | None = None) -> Iterator[tuple[str, Any, int]]:
    """(event, data, arrival time ns) of a Server-Sent Events stream, until it ends."""
    req = urllib.request.Request(url, headers={"Accept": "text/event-stream", **(headers or {})})
    with urllib.request.urlopen(req, timeout=60) as r:
        assert r.headers["content-type"].startswith("text/event-stream")
        event, data = "message", []
        for raw in r:
            line = raw.decode().rstrip("\n")
            if line == "":
                if data:
                    yield event, json.loads("\n".join(data)), time.time_ns()
                event, data = "message", []
            elif line.startswith("event: "):
                event = line[7:]
            elif line.startswith("data: "):
                data.append(line[6:])
