"""Reliability figures: data lost on kill -9, reconnect time after a link drop, clock error.

Real processes: `twip-sim serve` on a pty behind a symlink and `twip-record`.
- kill -9 after 5 s, `TRIALS` times: loss = kill time - last telemetry receive
  time in the unfinished file.
- link drop: the simulator is stopped, a new one bound at the same path 1 s
  later; reconnect time = first telemetry after the new robot is up.
- clock: the estimator on 10 minutes of 25 Hz samples from a robot clock
  drifting 0.5 % with exponential receive jitter (mean 8 ms, >= 3 ms).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from analysis import load_trial
from recorder.clock import ClockEstimator

TRIALS = int(os.environ.get("BENCH_TRIALS", "3"))
PY = sys.executable


def start_sim(*args: str) -> tuple[subprocess.Popen[str], str]:
    p = subprocess.Popen(
        [PY, "-m", "sim.cli", "serve", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    assert p.stdout is not None
    return p, p.stdout.readline().split(" on ", 1)[1].strip()


def stop(p: subprocess.Popen[str]) -> None:
    p.send_signal(signal.SIGINT)
    p.communicate(timeout=15)


def wait_file(d: Path) -> Path:
    for _ in range(300):
        f = list(d.glob("*.mcap"))
        if f and f[0].stat().st_size > 2000:
            return f[0]
        time.sleep(0.05)
    raise RuntimeError("no file")


def kill9() -> list[float]:
    losses = []
    for _ in range(TRIALS):
        with tempfile.TemporaryDirectory() as tmp:
            sim, port = start_sim()
            rec = subprocess.Popen(
                [PY, "-m", "recorder.cli", "--port", port, "--out", tmp],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            wait_file(Path(tmp))
            time.sleep(5.0 + np.random.default_rng().uniform(0, 0.5))
            t_kill = time.time_ns()
            os.kill(rec.pid, signal.SIGKILL)
            rec.wait()
            stop(sim)
            tr = load_trial(next(Path(tmp).glob("*.mcap")))
            losses.append((t_kill - int(tr.telemetry["log_time_ns"].max())) / 1e9)
    return losses


def reconnect() -> float:
    with tempfile.TemporaryDirectory() as tmp:
        link = Path(tmp) / "rfcomm0"
        out = Path(tmp) / "t"
        sim, _ = start_sim("--link", str(link))
        rec = subprocess.Popen(
            [PY, "-m", "recorder.cli", "--port", str(link), "--out", str(out)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        wait_file(out)
        time.sleep(2)
        stop(sim)
        time.sleep(1.0)
        sim2, _ = start_sim("--link", str(link))
        up = time.time_ns()
        time.sleep(3)
        rec.send_signal(signal.SIGINT)
        rec.wait(timeout=20)
        stop(sim2)
        tr = load_trial(next(out.glob("*.mcap")))
        log = tr.telemetry["log_time_ns"].to_numpy()
        return float((log[log > up].min() - up) / 1e9)


def clock_error() -> tuple[float, float]:
    rng = np.random.default_rng(7)
    c = ClockEstimator()
    errs = []
    for i in range(600 * 25):
        true_host = 1_700_000_000 * 10**9 + int(i * 40e6)
        robot_ms = int(i * 40 / 1.005)
        recv = true_host + 3_000_000 + int(rng.exponential(8e6))
        est = c.observe(robot_ms, recv)
        if i > 25 * 20:
            errs.append(abs(est - true_host) / 1e6)
    e = np.array(errs)
    return float(np.percentile(e, 50)), float(e.max())


def main() -> dict[str, float]:
    losses = kill9()
    rc = reconnect()
    med, mx = clock_error()
    print(
        f"reliability: kill -9 lost {', '.join(f'{x:.2f}' for x in losses)} s of telemetry "
        f"(max {max(losses):.2f} s; target <= 1 s) [{'ok' if max(losses) <= 1 else 'MISSED'}]"
    )
    print(
        f"reliability: reconnect {rc * 1000:.0f} ms after the new device appeared at the "
        f"same path (symlink re-bound)"
    )
    print(
        f"reliability: clock estimate, 0.5 % drift + jitter, after 20 s: median error "
        f"{med:.2f} ms, max {mx:.2f} ms (target 5 ms) [{'ok' if mx <= 5 else 'MISSED'}]"
    )
    return {"kill9_max_s": max(losses), "reconnect_s": rc, "clock_max_ms": mx}


if __name__ == "__main__":
    main()
