"""The simulated robot: the physics says what it must, and a seed is a trial."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sim import kernel as K
from sim.ground import bump_path, first_contact_slope_deg
from sim.lqr import closed_loop_poles, design_lqr, linear_model
from sim.params import PUBLISHED_K, RobotParams
from sim.robot import SimRobot, TrialSetup


def truth(r: SimRobot) -> dict[str, np.ndarray]:
    tr = r.pop_truth()
    return {k: np.array([d[k] for d in tr]) for k in tr[0]}


def test_linear_model_matches_the_reference_physics() -> None:
    m = linear_model(RobotParams())
    unstable = max(m.open_loop_poles().real)
    assert 8 < unstable < 12  # torque-driven model with back-EMF: ~10 rad/s (docs/simulator.md 5)
    d = design_lqr(RobotParams())
    assert np.all(d.closed_loop_poles.real < 0)
    # docs/simulator.md: K ~ [-27.0, -23.7, -31.0, -2.84] for Q = diag(1000, 300, 300, 3), R = 1
    np.testing.assert_allclose(d.k[0], [-27.0, -23.7, -31.0, -2.84], rtol=0.06)


def test_published_gains_are_unstable_as_published() -> None:
    assert max(closed_loop_poles(RobotParams(), PUBLISHED_K).real) > 0


def test_bump_geometry() -> None:
    assert first_contact_slope_deg(0.021) == pytest.approx(24.8, abs=0.1)
    path = bump_path(0.3, 0.021)
    assert math.degrees(path.gamma.max()) == pytest.approx(24.8, abs=3.5)  # 1 mm smoothing
    assert path.contact_s < 0.3


def test_designed_lqr_balances_in_place() -> None:
    r = SimRobot(TrialSetup("flat", "lqr", seed=3, script=False))
    r.advance_to(10.0)
    tr = truth(r)
    assert not r.tipped
    late = tr["t_s"] > 5
    assert np.abs(tr["pitch_deg"][late]).max() < 1.5
    assert np.abs(tr["x_m"][late]).max() < 0.05


def test_seeded_trial_is_bit_for_bit_reproducible() -> None:
    a = SimRobot(TrialSetup("speed_bump", "lqr", payload_g=20, seed=11))
    b = SimRobot(TrialSetup("speed_bump", "lqr", payload_g=20, seed=11))
    a.advance_to(6.0)
    b.advance_to(6.0)
    assert np.array_equal(a.x, b.x)
    assert [e.data for e in a.pop_output(9)] == [e.data for e in b.pop_output(9)]
    c = SimRobot(TrialSetup("speed_bump", "lqr", payload_g=20, seed=12))
    c.advance_to(6.0)
    assert not np.array_equal(a.x, c.x)


def test_lqr_crosses_the_bump_with_20g_and_recovers() -> None:
    r = SimRobot(TrialSetup("speed_bump", "lqr", payload_g=20, seed=5))
    r.advance_to(r.scenario.duration_s)
    tr = truth(r)
    contact = r.x[K.EV_CONTACT]
    assert contact > 0 and not r.tipped
    after = tr["t_s"] > contact
    peak = np.abs(tr["pitch_deg"][after]).max()
    assert 10 <= peak <= 20
    assert tr["x_m"][-1] > r.scenario.bump_x + 0.1  # it got over
    assert np.abs(tr["pitch_deg"][tr["t_s"] > tr["t_s"][-1] - 1]).max() < 3  # and settled


def test_published_pid_falls() -> None:
    # raw accelerometer pitch cannot see the lean while accelerating (docs/simulator.md 9)
    r = SimRobot(TrialSetup("flat", "pid_published", seed=1))
    r.advance_to(5.0)
    assert r.tipped


def test_a_forward_push_is_answered_by_driving_forward() -> None:
    r = SimRobot(TrialSetup("flat", "lqr", seed=2, script=False, vary=False))
    r.advance_to(2.0)
    r.x[K.THD] += math.radians(30)  # a shove that pitches it forward
    r.advance_to(2.05)
    assert r.x[K.PWM_L] > 0 and r.x[K.PWM_R] > 0
    r.advance_to(4.0)
    assert not r.tipped


def test_with_motors_off_the_robot_falls() -> None:
    r = SimRobot(TrialSetup("flat", "lqr", seed=2, script=False))
    r.p[K.P_MOTORS_ON] = 0.0
    r.x[K.TH] = math.radians(1.0)
    r.advance_to(3.0)
    assert abs(math.degrees(r.x[K.TH])) > 45
    assert r.tipped


def test_telemetry_fits_the_9600_baud_link() -> None:
    r = SimRobot(TrialSetup("flat", "lqr", seed=1))
    r.advance_to(10.0)
    out = r.pop_output(11.0)
    n_bytes = sum(len(e.data) for e in out)
    assert n_bytes / 10.0 < 960
    assert 24 * 10 <= r.telemetry_sent <= 25 * 10 + 1
    # the last byte of each frame leaves no earlier than the baud rate allows
    t = np.array([e.t_s for e in out])
    sizes = np.array([len(e.data) for e in out])
    assert np.all(np.diff(t) >= sizes[1:] * 10 / 9600 - 1e-9)


def test_static_roll_facts_of_the_model() -> None:
    # docs/simulator.md 7: a moment balance about the loaded wheel's contact line
    p = RobotParams()
    assert p.static_payload_limit_g() == pytest.approx(227.8, abs=0.1)
    assert p.far_wheel_load_n(35.0) == pytest.approx(1.70, abs=0.01)


@pytest.mark.slow
def test_the_first_in_process_trial_has_no_compile_stall(tmp_path: Path) -> None:
    """A fresh process with an empty numba cache: the kernel compiles before the trial starts."""
    import itertools
    import json
    import os
    import subprocess
    import sys

    from mcap.reader import make_reader

    from recorder import contract

    root = Path(__file__).resolve().parents[1]
    cache = tmp_path / "numba-cache"
    cache.mkdir()
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "PYTHONUNBUFFERED": "1"}
    env["PYTHONPATH"] = str(root) + os.pathsep + env.get("PYTHONPATH", "")
    out = tmp_path / "trials"
    args = ["--port", "sim", "--scenario", "flat", "--seed", "3", "--duration", "3"]
    r = subprocess.run(
        [sys.executable, "-m", "recorder.cli", *args, "--out", str(out)],
        capture_output=True,
        text=True,
        env=env,
        timeout=180,
    )
    assert r.returncode == 0, r.stderr
    assert any(cache.rglob("*.nbi")), "numba did not compile into the empty cache"
    (path,) = out.glob("*.mcap")
    log: list[int] = []
    with open(path, "rb") as f:
        for _s, _ch, m in make_reader(f).iter_messages(topics=[contract.TELEMETRY.name]):
            assert json.loads(m.data)["t_robot_ms"] >= 0
            log.append(m.log_time)
    assert len(log) > 50  # 25 Hz for 3 s
    gaps = [(b - a) / 1e9 for a, b in itertools.pairwise(log)]
    assert max(gaps) <= 0.5, f"telemetry gap of {max(gaps):.2f} s: a compile stall"
