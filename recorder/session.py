"""One live recording: link in, trial file out, status line, clean stop.

The link is opened with pyserial's `serial_for_url`, so device paths and URLs
(`socket://`, `loop://`, `rfc2217://`) all work; `sim` starts the simulated
robot in this process behind a real pseudo-terminal. Whatever ends the trial
(duration, Ctrl-C, SIGTERM, an error), `S` is sent to the robot first.
"""

from __future__ import annotations

import os
import queue
import re
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import serial

from recorder import contract
from recorder.core import TrialRecorder
from recorder.protocol import CsvDecoder, Decoder
from recorder.writer import SOFTWARE, TrialWriter, WriteError


class LinkError(Exception):
    """The serial link could not be opened or was lost."""


@dataclass
class RecordOptions:
    port: str
    out: Path = Path("trials")
    baud: int = 9600
    fmt: str = "twip"
    columns: tuple[str, ...] = ("t_ms", "pitch_deg", "pwm_l", "pwm_r")
    strict: bool = False
    scenario: str = "flat"
    payload_g: float = 0.0
    payload_side: str = "right"
    controller: str = "lqr"
    trial: int | None = None
    note: str = ""
    operator: str = ""
    robot_id: str = ""
    source: str | None = None
    duration: float | None = None
    seed: int | None = None
    file: Path | None = None
    status: bool | None = None  # None: only on a TTY
    extra_metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    camera: str = "none"  # none, sim, or what cv2.VideoCapture opens
    mission: Path | None = None
    arena_w_cm: float = 244.0
    arena_h_cm: float = 244.0
    marker_size_cm: float = 11.0
    robot_marker_id: int = 0
    camera_height_cm: float = 250.0
    marker_height_cm: float | None = None  # enables the marker height/lean correction
    px_per_cm: float | None = None


@dataclass
class RecordResult:
    path: Path
    status: str
    reason: str
    telemetry: int
    link: dict[str, int]
    commands_sent: list[str]
    ccu: Any = None  # CcuStats when a camera ran


def next_trial_index(out: Path, scenario: str, payload_g: float, controller: str) -> int:
    pat = re.compile(
        rf"_{re.escape(scenario)}_{re.escape(f'{payload_g:g}')}g_{re.escape(controller)}_t(\d+)\.mcap$"
    )
    found = [int(m.group(1)) for p in out.glob("*.mcap") if (m := pat.search(p.name))]
    return max(found, default=0) + 1


def open_link(port: str, baud: int) -> serial.SerialBase:
    try:
        return serial.serial_for_url(port, baudrate=baud, timeout=0.05, write_timeout=0.5)
    except (serial.SerialException, ValueError, OSError) as e:
        # pyserial's messages repeat the port and the errno; keep the cause
        errno_ = getattr(e, "errno", None)
        reason = os.strerror(errno_) if isinstance(errno_, int) else str(e)
        raise LinkError(f"cannot open port {port}: {reason}") from e


class _Status:
    """The one-line live status on a TTY."""

    def __init__(self, stream: IO[str], enabled: bool) -> None:
        self.stream = stream
        self.enabled = enabled
        self._last = 0.0
        self._width = 0

    def update(self, rec: TrialRecorder, t0: float, force: bool = False) -> None:
        now = time.monotonic()
        if not self.enabled or (not force and now - self._last < 0.25):
            return
        self._last = now
        el = now - t0
        st = rec.decoder.stats
        rate = rec.state.telemetry / el if el > 0 else 0.0
        pitch = rec.state.last_pitch_deg
        ptxt = f"{pitch:+6.1f}°" if pitch is not None else "   -  "
        kib = rec.writer.size_bytes() / 1024
        line = (
            f"● REC {el:6.1f} s | telemetry {rate:5.1f} Hz | link errors {st.errors}"
            f" (lost {st.lost_frames}) | pitch {ptxt} | {kib:7.1f} KiB"
        )
        pad = max(0, self._width - len(line))
        self._width = len(line)
        self.stream.write("\r" + line + " " * pad)
        self.stream.flush()

    def done(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


def _metadata(opts: RecordOptions, index: int) -> dict[str, str]:
    return {
        "scenario": opts.scenario,
        "payload_g": f"{opts.payload_g:g}",
        "payload_side": opts.payload_side,
        "controller": opts.controller,
        "trial_index": str(index),
        "robot_id": opts.robot_id or ("twip-sim" if opts.port == "sim" else ""),
        "source": opts.source or ("sim" if opts.port == "sim" else "robot"),
        "operator": opts.operator,
        "notes": opts.note,
        "software": SOFTWARE,
    }


def record(
    opts: RecordOptions,
    stop: threading.Event | None = None,
    log: IO[str] = sys.stderr,
) -> RecordResult:
    """Record one trial. Raises LinkError / WriteError / ValueError before anything is written."""
    stop = stop or threading.Event()
    live: Any = None
    truth: queue.Queue[dict[str, float]] | None = None
    port = opts.port
    duration = opts.duration
    sim_meta: dict[str, str] | None = None
    sim_robot: Any = None
    mission = _mission(opts)
    if opts.camera == "sim" and port != "sim":
        raise ValueError(
            "--camera sim needs --port sim; for a separate simulator use "
            "'twip-sim serve --camera-port P' and '--camera http://127.0.0.1:P/stream.mjpg'"
        )
    if port == "sim":
        from sim.live import LiveSim, PtyEndpoint
        from sim.robot import SimRobot, TrialSetup

        setup = TrialSetup(
            scenario=opts.scenario,
            controller=opts.controller,
            payload_g=opts.payload_g,
            payload_side=opts.payload_side,
            seed=opts.seed if opts.seed is not None else int(time.time()) % 100000,
            baud=opts.baud,
        )
        robot = SimRobot(setup)
        sim_meta = robot.metadata()
        sim_robot = robot
        endpoint = PtyEndpoint()
        truth = queue.Queue()
        live = LiveSim(robot, endpoint, truth=truth)
        port = endpoint.path
        if duration is None and mission is None:
            duration = robot.scenario.duration_s
    source = _camera_source(opts, sim_robot, mission)
    try:
        link = open_link(port, opts.baud)
    except LinkError:
        if live is not None:
            live.endpoint.close()
        if source is not None:
            source.close()
        raise
    decoder = Decoder(strict=opts.strict) if opts.fmt == "twip" else CsvDecoder(opts.columns)
    opts.out.mkdir(parents=True, exist_ok=True)
    index = (
        opts.trial
        if opts.trial is not None
        else next_trial_index(opts.out, opts.scenario, opts.payload_g, opts.controller)
    )
    path = opts.file or opts.out / contract.trial_file_name(
        time.strftime("%Y%m%d-%H%M%S"), opts.scenario, opts.payload_g, opts.controller, index
    )
    try:
        writer = TrialWriter(path)
    except WriteError:
        link.close()
        if live is not None:
            live.endpoint.close()
        raise
    rec = TrialRecorder(writer, decoder)
    status_line = _Status(log, log.isatty() if opts.status is None else opts.status)
    commands: list[str] = []
    link_lock = threading.Lock()
    ccu: Any = None
    max_s = sim_robot.scenario.duration_s if (sim_robot is not None and mission) else None
    status, reason = "ok", "trial complete"
    t0 = time.monotonic()
    now_ns = time.time_ns()
    try:
        writer.metadata(contract.META_TRIAL, _metadata(opts, index))
        if sim_meta is not None:
            writer.metadata(contract.META_SIM, sim_meta)
        for name, data in opts.extra_metadata.items():
            writer.metadata(name, data)
        rec.trial_event("start", f"recording {opts.port} at {opts.baud} bit/s", now_ns)
        if live is not None:
            live.start()
        if source is not None:
            ccu = _start_ccu(opts, source, rec, link, link_lock, commands, mission)
        while True:
            if ccu is not None:
                if ccu.complete.is_set():
                    reason = "mission complete"
                    break
                if ccu.error is not None:
                    raise ccu.error
                if source is not None and source.finished and ccu.stats.frames:
                    reason = "camera video ended"
                    break
                if max_s is not None and time.monotonic() - t0 >= max_s:
                    status, reason = "aborted", f"mission not complete after {max_s:g} s"
                    break
            if stop.is_set():
                if duration is not None and time.monotonic() - t0 < duration:
                    reason = "stopped by the operator before the set duration"
                else:
                    reason = "stopped by the operator"
                break
            if duration is not None and time.monotonic() - t0 >= duration:
                reason = f"duration {duration:g} s reached"
                break
            try:
                n = link.in_waiting
                data = link.read(n if n > 0 else 1)
            except (serial.SerialException, OSError, TypeError) as e:
                status, reason = "aborted", f"link lost: {e}"
                rec.connected = False
                break
            now_ns = time.time_ns()
            if data:
                rec.feed(data, now_ns)
            else:
                rec.tick(now_ns)
            if truth is not None:
                _drain_truth(rec, truth, live)
            status_line.update(rec, t0)
    except WriteError as e:
        status, reason = "aborted", str(e)
        _stop_ccu(ccu, source)
        _send_stop(link, commands)
        status_line.done()
        link.close()
        if live is not None:
            live.stop()
            live.endpoint.close()
        writer.abandon()
        raise
    except BaseException as e:
        status, reason = "aborted", f"recorder error: {e!r}"
        raise
    finally:
        if not writer.closed:
            _stop_ccu(ccu, source)
            now_ns = time.time_ns()
            with link_lock:
                sent = _send_stop(link, commands)
            try:
                if sent:
                    rec.command("S", "operator", f"recorder stopping: {reason}", now_ns)
                # read what is still in flight (the ack of S, last telemetry)
                _drain_link(link, rec, 0.15)
                if rec.state.tipped and status == "ok":
                    status = "fell"
                rec.finish(time.time_ns(), status, reason)
            finally:
                status_line.update(rec, t0, force=True)
                status_line.done()
                link.close()
                if live is not None:
                    live.stop()
                    live.endpoint.close()
    return RecordResult(
        path,
        status,
        reason,
        rec.state.telemetry,
        rec.decoder.stats.as_dict(),
        commands,
        ccu.stats if ccu is not None else None,
    )


def _mission(opts: RecordOptions) -> Any:
    from ccu.planner import NAVIGATION, Mission

    if opts.mission is not None:
        return Mission.load(opts.mission)
    if opts.scenario == "navigation" and opts.port == "sim" and opts.camera != "none":
        return NAVIGATION
    return None


def _camera_source(opts: RecordOptions, sim_robot: Any, mission: Any) -> Any:
    if opts.camera == "none":
        return None
    from ccu.camera import CvSource, RenderSource

    if opts.camera == "sim":
        from sim.camera import OverheadCamera, Placement, Scene, robot_renderer

        pl = Placement()
        targets: dict[int, tuple[float, float, float]] = {}
        if mission is not None and mission.start_cm is not None:
            pl = Placement(
                mission.start_cm[0], mission.start_cm[1], mission.start_heading_deg or 0.0
            )
        if mission is not None and mission.payload_marker_id is not None:
            wp = next((w for w in mission.waypoints if "grip" in w.actions), None)
            if wp is not None:
                # the payload lies just beyond the pick-up waypoint
                targets[mission.payload_marker_id] = (wp.x_cm, wp.y_cm - 14.0, 6.0)
        cam = OverheadCamera(scene=Scene(targets=targets, robot_marker_cm=opts.marker_size_cm))
        opts.marker_height_cm = opts.marker_height_cm or cam.scene.robot_marker_height_cm
        return RenderSource(robot_renderer(sim_robot, cam, pl))
    return CvSource(opts.camera)


def _start_ccu(
    opts: RecordOptions,
    source: Any,
    rec: TrialRecorder,
    link: serial.SerialBase,
    lock: threading.Lock,
    commands: list[str],
    mission: Any,
) -> Any:
    from ccu.runner import Ccu, CcuConfig

    def send(cmd: str) -> bool:
        with lock:
            try:
                link.write(cmd.encode())
            except (serial.SerialException, OSError):
                return False
        commands.append(cmd)
        return True

    def link_ok() -> bool:
        last = rec.state.last_telemetry_ns
        return last is not None and time.time_ns() - last < 500_000_000

    hc = None
    if opts.marker_height_cm:
        hc = (-1.0, -1.0, opts.camera_height_cm)  # centre: the frame's own
    cfg = CcuConfig(
        opts.arena_w_cm,
        opts.arena_h_cm,
        opts.marker_size_cm,
        opts.robot_marker_id,
        hc,
        opts.marker_height_cm or 25.0,
        px_per_cm=opts.px_per_cm,
    )
    ccu = Ccu(
        source, rec, send, cfg, mission, pitch=lambda: rec.state.last_pitch_deg, link_ok=link_ok
    )
    ccu.start()
    return ccu


def _stop_ccu(ccu: Any, source: Any) -> None:
    if ccu is not None:
        ccu.stop()
    if source is not None:
        source.close()


def _send_stop(link: serial.SerialBase, commands: list[str]) -> bool:
    try:
        link.write(b"S")
        link.flush()
    except (serial.SerialException, OSError):
        return False
    commands.append("S")
    return True


def _drain_link(link: serial.SerialBase, rec: TrialRecorder, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            n = link.in_waiting
            data = link.read(n if n > 0 else 1)
        except (serial.SerialException, OSError):
            return
        if data:
            rec.feed(data, time.time_ns())


def _drain_truth(rec: TrialRecorder, truth: queue.Queue[dict[str, float]], live: Any) -> None:
    """In-process sim: ground truth comes straight from the model (not over the link)."""
    while True:
        try:
            tr = truth.get_nowait()
        except queue.Empty:
            return
        t_ns = live.epoch_ns + int(tr["t_s"] * 1e9)
        rec.writer.write(contract.SIM_TRUTH.name, tr, t_ns, t_ns)
