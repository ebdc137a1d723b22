"""Run every benchmark and print its figures (on demand; not part of the test run)."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_camera
import bench_ccu
import bench_decoder
import bench_hostile
import bench_live
import bench_load
import bench_memory
import bench_recorder_cpu
import bench_report
import bench_sim
import bench_web

if __name__ == "__main__":
    for mod in (
        bench_decoder,
        bench_sim,
        bench_report,
        bench_load,
        bench_recorder_cpu,
        bench_web,
        bench_memory,
        bench_hostile,
        bench_camera,
        bench_live,
    ):
        mod.main()
    bench_ccu.per_frame()
    bench_ccu.latency()
    bench_ccu.long_recording()
