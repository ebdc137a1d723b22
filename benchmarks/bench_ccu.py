"""CCU figures (docs/performance.md), beside the paper's 15 Hz (every other frame) and ~65 ms.

1. Detection + planning per 1280x720 frame on one core: rendered frames of a
   robot driving the navigation course, tracked with the ROI; baseline in the
   same run: full-frame detection on every frame (what an untracked CCU does).
2. Frame-to-command latency in the closed loop (`--port sim --camera sim`,
   the navigation mission): capture time to the command byte written.
3. A long recording at 30 fps: `twip-sim serve --camera-port` in one process,
   `twip-record --camera http://...` in another; frames recorded, frames
   dropped, recorder CPU. `BENCH_MINUTES` (default 10).
"""

from __future__ import annotations

import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ccu.planner import NAVIGATION, Planner
from ccu.vision import Detector, calibrate, robot_pose
from recorder import contract
from sim.camera import OverheadCamera, RobotView

MINUTES = float(os.environ.get("BENCH_MINUTES", "10"))


def per_frame() -> dict[str, float]:
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core
    cam = OverheadCamera(seed=0)
    frames = []
    for i in range(300):
        s = i / 300
        frames.append(
            cam.render(
                RobotView(
                    40 + 150 * s, 200 - 130 * s, -45.0 + 20 * np.sin(i / 20), 3 * np.sin(i / 7)
                )
            )[0]
        )
    det = Detector()
    calib = calibrate(det.detect(frames[0]), 244, 244)
    plan = Planner(NAVIGATION)
    hc = (640.0, 360.0, 250.0)
    ours, full = [], []
    for i, f in enumerate(frames):
        t0 = time.perf_counter()
        ms = det.track(f)
        pose = robot_pose(ms, calib, height_correction=hc, pitch_deg=1.0)
        if pose is not None and pose.x_cm is not None:
            plan.step(i / 30, pose.x_cm, pose.y_cm or 0.0, pose.heading_deg)
        ours.append((time.perf_counter() - t0) * 1e3)
        t1 = time.perf_counter()
        Detector().detect(f)
        full.append((time.perf_counter() - t1) * 1e3)
    os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))
    med, p95, fmed = (
        statistics.median(ours),
        float(np.percentile(ours, 95)),
        statistics.median(full),
    )
    print(
        f"ccu: detection + planning per 1280x720 frame on one core: median {med:.2f} ms, "
        f"p95 {p95:.2f} ms (full-frame detection every frame: median {fmed:.2f} ms); "
        f"target <= 5 ms [{'ok' if med <= 5 else 'MISSED'}]"
    )
    return {"frame_ms_median": med, "frame_ms_p95": p95, "full_frame_ms_median": fmed}


def latency() -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        mission = Path(tmp) / "m.toml"
        mission.write_text(
            "start_cm = [40.0, 200.0]\nstart_heading_deg = -90.0\n"
            "[[waypoints]]\nx_cm = 40.0\ny_cm = 150.0\n"
            "[[waypoints]]\nx_cm = 90.0\ny_cm = 150.0\n"
        )
        code = (
            "import sys, json; from pathlib import Path; from recorder.session import "
            "RecordOptions, record; r = record(RecordOptions(port='sim', camera='sim', "
            f"scenario='navigation', mission=Path({str(mission)!r}), out=Path({tmp!r}), seed=1, "
            "status=False)); c = r.participants['ccu']; print(json.dumps({'lat': "
            "list(c.latency_ms), 'proc': list(c.process_ms), 'frames': c.frames, "
            "'dropped': c.dropped}))"
        )
        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=300
        )
        d = json.loads(out.stdout.strip().splitlines()[-1])
    lat = d["lat"]
    med, p95 = statistics.median(lat), float(np.percentile(lat, 95))
    bound = 1000 / 30 + 10
    print(
        f"ccu: frame-to-command latency in the closed loop: median {med:.1f} ms, p95 "
        f"{p95:.1f} ms over {len(lat)} commands ({d['frames']} frames, {d['dropped']} dropped); "
        f"target <= {bound:.0f} ms [{'ok' if p95 <= bound else 'MISSED'}]; paper ~65 ms at 15 Hz"
    )
    return {"latency_ms_median": med, "latency_ms_p95": p95}


def cpu_of(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")


def rss_mib(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        m = re.search(r"VmRSS:\s+(\d+) kB", f.read())
    return int(m.group(1)) / 1024 if m else 0.0


def long_recording(minutes: float = MINUTES) -> dict[str, float]:
    seconds = minutes * 60
    with tempfile.TemporaryDirectory() as tmp:
        sim = subprocess.Popen(
            [sys.executable, "-m", "sim.cli", "serve", "--camera-port", "0", "--no-script"],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        assert sim.stdout is not None
        port = sim.stdout.readline().split(" on ", 1)[1].strip()
        url = sim.stdout.readline().split(" on ", 1)[1].strip()
        rec = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "recorder.cli",
                "--port",
                port,
                "--camera",
                url,
                "--out",
                tmp,
                "--quiet",
                "--duration",
                str(seconds + 5),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        time.sleep(5)
        c0, t0 = cpu_of(rec.pid), time.monotonic()
        rss = []
        while rec.poll() is None and time.monotonic() - t0 < seconds:
            time.sleep(min(10.0, seconds / 20))
            rss.append(rss_mib(rec.pid))
        c1, t1 = cpu_of(rec.pid), time.monotonic()
        _out, err = rec.communicate(timeout=60)
        sim.send_signal(signal.SIGINT)
        sim.communicate(timeout=20)
        m = re.search(r"camera: (\d+) frames processed.*?(\d+) dropped", err)
        frames, dropped = (int(m.group(1)), int(m.group(2))) if m else (0, -1)
        path = next(Path(tmp).glob("*.mcap"))
        size = path.stat().st_size / 2**20
        from analysis import load_trial

        tr = load_trial(path, {contract.TELEMETRY.name, contract.LINK_STATS.name})
        stats = tr.df(contract.LINK_STATS.name).iloc[-1]
        recorded = tr.camera_frames
    pct = 100 * (c1 - c0) / (t1 - t0)
    wall = seconds + 5
    print(
        f"ccu: {minutes:g}-minute recording at 30 fps (separate sim process, MJPEG over HTTP): "
        f"{recorded} frames recorded ({recorded / wall:.1f} fps), {dropped} dropped, "
        f"{frames} processed; telemetry {len(tr.telemetry)} frames, "
        f"{int(stats['lost_frames'])} lost; recorder CPU {pct:.0f} % of one core; "
        f"RSS {rss[0]:.0f} -> {rss[-1]:.0f} MiB; file {size:.0f} MiB "
        f"[{'ok' if dropped == 0 and pct < 100 else 'MISSED'}]"
    )
    return {
        "recorded": recorded,
        "dropped": dropped,
        "cpu_pct": pct,
        "rss_start": rss[0],
        "rss_end": rss[-1],
    }


if __name__ == "__main__":
    per_frame()
    latency()
    long_recording()
