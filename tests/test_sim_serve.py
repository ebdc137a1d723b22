"""`twip-sim serve` runs its scenario for the recorder that attaches, compiled beforehand.

Real processes throughout: `twip-sim serve` on a pty or TCP, `twip-record` as a
subprocess, a real pyserial client for the pty's attach detection.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
import serial
from mcap.reader import make_reader

from recorder import contract

from .conftest import cli
from .test_e2e_record import start_sim

pytestmark = pytest.mark.slow


def messages(path: Path) -> dict[str, list[tuple[int, dict]]]:
    """Topic -> [(log_time ns, decoded message)] of a finished trial file."""
    out: dict[str, list[tuple[int, dict]]] = {}
    with open(path, "rb") as f:
        r = make_reader(f)
        assert r.get_summary() is not None, f"{path}: not finished"
        for _s, ch, m in r.iter_messages():
            out.setdefault(ch.topic, []).append((m.log_time, json.loads(m.data)))
    return out


def record(port: str, out: Path, env: dict[str, str], duration: float) -> Path:
    r = subprocess.run(
        [
            *cli("twip-record"),
            "--port",
            port,
            "--out",
            str(out),
            "--duration",
            str(duration),
            "--scenario",
            "speed_bump",
            "--payload-g",
            "20",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    (path,) = out.glob("*.mcap")
    return path


def stop(sim: subprocess.Popen[str]) -> str:
    sim.send_signal(signal.SIGINT)
    _, err = sim.communicate(timeout=20)
    return err


def assert_whole_bump(path: Path) -> None:
    """The trial holds the scenario from its start: the bump, and the pitch peak after it."""
    msgs = messages(path)
    tel = msgs[contract.TELEMETRY.name]
    trial_events = msgs[contract.TRIAL_EVENT.name]
    (start_ns,) = [t for t, e in trial_events if e["kind"] == "start"]
    assert any(e["kind"] == "disturbance" for _t, e in trial_events)
    robot_events = msgs[contract.ROBOT_EVENT.name]
    (dist_ns, dist), *_ = [(t, e) for t, e in robot_events if e["code"] == "DISTURBANCE"]
    # millis restarted when the recorder attached (the process had run for 10 s):
    # the first telemetry is near the robot's boot and the bump is at its usual place
    assert tel[0][1]["t_robot_ms"] < 1000
    assert 2000 < dist["t_robot_ms"] < 6000
    peak_ns, peak = max(tel, key=lambda tm: abs(tm[1]["pitch_deg"]))
    assert abs(peak["pitch_deg"]) > 8.0  # the bump's peak (docs/simulator.md: ~14 deg)
    assert start_ns < dist_ns <= peak_ns


@pytest.mark.parametrize("link", ["pty", "tcp"])
def test_a_late_recorder_gets_the_whole_scenario_and_the_next_one_again(
    tmp_path: Path, env: dict[str, str], link: str
) -> None:
    extra = ["--tcp", "0"] if link == "tcp" else []
    sim, port = start_sim(tmp_path, env, "--scenario", "speed_bump", "--payload-g", "20", *extra)
    try:
        time.sleep(10.0)  # the operator types the record command late
        first = record(port, tmp_path / "first", env, 8)
        time.sleep(1.0)  # detached: the simulator re-arms
        second = record(port, tmp_path / "second", env, 8)
    finally:
        err = stop(sim)
    assert "Traceback" not in err
    assert_whole_bump(first)
    assert_whole_bump(second)
    lines = [ln for ln in err.splitlines() if ln.startswith("twip-sim: recorder ")]
    assert lines[0] == "twip-sim: recorder attached, speed_bump starts", err
    assert lines[1].startswith("twip-sim: recorder detached at t = "), err
    assert lines[2] == "twip-sim: recorder attached, speed_bump starts", err
    assert "2 recordings" in err


def test_the_pty_knows_when_its_slave_is_open(tmp_path: Path) -> None:
    from sim.live import PtyEndpoint

    ep = PtyEndpoint(hold_slave=False)
    try:
        assert not ep.attached()
        s = serial.Serial(ep.path, 9600, timeout=0.5)
        assert ep.attached()
        os.write(ep.master, b"$hello\r\n")
        assert s.read(8) == b"$hello\r\n"
        s.close()
        assert not ep.attached()
        # another process opens it, then exits
        child = subprocess.Popen(
            [
                sys.executable,
                "-c",
                f"import serial, sys; s = serial.Serial({ep.path!r}); sys.stdin.read()",
            ],
            stdin=subprocess.PIPE,
            text=True,
        )
        end = time.monotonic() + 30
        while not ep.attached() and time.monotonic() < end:
            time.sleep(0.05)
        assert ep.attached()
        child.communicate("", timeout=30)
        assert not ep.attached()
    finally:
        ep.close()


def test_a_camera_client_does_not_start_the_scenario(tmp_path: Path, env: dict[str, str]) -> None:
    sim = subprocess.Popen(
        [*cli("twip-sim"), "serve", "--scenario", "speed_bump", "--camera-port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        assert sim.stdout is not None
        sim.stdout.readline()  # robot on ...
        url = sim.stdout.readline().split(" on ", 1)[1].strip()
        frame = url.replace("/stream.mjpg", "/frame.jpg")
        with urllib.request.urlopen(frame, timeout=30) as r:
            assert r.read(2) == b"\xff\xd8"  # a JPEG: the idle robot on camera
    finally:
        err = stop(sim)
    assert "recorder attached" not in err and "0 recordings" in err, err


def test_serve_compiles_before_it_announces_its_port(tmp_path: Path, env: dict[str, str]) -> None:
    """With an empty numba cache a recorder that connects at once still gets steady telemetry."""
    cache = tmp_path / "numba-cache"
    cache.mkdir()
    env = {**env, "NUMBA_CACHE_DIR": str(cache)}
    sim, port = start_sim(tmp_path, env, "--tcp", "0", "--scenario", "flat")
    try:
        r = subprocess.run(
            [*cli("twip-record"), "--port", port, "--out", str(tmp_path / "t"), "--duration", "3"],
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
        )
    finally:
        err = stop(sim)
    assert r.returncode == 0, r.stderr
    assert any(cache.rglob("*.nbi")), "numba did not compile into the empty cache"
    (path,) = (tmp_path / "t").glob("*.mcap")
    log = [t for t, _m in messages(path)[contract.TELEMETRY.name]]
    assert len(log) > 50, err
    gaps = [(b - a) / 1e9 for a, b in itertools.pairwise(log)]
    assert max(gaps) <= 0.5, f"telemetry gap of {max(gaps):.2f} s"
