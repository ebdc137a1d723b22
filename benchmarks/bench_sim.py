"""Simulator speed: real-time factor of one trial at 1 kHz (>= 200x) and the matrix wall time.

Baseline in the same run: the same kernel run as plain Python (numba's
`py_func`), for a short stretch, so the ratio shows what the JIT buys.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from sim import kernel as K
from sim.batch import matrix_specs, run_specs
from sim.robot import SimRobot, TrialSetup


def one_trial_rtf() -> tuple[float, float]:
    SimRobot(TrialSetup("speed_bump", "lqr", payload_g=20, seed=0)).advance_to(0.1)  # JIT warm
    r = SimRobot(TrialSetup("speed_bump", "lqr", payload_g=20, seed=1))
    t0 = time.perf_counter()
    r.advance_to(r.scenario.duration_s)
    rtf = r.scenario.duration_s / (time.perf_counter() - t0)
    # plain-Python baseline over 1 s of sim time
    jit_run = K.run
    K.run = getattr(jit_run, "py_func", jit_run)
    try:
        for name in ("physics", "firmware", "_imu", "_kalman", "ground", "_motor", "_clip"):
            f = getattr(K, name)
            setattr(K, name, getattr(f, "py_func", f))
        b = SimRobot(TrialSetup("speed_bump", "lqr", payload_g=20, seed=1))
        t1 = time.perf_counter()
        b.advance_to(1.0)
        py_rtf = 1.0 / (time.perf_counter() - t1)
    finally:
        import importlib

        importlib.reload(K)
    return rtf, py_rtf


def matrix_wall(trials: int = 5) -> tuple[float, int, float]:
    with tempfile.TemporaryDirectory() as tmp:
        specs = matrix_specs(Path(tmp), trials, 1)
        t0 = time.perf_counter()
        outs = run_specs(specs, jobs=os.cpu_count())
        wall = time.perf_counter() - t0
        size = sum(o.path.stat().st_size for o in outs)
    return wall, len(outs), size / 2**20


def main() -> dict[str, float]:
    rtf, py_rtf = one_trial_rtf()
    print(
        f"simulator: one speed-bump trial at 1 kHz runs {rtf:.0f}x real time "
        f"(plain-Python kernel: {py_rtf:.0f}x, JIT gain {rtf / py_rtf:.0f}x); target >= 200x "
        f"[{'ok' if rtf >= 200 else 'MISSED'}]"
    )
    wall, n, mib = matrix_wall()
    print(
        f"simulator: matrix of {n} trials (N = 5) in {wall:.1f} s wall on {os.cpu_count()} "
        f"cores, {mib:.1f} MiB; target <= 30 s [{'ok' if wall <= 30 else 'MISSED'}]"
    )
    return {"rtf": rtf, "py_rtf": py_rtf, "matrix_wall_s": wall}


if __name__ == "__main__":
    main()
