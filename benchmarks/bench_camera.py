"""Camera storage, JPEG vs H.264, on the same simulated trial (same scenario and seed).

`twip-record --port sim --camera sim --scenario navigation --seed 7` (the
simulated overhead camera: 1280x720 at 30 fps; the CCU drives the built-in
navigation mission) is run once per codec, each as its own process for
`BENCH_SECONDS`. Per run, from the trial file and the process's own CPU time:

- camera bytes per second (the camera topic's payload over the frames' span)
  and the whole file per second;
- recorder CPU per frame: the process's CPU time over the steady window (after
  `WARMUP_S` of imports and start-up) divided by the frames captured in it.
  The process holds the simulator too (robot physics, firmware, rendering):
  the run with `--camera none` in the same benchmark is that baseline;
- the encoder thread's own CPU per frame (H.264: `/camera/stats`);
- CCU tracking rate: frames with the robot marker found / frames processed
  (`/ccu/pose` over `/ccu/markers`), and frames recorded / frames processed.

Targets (issue 15): H.264 >= 5x smaller than JPEG, CCU tracks >= 95 % of frames,
recorder under one core at 30 fps 1280x720.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from recorder import contract
from recorder.mcapscan import Scan, scan_file

SECONDS = float(os.environ.get("BENCH_SECONDS", "15"))  # the run without a camera
WARMUP_S = 3.0  # after the first frame: start-up is not the steady state
SEED = 7


def cpu_of(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")


def _count(path: Path) -> dict[str, Any]:
    """Per-topic message counts, payload bytes and log times of one trial file."""
    scan = Scan()
    n: dict[str, int] = {}
    payload: dict[str, int] = {}
    times: dict[str, list[int]] = {}
    last_stats: list[bytes] = []

    def sink(cid: int, log: int, _pub: int, data: memoryview) -> None:
        topic = scan.channels[cid].topic
        n[topic] = n.get(topic, 0) + 1
        payload[topic] = payload.get(topic, 0) + len(data)
        times.setdefault(topic, []).append(log)
        if topic == contract.CAMERA_STATS.name:
            last_stats[:] = [bytes(data)]

    scan_file(str(path), sink=sink, scan=scan)
    cam = next((t for t in contract.CAMERA_TOPICS if n.get(t)), None)
    out: dict[str, Any] = {
        "markers": n.get(contract.MARKERS.name, 0),
        "poses": n.get(contract.POSE.name, 0),
        "file_bytes": path.stat().st_size,
        "frame_times": sorted(times.get(contract.MARKERS.name, [])),
        "telemetry_times": sorted(times.get(contract.TELEMETRY.name, [])),
        "camera_frames": n.get(cam, 0) if cam else 0,
        "camera_bytes": payload.get(cam, 0) if cam else 0,
    }
    if cam is not None:
        t = times[cam]
        out["camera_span_s"] = (max(t) - min(t)) / 1e9
    if last_stats:
        out["stats"] = json.loads(last_stats[0])
    return out


def run(codec: str, camera: str = "sim") -> dict[str, Any]:
    """One recording; CPU sampled through it, then read over its steady window."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [
            *(sys.executable, "-m", "recorder.cli", "--port", "sim", "--camera", camera),
            *("--scenario", "navigation" if camera != "none" else "flat"),
            *("--seed", str(SEED), "--out", tmp, "--quiet", "--camera-codec", codec),
        ]
        if camera == "none":
            cmd += ["--duration", f"{SECONDS:g}"]  # with a camera: the whole mission
        rec = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        samples: list[tuple[int, float]] = []
        while rec.poll() is None:
            with contextlib.suppress(OSError, IndexError, ValueError):
                samples.append((time.time_ns(), cpu_of(rec.pid)))
            time.sleep(0.1)
        err = rec.stderr.read() if rec.stderr else ""
        if rec.returncode != 0:
            raise SystemExit(f"bench_camera: {' '.join(cmd)} failed:\n{err}")
        path = next(Path(tmp).glob("*.mcap"))
        r = _count(path)
    # the steady window: from WARMUP_S after the first frame (or sample) to 0.5 s before the last
    ft = r["frame_times"] or r["telemetry_times"]
    w0, w1 = ft[0] + int(WARMUP_S * 1e9), ft[-1] - 500_000_000
    if w1 <= w0:
        raise SystemExit(f"bench_camera: the {codec} trial was too short to measure")
    st = np.array([s[0] for s in samples], dtype=float)
    sc = np.array([s[1] for s in samples], dtype=float)
    r["cpu_s"] = float(np.interp(w1, st, sc) - np.interp(w0, st, sc))
    r["wall_s"] = (w1 - w0) / 1e9
    r["frames_in_window"] = sum(1 for t in r["frame_times"] if w0 <= t < w1)
    return r


def main() -> dict[str, float]:
    base = run("jpeg", camera="none")
    base_pct = 100 * base["cpu_s"] / base["wall_s"]
    print(
        f"camera: baseline, same process without a camera (simulator + recorder): "
        f"{base_pct:.0f} % of one core"
    )
    res: dict[str, dict[str, Any]] = {}
    for codec in ("jpeg", "h264"):
        r = res[codec] = run(codec)
        span = r["camera_span_s"] or 1.0
        fps = r["frames_in_window"] / r["wall_s"]
        bps = r["camera_bytes"] / max(r["camera_span_s"], 1e-9)
        cpu_pct = 100 * r["cpu_s"] / r["wall_s"]
        per_frame = 1e3 * r["cpu_s"] / max(r["frames_in_window"], 1)
        tracked = 100 * r["poses"] / max(r["markers"], 1)
        recorded = 100 * r["camera_frames"] / max(r["markers"], 1)
        r.update(bps=bps, cpu_pct=cpu_pct, per_frame_ms=per_frame, tracked=tracked, fps=fps)
        line = (
            f"camera {codec:>4}: {bps / 1e6:6.3f} MB/s of camera data "
            f"({r['camera_bytes'] / max(r['camera_frames'], 1) / 1e3:.1f} KB/frame), "
            f"file {r['file_bytes'] / 1e6 / span:.3f} MB/s; {fps:.1f} fps; "
            f"process CPU {cpu_pct:.0f} % of one core = {per_frame:.1f} ms/frame; "
            f"CCU tracked {tracked:.1f} % of {r['markers']:.0f} frames, recorded {recorded:.1f} %"
        )
        st = r.get("stats")
        if isinstance(st, dict):
            enc = st.get("encode_cpu_ms", 0.0) / max(st.get("recorded", 0), 1)
            line += f"; encoder thread {enc:.1f} ms/frame, {st.get('dropped', 0)} not recorded"
            r["encode_ms"] = enc
        print(line)
    ratio = res["jpeg"]["bps"] / max(res["h264"]["bps"], 1e-9)
    fr = {c: r["file_bytes"] / (r["camera_span_s"] or 1.0) for c, r in res.items()}
    file_ratio = fr["jpeg"] / max(fr["h264"], 1e-9)

    def ok(good: bool) -> str:
        return "[ok]" if good else "[MISSED]"

    h = res["h264"]
    print(
        f"camera: H.264 is {ratio:.1f}x smaller than JPEG in camera bytes per second "
        f"(the whole trial file: {file_ratio:.1f}x) (target >= 5x) {ok(ratio >= 5)}"
    )
    print(
        f"camera: CCU tracked {h['tracked']:.1f} % of frames with H.264 "
        f"(JPEG: {res['jpeg']['tracked']:.1f} %) (target >= 95 %) {ok(h['tracked'] >= 95)}"
    )
    print(
        f"camera: recorder {h['cpu_pct']:.0f} % of one core with H.264 at {h['fps']:.1f} fps "
        f"1280x720 (target < 100 %) {ok(h['cpu_pct'] < 100 and h['fps'] >= 29)}; "
        f"{base_pct:.0f} % of a core is the in-process simulator and recorder without a camera"
    )
    return {
        "h264_vs_jpeg_x": ratio,
        "h264_vs_jpeg_file_x": file_ratio,
        "jpeg_bytes_per_s": res["jpeg"]["bps"],
        "h264_bytes_per_s": res["h264"]["bps"],
        "jpeg_cpu_ms_per_frame": res["jpeg"]["per_frame_ms"],
        "h264_cpu_ms_per_frame": res["h264"]["per_frame_ms"],
        "h264_tracked_pct": res["h264"]["tracked"],
        "jpeg_tracked_pct": res["jpeg"]["tracked"],
        "h264_cpu_pct": res["h264"]["cpu_pct"],
        "baseline_cpu_pct": base_pct,
    }


if __name__ == "__main__":
    main()
