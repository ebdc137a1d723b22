"""The clock estimate recovers offset and drift from jittery receive times."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from recorder.clock import ClockEstimator
from recorder.robot_time import RobotClock, robot_seconds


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


def test_a_backward_glitch_is_one_bad_sample_not_a_reboot() -> None:
    c = ClockEstimator()
    host0 = 1_700_000_000 * 10**9
    pubs = []
    for i in range(300):
        t_ms = 50_000 + 40 * i
        if i == 200:
            t_ms = 123  # one sample's t_ms goes back, the next ones continue from before
        pubs.append(c.observe(t_ms, host0 + i * 40_000_000 + 3_000_000))
    assert c.state().robot_reboots == 0
    assert pubs[199] <= pubs[200] <= host0 + 200 * 40_000_000 + 3_000_000  # after the last good
    # the estimate carries on: the sample after the glitch is placed on the same line
    assert abs(pubs[201] - (host0 + 201 * 40_000_000)) < 4_000_000
    assert all(b >= a for a, b in itertools.pairwise(pubs))


def test_a_boot_event_restarts_the_fit_at_once() -> None:
    c = ClockEstimator()
    host0 = 1_700_000_000 * 10**9
    for i in range(100):
        c.observe(80_000 + 40 * i, host0 + i * 40_000_000)
    c.observe(3, host0 + 100 * 40_000_000, boot=True)
    assert c.state().robot_reboots == 1
    c.observe(43, host0 + 101 * 40_000_000)
    assert c.state().robot_reboots == 1


def test_a_late_frame_is_placed_on_the_estimate_without_moving_it() -> None:
    c = ClockEstimator()
    host0 = 1_700_000_000 * 10**9
    for i in range(100):
        c.observe(10_000 + 40 * i, host0 + i * 40_000_000 + 2_000_000)
    state = c.state()
    late = c.place(10_000 + 40 * 97, host0 + 100 * 40_000_000 + 2_000_000)
    assert abs(late - (host0 + 97 * 40_000_000)) < 3_000_000  # where it was sent, not received
    assert c.state() == state


def test_robot_seconds_glitch_does_not_stretch_the_axis() -> None:
    ms = 50_000 + 40 * np.arange(500)
    host = 10**18 + 40_000_000 * np.arange(500)
    ms[250] = 7  # one sample far back
    t = robot_seconds(ms, host)
    assert t[-1] == pytest.approx((ms[-1] - ms[0]) / 1000)  # not stretched by ~50 s
    assert np.all(np.diff(t) >= 0)
    assert t[250] == pytest.approx(t[249] + 0.04)  # the bad sample is placed by host time
    assert t[251] == pytest.approx(t[249] + 0.08)
    ms2 = ms.copy()
    ms2[250] = ms[249] - 40  # a small step back, e.g. a late frame left in place
    assert robot_seconds(ms2, host)[-1] == pytest.approx((ms[-1] - ms[0]) / 1000)


def test_robot_seconds_real_reboot_is_bridged_by_host_time() -> None:
    ms = np.concatenate([50_000 + 40 * np.arange(100), 5 + 40 * np.arange(100)])
    host = 10**18 + 40_000_000 * np.arange(200)
    host[100:] += 2_000_000_000  # the reboot took 2 s of host time
    t = robot_seconds(ms, host)
    assert np.all(np.diff(t) > 0)
    assert t[100] - t[99] == pytest.approx(2.04)
    assert t[-1] == pytest.approx(99 * 0.04 + 2.04 + 99 * 0.04)
    # the wrap is not a reboot and keeps robot time
    top = (2**32 - 2_000) + 40 * np.arange(100)
    assert robot_seconds(top % 2**32, host[:100])[-1] == pytest.approx(99 * 0.04)


def test_glitches_are_not_reboots_online_or_offline_but_a_persisting_step_is() -> None:
    rng = np.random.default_rng(3)
    ms = 1_000 + 40 * np.arange(2_000)
    for i in rng.choice(2_000, 20, replace=False):
        ms[i] = rng.integers(0, ms[i])  # glitches
    ms[1_500:] -= ms[1_500] - 11  # a reboot without BOOT
    rc = RobotClock()
    for v in ms:
        rc.observe(int(v))
    assert rc.reboots == 1
    t = robot_seconds(ms, 10**18 + 40_000_000 * np.arange(2_000))
    assert np.all(np.diff(t) >= 0)
    # robot and host steps are both 40 ms: glitches and the reboot add nothing to the axis
    assert t[-1] == pytest.approx(1_999 * 0.04)
