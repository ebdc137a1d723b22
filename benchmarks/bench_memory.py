"""Memory over a 1-hour recording with the camera at 30 fps, accelerated.

The recorder's own pipeline (decoder, clock, trial writer, the CCU's per-frame
detection, planning and recording) is fed one hour of synthetic input as fast
as it goes: 108,000 rendered 1280x720 frames (cycled from a set of 60) and
90,000 telemetry frames, with host times advancing as they would live. The
file goes to a counting sink, not the disk (7 GB). RSS is sampled as it runs;
the baseline is the RSS after the first simulated minute.
"""

from __future__ import annotations

import os
import re
import time

from ccu.camera import FrameItem, FrameSource
from ccu.planner import NAVIGATION
from ccu.runner import Ccu
from recorder.core import TrialRecorder
from recorder.protocol import Decoder, encode_telemetry
from recorder.writer import TrialWriter
from sim.camera import OverheadCamera, RobotView

HOURS = float(os.environ.get("BENCH_HOURS", "1"))


class CountingSink:
    def __init__(self) -> None:
        self.n = 0

    def write(self, b: bytes) -> int:
        self.n += len(b)
        return len(b)

    def tell(self) -> int:
        return self.n

    def flush(self) -> None:
        pass


def rss_mib() -> float:
    with open("/proc/self/status") as f:
        m = re.search(r"VmRSS:\s+(\d+) kB", f.read())
    return int(m.group(1)) / 1024 if m else 0.0


def main() -> dict[str, float]:
    cam = OverheadCamera(seed=0)
    frames = []
    for i in range(60):
        img, _ = cam.render(RobotView(60 + i, 150 - i, -45.0, 2.0))
        frames.append((img, cam.encode(img)))
    sink = CountingSink()
    writer = TrialWriter("bench.mcap", stream=sink)  # type: ignore[arg-type]
    rec = TrialRecorder(writer, Decoder())
    ccu = Ccu(FrameSource(), rec, lambda c: True, mission=NAVIGATION, clock=lambda: t_host / 1e9)
    t0_ns = 1_800_000_000 * 10**9
    n_frames = int(HOURS * 3600 * 30)
    samples = []
    baseline = None
    wall0 = time.perf_counter()
    t_host = t0_ns
    tel_i = 0
    for i in range(n_frames):
        t_host = t0_ns + int(i * 1e9 / 30)
        while tel_i * 40_000_000 <= t_host - t0_ns:  # 25 Hz telemetry
            rec.feed(
                encode_telemetry(tel_i * 40, tel_i % 256, 1.0, 20, 21), t0_ns + tel_i * 40_000_000
            )
            tel_i += 1
        img, jpeg = frames[i % len(frames)]
        ccu.process(FrameItem(t_host, i, image=img, jpeg=jpeg))
        if i == 30 * 60:
            baseline = rss_mib()
        if i % (30 * 300) == 0:
            samples.append((i / 30 / 60, rss_mib()))
    wall = time.perf_counter() - wall0
    writer.close()
    end = rss_mib()
    assert baseline is not None
    growth = end - baseline
    print(
        f"memory: {HOURS:g} h at 30 fps ({n_frames} frames, {tel_i} telemetry frames, "
        f"{sink.n / 2**30:.1f} GiB written) in {wall:.0f} s wall: RSS {baseline:.0f} MiB after "
        f"1 min, {end:.0f} MiB at the end ({growth:+.1f} MiB); samples (min, MiB): "
        + ", ".join(f"{m:.0f}:{r:.0f}" for m, r in samples)
    )
    return {"rss_start": baseline, "rss_end": end, "growth": growth}


if __name__ == "__main__":
    main()
