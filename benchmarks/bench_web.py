"""Dashboard: 1,000 trials listed in <= 300 ms once analysed (docs/performance.md).

1,000 real trial files (copies of the sample logs under distinct names) in a
folder; the first request analyses them all into the SQLite cache; then the
JSON list and the HTML trials page are timed through the real uvicorn server.
Baseline in the same run: the first (analysing) request.
"""

from __future__ import annotations

import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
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


def main() -> dict[str, float]:
    samples = sorted((ROOT / "sample_logs").glob("2026*.mcap"))
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        for i in range(N):
            src = samples[i % len(samples)]
            shutil.copy(src, d / f"{i:04d}_{src.name}")
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        proc = subprocess.Popen(
            [sys.executable, "-m", "web.cli", "--trials", str(d), "--port", str(port)],
            stderr=subprocess.DEVNULL,
            cwd=ROOT,
        )
        url = f"http://127.0.0.1:{port}"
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
    return {"first_s": first, "api_ms": a, "html_ms": h}


if __name__ == "__main__":
    main()
