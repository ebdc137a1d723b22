"""Live trials: `/api/live/{file}` samples per second and the lag from log_time to arrival.

`twip-record --port sim --scenario speed_bump --camera sim` writes into a folder
that a real `twip-web` serves; an SSE client reads `/api/live/{file}` from the
moment the file appears until `finished`, and notes when each telemetry sample
arrives. Lag = arrival (host clock) - the sample's log_time (the same host clock).
Target (docs/performance.md): >= 10 samples/s, median lag <= 1 s.

Baseline in the same run: a `McapTail` polling the file every 10 ms in this
process, which sees each sample when its chunk reaches the disk; its lag is
what the writer's chunking costs (a chunk closed at least every 0.5 s), and
the difference is what the server's polling and the HTTP stream add. Also
printed: the longest gap between two chunks the baseline saw.

Then `twip-record --foxglove PORT` (same trial, no dashboard): a client of the
protocol subscribed to /robot/telemetry, its messages per second and lag.
"""

from __future__ import annotations

import itertools
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from recorder import contract  # noqa: E402
from recorder.tail import McapTail  # noqa: E402

ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _sse_lags(url: str, out: dict[str, Any]) -> None:
    lags: list[float] = []
    arrivals: list[int] = []
    with urllib.request.urlopen(url, timeout=120) as r:
        event = ""
        for raw in r:
            line = raw.decode().rstrip("\n")
            if line.startswith("event: "):
                event = line[7:]
            elif line.startswith("data: ") and event == "telemetry":
                now = time.time_ns()
                for s in json.loads(line[6:]):
                    lags.append((now - s["log_time"]) / 1e9)
                    arrivals.append(now)
            elif line.startswith("data: ") and event == "finished":
                break
    out["lags"], out["arrivals"] = lags, arrivals


def _tail_lags(path: Path, out: dict[str, Any]) -> None:
    lags: list[float] = []
    chunk_times: list[int] = []
    with McapTail(path, want=lambda t: t == contract.TELEMETRY.name) as tail:
        while not tail.finished:
            msgs = tail.poll()
            now = time.time_ns()
            if msgs:
                chunk_times.append(now)
            lags += [(now - m.log_time) / 1e9 for m in msgs]
            time.sleep(0.01)
    gaps = [(b - a) / 1e9 for a, b in itertools.pairwise(chunk_times)]
    out["lags"], out["max_gap_s"] = lags, max(gaps, default=0.0)


def _foxglove(tmp: str) -> tuple[int, float, float, float]:
    """(messages, per second, median lag s, 95th lag s) of a Foxglove client."""
    from websockets.sync.client import connect

    port = _port()
    cmd = [sys.executable, "-m", "recorder.cli", "--port", "sim", "--scenario", "speed_bump"]
    cmd += ["--out", tmp, "--quiet", "--seed", "1", "--foxglove", str(port)]
    rec = subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while True:
        try:
            ws = connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"])
            break
        except OSError:
            if time.monotonic() > deadline or rec.poll() is not None:
                raise SystemExit("bench_live: the Foxglove server never answered") from None
            time.sleep(0.05)
    lags: list[float] = []
    arrivals: list[int] = []
    with ws:
        subscribed = False
        while True:
            try:
                m = ws.recv(timeout=30)
            except Exception:  # closed at the end of the trial
                break
            now = time.time_ns()
            if isinstance(m, str):
                d = json.loads(m)
                for c in d.get("channels", []):
                    if c["topic"] == contract.TELEMETRY.name and not subscribed:
                        sub = [{"id": 1, "channelId": c["id"]}]
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": sub}))
                        subscribed = True
            elif m[0] == 1:
                lags.append((now - int.from_bytes(m[5:13], "little")) / 1e9)
                arrivals.append(now)
    rec.wait(timeout=60)
    rate = len(lags) / ((arrivals[-1] - arrivals[0]) / 1e9)
    return len(lags), rate, statistics.median(lags), _p95(lags)


def _p95(xs: list[float]) -> float:
    return sorted(xs)[int(0.95 * (len(xs) - 1))]


def main() -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        port = _port()
        web = subprocess.Popen(
            [sys.executable, "-m", "web.cli", "--trials", tmp, "--port", str(port)],
            env=ENV,
            stderr=subprocess.DEVNULL,
        )
        base = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 60
        while True:
            try:
                urllib.request.urlopen(base + "/openapi.json", timeout=10).read()
                break
            except OSError:
                if time.monotonic() > deadline or web.poll() is not None:
                    raise SystemExit("bench_live: twip-web did not start") from None
                time.sleep(0.1)
        cmd = [sys.executable, "-m", "recorder.cli", "--port", "sim", "--scenario", "speed_bump"]
        cmd += ["--camera", "sim", "--out", tmp, "--quiet", "--seed", "1"]
        rec = subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        while not (found := sorted(d.glob("*.mcap"))):
            if rec.poll() is not None:
                raise SystemExit("bench_live: twip-record exited before its file appeared")
            time.sleep(0.02)
        path = found[0]
        sse_out: dict[str, Any] = {}
        tail_out: dict[str, Any] = {}
        threads = [
            threading.Thread(target=_sse_lags, args=(f"{base}/api/live/{path.name}", sse_out)),
            threading.Thread(target=_tail_lags, args=(path, tail_out)),
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=180)
        rec.wait(timeout=60)
        web.terminate()
        web.wait(timeout=10)
    lags, arrivals = sse_out["lags"], sse_out["arrivals"]
    rate = len(lags) / ((arrivals[-1] - arrivals[0]) / 1e9)
    med, p95 = statistics.median(lags), _p95(lags)
    b_med, b_p95 = statistics.median(tail_out["lags"]), _p95(tail_out["lags"])
    ok = "[ok]" if rate >= 10 and med <= 1.0 else "[MISSED]"
    print(
        f"live SSE: {len(lags)} telemetry samples at {rate:.1f} samples/s (target >= 10); "
        f"lag log_time -> arrival median {med:.3f} s, 95th {p95:.3f} s, max {max(lags):.3f} s "
        f"(target median <= 1 s) {ok}; baseline, the file tailed in process every 10 ms: "
        f"median {b_med:.3f} s, 95th {b_p95:.3f} s, longest gap between chunks "
        f"{tail_out['max_gap_s']:.3f} s"
    )
    with tempfile.TemporaryDirectory() as tmp:
        n, f_rate, f_med, f_p95 = _foxglove(tmp)
    ok = "[ok]" if f_rate >= 10 else "[MISSED]"
    print(
        f"Foxglove live: {n} telemetry messages at {f_rate:.1f} messages/s (target >= 10) {ok}; "
        f"lag log_time -> arrival median {f_med:.3f} s, 95th {f_p95:.3f} s"
    )
    return {
        "foxglove_messages_per_s": f_rate,
        "foxglove_lag_median_s": f_med,
        "live_samples_per_s": rate,
        "live_lag_median_s": med,
        "live_lag_p95_s": p95,
        "tail_lag_median_s": b_med,
        "tail_lag_p95_s": b_p95,
    }


if __name__ == "__main__":
    main()
