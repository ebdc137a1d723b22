"""Recorder CPU while recording 25 Hz telemetry from `twip-sim serve` over a pty.

Both run as separate processes for `SECONDS`; CPU comes from each process's
own rusage, and the simulator's CPU in the same run is the baseline.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time

SECONDS = float(os.environ.get("BENCH_SECONDS", "20"))


def cpu_of(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")


def main() -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        sim = subprocess.Popen(
            [sys.executable, "-m", "sim.cli", "serve", "--scenario", "flat"],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert sim.stdout is not None
        port = sim.stdout.readline().split(" on ", 1)[1].strip()
        rec = subprocess.Popen(
            [sys.executable, "-m", "recorder.cli", "--port", port, "--out", tmp, "--quiet"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        time.sleep(3.0)  # imports and start-up are not the steady state
        c0, s0, t0 = cpu_of(rec.pid), cpu_of(sim.pid), time.monotonic()
        time.sleep(SECONDS)
        c1, s1, t1 = cpu_of(rec.pid), cpu_of(sim.pid), time.monotonic()
        rec.send_signal(signal.SIGINT)
        rec.wait(timeout=20)
        sim.send_signal(signal.SIGINT)
        sim.wait(timeout=20)
    wall = t1 - t0
    rec_pct = 100 * (c1 - c0) / wall
    sim_pct = 100 * (s1 - s0) / wall
    print(
        f"recorder CPU while recording 25 Hz telemetry: {rec_pct:.1f} % of one core "
        f"over {wall:.0f} s (simulated robot in the same run: {sim_pct:.1f} %)"
    )
    return {"recorder_cpu_pct": rec_pct, "sim_cpu_pct": sim_pct}


if __name__ == "__main__":
    main()
