"""The CCU with real parts: rendered frames, real detection, a real trial file.

The CCU's timing (failsafe, keep-alive, holding S) runs on an injected fake
clock that only the scripted camera moves, one frame interval per frame: the
checks are exact and do not depend on sleeps or the machine's speed. One test
runs the real threads on the wall clock, with generous bounds.
"""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from analysis import load_trial
from ccu.camera import CvSource, FrameItem, FrameSource, RenderSource
from ccu.planner import Mission, Waypoint
from ccu.runner import Ccu
from recorder import contract
from recorder.core import TrialRecorder
from recorder.protocol import Decoder
from recorder.writer import TrialWriter
from sim.camera import OverheadCamera, RobotView

from .conftest import cli

FPS = 30.0
FRAME_S = 1 / FPS
TIMEOUT_S = 0.5  # the failsafe's (ccu.planner.Failsafe)
KEEPALIVE_S = 1.0  # the command gate's (ccu.planner.CommandGate)
POLL_S = 0.1  # how long the CCU's loop waits for a frame (ccu.runner.Ccu._run)
EPS = 1e-6
# the robot stands at (100, 100) facing +x; the waypoint is straight ahead: drive (F)
MISSION = Mission((Waypoint(200.0, 100.0),))

SEEN, COVERED, DARK = "seen", "covered", "dark"


class Scene:
    """A robot standing still, whose marker can be covered."""

    def __init__(self) -> None:
        self.cam = OverheadCamera(seed=2)
        self.covered = False

    def render(self) -> tuple[np.ndarray, bytes]:
        frame, _ = self.cam.render(None if self.covered else RobotView(100, 100, 0.0))
        return frame, self.cam.encode(frame)


@pytest.fixture(scope="module")
def frames() -> dict[str, tuple[np.ndarray, bytes]]:
    """One rendered frame with the robot's marker visible, one with it covered."""
    scene = Scene()
    seen = scene.render()
    scene.covered = True
    return {SEEN: seen, COVERED: scene.render()}


class FakeClock:
    """Monotonic seconds that move only when the test (its camera) moves them."""

    def __init__(self, t: float = 1000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


class ScriptedCamera(FrameSource):
    """A camera on the fake clock, played from a script of (seconds, what) phases.

    SEEN / COVERED: one frame per call, the robot's marker visible / covered, each
    one frame interval after the last (the clock moves, then the frame arrives).
    DARK: no frames; each call lets the clock run by its timeout, as a real wait
    for a frame that never comes. After the last phase the source is finished,
    which ends the CCU's loop; `done` is set then.
    """

    def __init__(
        self,
        clock: FakeClock,
        frames: dict[str, tuple[np.ndarray, bytes]],
        phases: list[tuple[float, str]],
    ) -> None:
        self.clock = clock
        self.t0 = clock.t
        self._frames = frames
        self._steps = self._script(phases)
        self.log: list[tuple[float, str]] = []  # (clock, SEEN/COVERED) per frame handed on
        self.done = threading.Event()

    def _script(self, phases: list[tuple[float, str]]) -> Iterator[str]:
        for seconds, what in phases:
            if what == DARK:
                end = self.clock.t + seconds
                while self.clock.t < end - EPS:
                    yield DARK
            else:
                for _ in range(round(seconds * FPS)):
                    yield what

    def get_batch(self, timeout: float) -> list[FrameItem]:
        what = next(self._steps, None)
        if what is None:
            self.done.set()
            return []
        if what == DARK:
            self.clock.t += timeout
            return []
        self.clock.t += FRAME_S
        image, jpeg = self._frames[what]
        self.log.append((self.clock.t, what))
        self.frames = len(self.log)
        return [FrameItem(int(self.clock.t * 1e9), len(self.log) - 1, image=image, jpeg=jpeg)]

    @property
    def finished(self) -> bool:
        return self.done.is_set()

    def times(self, what: str) -> list[float]:
        return [t for t, w in self.log if w == what]


def make_ccu(  # type: ignore[no-untyped-def]
    tmp_path: Path,
    source: FrameSource,
    mission: Mission | None,
    clock: Callable[[], float] = time.monotonic,
    link_ok: Callable[[], bool] = lambda: True,
):
    writer = TrialWriter(tmp_path / "t.mcap")
    rec = TrialRecorder(writer, Decoder())
    sent: list[tuple[float, str]] = []  # (the CCU's clock, command) as written to the link

    def send(c: str) -> bool:
        sent.append((clock(), c))
        return True

    ccu = Ccu(source, rec, send, mission=mission, link_ok=link_ok, clock=clock)
    return ccu, rec, sent


def run_script(ccu: Ccu, src: ScriptedCamera) -> None:
    """Run the CCU's own loop (its thread) until the script has played out."""
    ccu.start()
    try:
        assert src.done.wait(60), f"the CCU did not play the script out: {ccu.error!r}"
    finally:
        ccu.stop()
    assert ccu.error is None


def recorded_commands(tmp_path: Path, rec: TrialRecorder) -> list[tuple[str, str, str]]:
    """(command, source, reason) as the trial file holds them, in order."""
    rec.writer.close()
    cmds = load_trial(tmp_path / "t.mcap").df(contract.COMMAND.name)
    return list(zip(cmds["command"], cmds["source"], cmds["reason"], strict=True))


def first_after(sent: list[tuple[float, str]], t: float) -> tuple[float, str]:
    return next((ts, c) for ts, c in sent if ts > t)


def test_failsafe_stops_when_the_marker_is_covered_and_when_frames_stop(
    tmp_path: Path, frames: dict[str, tuple[np.ndarray, bytes]]
) -> None:
    clock = FakeClock()
    src = ScriptedCamera(clock, frames, [(2.5, SEEN), (2.0, COVERED), (1.0, SEEN), (1.5, DARK)])
    ccu, rec, sent = make_ccu(tmp_path, src, MISSION, clock)
    run_script(ccu, src)
    seen = src.times(SEEN)
    t_cover = seen[round(2.5 * FPS) - 1]  # the last frame with the marker before the cover
    t_back = seen[round(2.5 * FPS)]  # the first one after
    t_dark = src.log[-1][0]  # the last frame before the camera stops
    # driving while the robot is seen, no failsafe
    assert sent[0] == (seen[0], "F")
    assert {c for t, c in sent if t <= t_cover} == {"F"}
    # covered: S once the marker has been unseen for more than 0.5 s (the next frame)
    t_s, c = first_after(sent, t_cover)
    assert c == "S" and TIMEOUT_S < t_s - t_cover <= TIMEOUT_S + FRAME_S + EPS
    assert {c for t, c in sent if t_cover < t < t_back} == {"S"}
    # seen again: back to the mission on that very frame
    assert first_after(sent, t_back - EPS) == (t_back, "F")
    assert [c for t, c in sent if t_back <= t <= t_dark] == ["F"]
    # frames stop: S once none came for more than 0.5 s (at the next wait for a frame)
    t_s, c = first_after(sent, t_dark)
    assert c == "S" and TIMEOUT_S < t_s - t_dark <= TIMEOUT_S + POLL_S + EPS
    assert ccu.stats.failsafe_stops == 2
    cmds = recorded_commands(tmp_path, rec)
    assert [c for c, _, _ in cmds] == [c for _, c in sent]
    stops = [(t, s, r) for (t, c), (_, s, r) in zip(sent, cmds, strict=True) if c == "S"]
    assert {s for _, s, _ in stops} == {"failsafe"}
    assert all("robot marker unseen" in r for t, _, r in stops if t < t_back)
    assert all("no camera frame" in r for t, _, r in stops if t > t_dark)
    tr = load_trial(tmp_path / "t.mcap")
    assert tr.camera_frames == ccu.stats.frames == len(src.log)


def test_ccu_keeps_the_drive_and_the_failsafe_stop_alive(
    tmp_path: Path, frames: dict[str, tuple[np.ndarray, bytes]]
) -> None:
    clock = FakeClock()
    src = ScriptedCamera(clock, frames, [(3.5, SEEN), (2.5, COVERED)])
    ccu, rec, sent = make_ccu(tmp_path, src, MISSION, clock)
    run_script(ccu, src)
    # the same command is re-sent once a second (at the first frame a second after), no more
    drive = [t for t, c in sent if c == "F"]
    stop = [t for t, c in sent if c == "S"]
    assert [c for _, c in sent] == ["F"] * 4 + ["S"] * 2
    for ts in (drive, stop):
        gaps = np.diff(ts)
        assert np.all(gaps >= KEEPALIVE_S) and np.all(gaps <= KEEPALIVE_S + FRAME_S + EPS)
    assert ccu.stats.failsafe_stops == 1  # one stop, re-sent: not a second failsafe stop
    assert {s for c, s, _ in recorded_commands(tmp_path, rec) if c == "S"} == {"failsafe"}


def test_failsafe_stops_when_no_frame_ever_comes(
    tmp_path: Path, frames: dict[str, tuple[np.ndarray, bytes]]
) -> None:
    clock = FakeClock()
    src = ScriptedCamera(clock, frames, [(1.0, DARK)])
    ccu, rec, sent = make_ccu(tmp_path, src, MISSION, clock)
    run_script(ccu, src)
    assert [c for _, c in sent] == ["S"]
    assert TIMEOUT_S < sent[0][0] - src.t0 <= TIMEOUT_S + POLL_S + EPS
    assert ccu.stats.failsafe_stops == 1
    ((_, source, reason),) = recorded_commands(tmp_path, rec)
    assert source == "failsafe" and "since the start" in reason


def test_ccu_holds_s_while_telemetry_is_missing(
    tmp_path: Path, frames: dict[str, tuple[np.ndarray, bytes]]
) -> None:
    clock = FakeClock()
    src = ScriptedCamera(clock, frames, [(2.0, SEEN)])
    t_link = src.t0 + 1.5  # telemetry arrives
    ccu, rec, sent = make_ccu(tmp_path, src, MISSION, clock, link_ok=lambda: clock() >= t_link)
    run_script(ccu, src)
    seen = src.times(SEEN)
    t_first_ok = next(t for t in seen if t >= t_link)
    # marker seen, mission pending, but no telemetry: S, kept alive, never F
    hold = [(t, c) for t, c in sent if t < t_link]
    assert [c for _, c in hold] == ["S", "S"] and hold[0][0] == seen[0]
    assert KEEPALIVE_S <= hold[1][0] - hold[0][0] <= KEEPALIVE_S + FRAME_S + EPS
    # telemetry back: the mission goes on at the first frame
    assert [(t, c) for t, c in sent if t >= t_link] == [(t_first_ok, "F")]
    assert ccu.stats.failsafe_stops == 0
    cmds = recorded_commands(tmp_path, rec)
    assert [(s, r) for c, s, r in cmds if c == "S"] == [
        ("ccu", "holding: no telemetry from the robot")
    ] * 2


def wait_until(cond: Callable[[], bool], timeout: float = 15.0) -> bool:
    """Poll `cond` until it holds (True) or `timeout` s pass (False)."""
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def test_failsafe_end_to_end_on_the_real_threads_and_clock(tmp_path: Path) -> None:
    """The rendering camera's thread, the CCU's thread and the wall clock together.

    The exact timing is checked on the fake clock above; here the bounds are loose.
    """
    scene = Scene()
    src = RenderSource(scene.render, fps=FPS)
    ccu, rec, sent = make_ccu(tmp_path, src, MISSION)

    def after(t: float, cmd: str) -> list[float]:
        return [ts for ts, c in list(sent) if c == cmd and ts > t]

    ccu.start()
    try:
        assert wait_until(lambda: bool(after(0.0, "F"))), ccu.error  # seen: the mission runs
        assert ccu.stats.failsafe_stops == 0
        t_cover = time.monotonic()
        scene.covered = True
        assert wait_until(lambda: bool(after(t_cover, "S"))), ccu.error
        # 0.5 s after the last frame with the marker, which may precede t_cover a little
        assert 0.2 <= after(t_cover, "S")[0] - t_cover <= 3.0
        t_back = time.monotonic()
        scene.covered = False
        assert wait_until(lambda: bool(after(t_back, "F"))), ccu.error  # back to the mission
        src.close()  # the camera stops
        t_stop = time.monotonic()
        assert wait_until(lambda: bool(after(t_stop, "S"))), ccu.error
        assert after(t_stop, "S")[0] - t_stop <= 3.0
    finally:
        ccu.stop()
        src.close()
    assert ccu.error is None
    cmds = recorded_commands(tmp_path, rec)
    assert {s for c, s, _ in cmds if c == "S"} == {"failsafe"}
    assert any("unseen" in r for _, _, r in cmds) and any("no camera" in r for _, _, r in cmds)
    assert load_trial(tmp_path / "t.mcap").camera_frames == ccu.stats.frames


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
    assert t["waypoints_reached"] == 2
    tr = load_trial(path)
    lifted = "payload_lift" in set(tr.events["kind"]) or "LIFT" in set(tr.robot_events["code"])
    assert lifted  # the lift happened
    if t["pwm_asymmetry_pct"] is None:  # the robot drove on inside a PWM window: said so
        assert any("PWM" in w for w in t["warnings"]), t["warnings"]
    reached = tr.df(contract.TRIAL_EVENT.name).query("kind == 'waypoint_reached'")
    assert len(reached) == 2
    # every frame tracked; each stored (H.264, the default) unless the encoder fell behind
    # on a busy machine, which /camera/stats counts
    cam = tr.df(contract.CAMERA_STATS.name)
    not_stored = 0
    if not cam.empty:
        not_stored = int(cam["dropped"].iloc[-1])
        assert int(cam["recorded"].iloc[-1]) == tr.camera_frames
    assert (
        tr.camera_frames + not_stored
        == len(tr.df(contract.MARKERS.name))
        == len(tr.df(contract.POSE.name))
    )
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
