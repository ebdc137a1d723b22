"""Dashboard: 1,000 trials listed in <= 300 ms once analysed (docs/performance.md).

1,000 real trial files (copies of the sample logs under distinct names) in a
folder; the first request analyses them all into the SQLite cache; then the
JSON list and the HTML trials page are timed through the real uvicorn server.
Baseline in the same run: the first (analysing) request.

Then the single flight (docs/web.md): the server's CPU time (utime + stime
from /proc) for 20 concurrent first requests on a fresh folder, against one
request on another fresh folder of the same files. One analysis per file makes
the ratio about 1 (it was 29 before).
"""

from __future__ import annotations

import os
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
N = 1000


def wait_until_up(proc: subprocess.Popen[bytes], url: str, timeout_s: float = 60) -> None:
    """Wait for the server to answer; fail clearly if it exits or never does."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"bench_web: twip-web exited with {proc.returncode} at start")
        try:
            urllib.request.urlopen(url + "/openapi.json", timeout=5).read()
            return
        except OSError:
            time.sleep(0.1)
    raise SystemExit(f"bench_web: twip-web did not answer within {timeout_s:.0f} s")


def server_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def trial_folder(d: Path, n: int) -> None:
    """`n` distinct trials: copies of the samples, each given a trial_id of its own
    (the samples' ids are replaced by ids of the same length, so no offset moves);
    plain copies would be one trial each, counted once by the dashboard."""
    samples = sorted((ROOT / "sample_logs").glob("2026*.mcap"))
    for i in range(n):
        src = samples[i % len(samples)]
        data = src.read_bytes()
        old = re.search(rb"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}", data)
        assert old is not None, f"{src}: no trial_id"
        new = str(uuid.uuid5(uuid.NAMESPACE_URL, f"bench-web/{i}")).encode()
        (d / f"{i:04d}_{src.name}").write_bytes(data.replace(old.group(), new))


def start_server(d: Path) -> tuple[subprocess.Popen[bytes], str]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen(
        [sys.executable, "-m", "web.cli", "--trials", str(d), "--port", str(port)],
        stderr=subprocess.DEVNULL,
        cwd=ROOT,
    )
    return proc, f"http://127.0.0.1:{port}"


def first_load_cpu(files: int, concurrent: int) -> float:
    """Server CPU seconds for `concurrent` simultaneous first /api/trials on a fresh folder."""
    from concurrent.futures import ThreadPoolExecutor

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        trial_folder(d, files)
        proc, url = start_server(d)
        try:
            wait_until_up(proc, url)
            before = server_cpu_s(proc.pid)
            with ThreadPoolExecutor(concurrent) as pool:
                list(
                    pool.map(
                        lambda _: urllib.request.urlopen(url + "/api/trials", timeout=600).read(),
                        range(concurrent),
                    )
                )
            return server_cpu_s(proc.pid) - before
        finally:
            proc.terminate()
            proc.wait(timeout=10)


def single_flight(files: int = 100) -> dict[str, float]:
    one, twenty = first_load_cpu(files, 1), first_load_cpu(files, 20)
    print(
        f"web: {files} new trials: server CPU for 1 first request {one:.2f} s, "
        f"20 concurrent {twenty:.2f} s: {twenty / one:.2f}x "
        f"[{'ok' if twenty / one < 2 else 'MISSED'}]"
    )
    return {"cpu_1_s": one, "cpu_20_s": twenty, "cpu_ratio": twenty / one}


def main() -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        trial_folder(d, N)
        proc, url = start_server(d)
        try:
            wait_until_up(proc, url)
            t0 = time.perf_counter()
            urllib.request.urlopen(url + "/api/trials", timeout=600).read()
            first = time.perf_counter() - t0
            api, html = [], []
            for _ in range(10):
                t1 = time.perf_counter()
                body = urllib.request.urlopen(url + "/api/trials", timeout=60).read()
                api.append(time.perf_counter() - t1)
                t2 = time.perf_counter()
                urllib.request.urlopen(url + "/", timeout=60).read()
                html.append(time.perf_counter() - t2)
        finally:
            proc.terminate()
            proc.wait(timeout=10)
    a, h = statistics.median(api) * 1e3, statistics.median(html) * 1e3
    print(
        f"web: {N} trials: first request (analyses all) {first:.1f} s; then /api/trials "
        f"median {a:.0f} ms ({len(body) / 1e6:.1f} MB), trials page median {h:.0f} ms; "
        f"target <= 300 ms [{'ok' if max(a, h) <= 300 else 'MISSED'}]"
    )
    return {"first_s": first, "api_ms": a, "html_ms": h, **single_flight()}


if __name__ == "__main__":
    if sys.argv[1:] == ["--single-flight"]:
        single_flight()
    else:
        main()
