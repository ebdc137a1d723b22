"""The clock estimate recovers offset and drift from jittery receive times."""

from __future__ import annotations

import numpy as np

from recorder.clock import ClockEstimator


def simulate(drift: float, seconds: float, t0_ms: int = 0, reboot_at: float | None = None):
    rng = np.random.default_rng(0)
    c = ClockEstimator()
    offset = 1_700_000_000 * 10**9
    errs = []
    for i in range(int(seconds * 25)):
        true_host = offset + int(i * 40e6)
        robot_ms = t0_ms + int(i * 40 / (1 + drift))
        if reboot_at is not None and i / 25 >= reboot_at:
            robot_ms = int((i / 25 - reboot_at) * 1000 / (1 + drift))
        recv = true_host + int(rng.exponential(8e6)) + 3_000_000  # >= 3 ms latency
        est = c.observe(robot_ms % 2**32, recv)
        if i / 25 > 20:
            errs.append(abs(est - true_host) / 1e6)
    return c, np.array(errs)


def test_drift_of_half_a_percent_with_jitter_within_5_ms() -> None:
    c, errs = simulate(0.005, 120)
    assert abs(c.state().drift_ppm - 5000) < 300
    assert errs.max() < 5.0


def test_wrap_of_millis_keeps_the_estimate() -> None:
    c, errs = simulate(0.0, 60, t0_ms=2**32 - 20_000)
    assert c.state().robot_reboots == 0
    assert errs.max() < 5.0


def test_reboot_is_counted_and_estimate_restarts() -> None:
    c, errs = simulate(0.0, 80, reboot_at=40)
    assert c.state().robot_reboots == 1
    assert np.percentile(errs, 90) < 5.0
