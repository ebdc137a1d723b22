"""The CCU with real parts: rendered frames, real detection, a real trial file."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from analysis import load_trial
from ccu.camera import CvSource, RenderSource
from ccu.planner import Mission, Waypoint
from ccu.runner import Ccu
from recorder import contract
from recorder.core import TrialRecorder
from recorder.protocol import Decoder
from recorder.writer import TrialWriter
from sim.camera import OverheadCamera, RobotView

from .conftest import cli


class Scene:
    """A robot standing still, whose marker can be covered."""

    def __init__(self) -> None:
        self.cam = OverheadCamera(seed=2)
        self.covered = False

    def render(self) -> tuple[np.ndarray, bytes]:
        frame, _ = self.cam.render(None if self.covered else RobotView(100, 100, 0.0))
        return frame, self.cam.encode(frame)


def make_ccu(tmp_path: Path, source: RenderSource | CvSource, mission: Mission | None):  # type: ignore[no-untyped-def]
    writer = TrialWriter(tmp_path / "t.mcap")
    rec = TrialRecorder(writer, Decoder())
    sent: list[tuple[float, str]] = []

    def send(c: str) -> bool:
        sent.append((time.monotonic(), c))
        return True

    return Ccu(source, rec, send, mission=mission), rec, sent


def test_failsafe_stops_when_the_marker_is_covered_and_when_frames_stop(tmp_path: Path) -> None:
    scene = Scene()
    src = RenderSource(scene.render, fps=30)
    mission = Mission((Waypoint(200.0, 100.0),))
    ccu, rec, sent = make_ccu(tmp_path, src, mission)
    ccu.start()
    time.sleep(1.0)
    assert ("F" in [c for _, c in sent]) and ccu.stats.failsafe_stops == 0
    t_cover = time.monotonic()
    scene.covered = True
    time.sleep(1.0)
    stops = [t for t, c in sent if c == "S" and t > t_cover]
    assert stops and 0.45 <= stops[0] - t_cover <= 1.0  # 0.5 s, plus scheduling slack
    scene.covered = False
    time.sleep(0.6)
    assert sent[-1][1] == "F"  # back to the mission
    src.close()  # the camera stops
    t_stop = time.monotonic()
    time.sleep(1.0)
    ccu.stop()
    stops = [t for t, c in sent if c == "S" and t > t_stop]
    assert stops and stops[0] - t_stop <= 1.0
    rec.writer.close()
    tr = load_trial(tmp_path / "t.mcap")
    cmds = tr.df(contract.COMMAND.name)
    assert set(cmds.loc[cmds["command"] == "S", "source"]) == {"failsafe"}
    assert any("unseen" in r for r in cmds["reason"]) and any(
        "no camera" in r for r in cmds["reason"]
    )
    assert tr.camera_frames == ccu.stats.frames


def test_video_file_source_yields_exactly_its_frames(tmp_path: Path) -> None:
    path = tmp_path / "v.avi"
    n = 45
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (320, 240))
    for i in range(n):
        img = np.zeros((240, 320, 3), np.uint8)
        img[:, :] = (i * 5) % 256
        vw.write(img)
    vw.release()
    src = CvSource(str(path))
    assert src.is_file and src.fps == pytest.approx(30.0)
    t0 = time.monotonic()
    got = []
    while not src.finished:
        item = src.get(0.5)
        if item is not None:
            got.append(round(float(item.image.mean())))  # type: ignore[union-attr]
    src.close()
    assert len(got) == n and src.dropped == 0
    assert time.monotonic() - t0 >= (n - 1) / 30.0 - 0.05  # played at its own rate
    assert all(abs(g - (i * 5) % 256) <= 2 for i, g in enumerate(got))


@pytest.mark.slow
def test_closed_loop_navigation_reaches_every_waypoint(tmp_path: Path, env: dict[str, str]) -> None:
    mission = tmp_path / "m.toml"
    mission.write_text(
        "start_cm = [40.0, 200.0]\nstart_heading_deg = -90.0\n"
        "[[waypoints]]\nx_cm = 40.0\ny_cm = 160.0\n"
        '[[waypoints]]\nx_cm = 80.0\ny_cm = 160.0\nactions = ["grip", "lift"]\n'
    )
    r = subprocess.run(
        [
            *cli("twip-record"),
            "--port",
            "sim",
            "--camera",
            "sim",
            "--scenario",
            "navigation",
            "--payload-g",
            "20",
            "--mission",
            str(mission),
            "--out",
            str(tmp_path),
            "--seed",
            "3",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert "mission complete" in r.stderr
    (path,) = tmp_path.glob("*.mcap")
    rep = subprocess.run(
        [*cli("twip-report"), str(path), "--json", "-"],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    t = json.loads(rep.stdout)["trials"][0]
    assert t["success"] is True
    assert t["path_error_mean_cm"] is not None and t["path_error_mean_cm"] < 5.0
    assert t["pwm_asymmetry_pct"] is not None  # the lift happened
    tr = load_trial(path)
    reached = tr.df(contract.TRIAL_EVENT.name).query("kind == 'waypoint_reached'")
    assert len(reached) == 2
    assert tr.camera_frames == len(tr.df(contract.MARKERS.name)) == len(tr.df(contract.POSE.name))
    assert set(tr.metadata) >= {"trial", "sim", "arena", "plan"}
    for topic in (contract.NAV_TARGET.name, contract.COMMAND.name):
        assert not tr.df(topic).empty


@pytest.mark.slow
def test_mjpeg_camera_from_twip_sim_serve(tmp_path: Path, env: dict[str, str]) -> None:
    sim = subprocess.Popen(
        [*cli("twip-sim"), "serve", "--camera-port", "0", "--no-script"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        assert sim.stdout is not None
        port = sim.stdout.readline().split(" on ", 1)[1].strip()
        url = sim.stdout.readline().split(" on ", 1)[1].strip()
        assert url.startswith("http://127.0.0.1:") and url.endswith("/stream.mjpg")
        r = subprocess.run(
            [
                *cli("twip-record"),
                "--port",
                port,
                "--camera",
                url,
                "--out",
                str(tmp_path),
                "--duration",
                "3",
                "--marker-height-cm",
                "25",
            ],
            capture_output=True,
            text=True,
            env=env,
            timeout=60,
        )
    finally:
        sim.send_signal(signal.SIGINT)
        sim.communicate(timeout=10)
    assert r.returncode == 0, r.stderr
    tr = load_trial(next(tmp_path.glob("*.mcap")))
    assert tr.camera_frames > 45  # ~30 fps for 3 s, after the stream opens
    pose = tr.df(contract.POSE.name)
    assert len(pose) > 45 and "x_cm" in pose.columns
    # the default placement, seen through the height correction
    assert pose["x_cm"].iloc[-1] == pytest.approx(40.0, abs=1.0)
    assert pose["y_cm"].iloc[-1] == pytest.approx(122.0, abs=1.0)


def test_ccu_holds_s_while_telemetry_is_missing(tmp_path: Path) -> None:
    scene = Scene()
    src = RenderSource(scene.render, fps=30)
    writer = TrialWriter(tmp_path / "h.mcap")
    rec = TrialRecorder(writer, Decoder())
    sent: list[str] = []
    telemetry = [False]
    ccu = Ccu(
        src,
        rec,
        lambda c: sent.append(c) or True,
        mission=Mission((Waypoint(200.0, 100.0),)),
        link_ok=lambda: telemetry[0],
    )
    ccu.start()
    time.sleep(0.8)
    assert sent and set(sent) == {"S"}  # marker seen, mission pending, but no telemetry
    telemetry[0] = True
    time.sleep(0.5)
    ccu.stop()
    src.close()
    writer.close()
    assert sent[-1] == "F"
    reasons = load_trial(tmp_path / "h.mcap").df(contract.COMMAND.name)["reason"]
    assert any("no telemetry" in r for r in reasons)
