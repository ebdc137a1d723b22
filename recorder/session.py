"""One live recording: link in, trial file out, status line, clean stop.

The link is opened with pyserial's `serial_for_url`, so device paths and URLs
(`socket://`, `loop://`, `rfc2217://`) all work; `sim` starts the simulated
robot in this process behind a real pseudo-terminal. Whatever ends the trial
(duration, Ctrl-C, SIGTERM, an error), `S` is sent to the robot first.
"""

from __future__ import annotations

import contextlib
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
from recorder.errors import LinkError
from recorder.protocol import CsvDecoder, Decoder
from recorder.writer import SOFTWARE, TrialWriter, WriteError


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
    rerun: str | None = None  # live Rerun view: spawn, serve, PATH.rrd or a rerun+http URL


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


class LinkLost(Exception):
    """The link dropped (device gone, socket closed)."""


class Link:
    """The serial link, reopened in place after a drop; writes are thread-safe.

    After `seal()` only `S` may be written: once the recorder is stopping, no
    late CCU command can follow the stop.
    """

    def __init__(self, port: str, baud: int) -> None:
        self.port = port
        self.baud = baud
        self._lock = threading.Lock()
        self._ser: serial.SerialBase | None = open_link(port, baud)
        self._sealed = False

    @property
    def connected(self) -> bool:
        return self._ser is not None

    def read(self) -> bytes:
        ser = self._ser
        if ser is None:
            raise LinkLost("not connected")
        try:
            n = ser.in_waiting
            return bytes(ser.read(n if n > 0 else 1))
        except (serial.SerialException, OSError, TypeError, ValueError) as e:
            self._drop()
            raise LinkLost(str(e) or type(e).__name__) from e

    def write(self, data: bytes) -> bool:
        with self._lock:
            ser = self._ser
            if ser is None or (self._sealed and data != b"S"):
                return False
            try:
                ser.write(data)
                ser.flush()
                return True
            except (serial.SerialException, OSError, TypeError, ValueError):
                return False

    def seal(self) -> None:
        with self._lock:
            self._sealed = True

    def reopen(self) -> bool:
        try:
            ser = open_link(self.port, self.baud)
        except LinkError:
            return False
        with self._lock:
            self._ser = ser
        return True

    def _drop(self) -> None:
        with self._lock:
            ser, self._ser = self._ser, None
        if ser is not None:
            with contextlib.suppress(Exception):
                ser.close()

    def close(self) -> None:
        self._drop()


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
        sim_robot = SimRobot(setup)
        sim_meta = sim_robot.metadata()
        endpoint = PtyEndpoint()
        truth = queue.Queue()
        live = LiveSim(sim_robot, endpoint, truth=truth)
        port = endpoint.path
        if duration is None and mission is None:
            duration = sim_robot.scenario.duration_s
    source = _camera_source(opts, sim_robot, mission)
    try:
        link = Link(port, opts.baud)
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
        if source is not None:
            source.close()
        raise
    rec = TrialRecorder(writer, decoder, view=_live_view(opts.rerun, path, log))
    status_line = _Status(log, log.isatty() if opts.status is None else opts.status)
    commands: list[str] = []
    ccu: Any = None
    max_s = sim_robot.scenario.duration_s if (sim_robot is not None and mission) else None
    status, reason = "ok", "trial complete"
    write_failed = False
    t0 = time.monotonic()
    try:
        writer.metadata(contract.META_TRIAL, _metadata(opts, index))
        if sim_meta is not None:
            writer.metadata(contract.META_SIM, sim_meta)
        for name, meta in opts.extra_metadata.items():
            writer.metadata(name, meta)
        rec.trial_event("start", f"recording {opts.port} at {opts.baud} bit/s", time.time_ns())
        if live is not None:
            live.start()
        if source is not None:
            ccu = _start_ccu(opts, source, rec, link, commands, mission)
        while True:
            end = _should_end(opts, stop, t0, duration, ccu, source, max_s)
            if end is not None:
                status, reason = end
                break
            try:
                data = link.read()
            except LinkLost as e:
                if not _reconnect(link, rec, stop, t0, duration, str(e)):
                    reason = "stopped while the link was down"
                continue
            now_ns = time.time_ns()
            if data:
                rec.feed(data, now_ns)
            else:
                rec.tick(now_ns)
            if truth is not None:
                _drain_truth(rec, truth, live)
            status_line.update(rec, t0)
    except WriteError as e:
        status, reason, write_failed = "aborted", str(e), True
        raise
    except BaseException as e:
        status, reason = "aborted", f"recorder error: {e!r}"
        raise
    finally:
        # the robot first: S, then everything else
        link.seal()
        sent = _send_stop(link, commands)
        _stop_ccu(ccu, source)
        try:
            if not write_failed:
                _finish(rec, link, sent, status, reason)
        finally:
            if not writer.closed:
                writer.abandon()
            status_line.update(rec, t0, force=True)
            status_line.done()
            if rec.view is not None:
                rec.view.close()
                if rec.view.dropped:
                    print(
                        f"twip-record: Rerun view: {rec.view.dropped} updates dropped "
                        "(the viewer was slow); the trial file has everything",
                        file=log,
                    )
            link.close()
            if live is not None:
                live.stop()
                live.endpoint.close()
    if rec.state.tipped and status == "ok":
        status = "fell"
    return RecordResult(
        path,
        status,
        reason,
        rec.state.telemetry,
        rec.decoder.stats.as_dict(),
        commands,
        ccu.stats if ccu is not None else None,
    )


def _should_end(
    opts: RecordOptions,
    stop: threading.Event,
    t0: float,
    duration: float | None,
    ccu: Any,
    source: Any,
    max_s: float | None,
) -> tuple[str, str] | None:
    el = time.monotonic() - t0
    if ccu is not None:
        if ccu.complete.is_set():
            return "ok", "mission complete"
        if ccu.error is not None:
            raise ccu.error
        if source is not None and source.finished and ccu.stats.frames:
            return "ok", "camera video ended"
        if max_s is not None and el >= max_s:
            return "aborted", f"mission not complete after {max_s:g} s"
    if stop.is_set():
        if duration is not None and el < duration:
            return "ok", "stopped by the operator before the set duration"
        return "ok", "stopped by the operator"
    if duration is not None and el >= duration:
        return "ok", f"duration {duration:g} s reached"
    return None


def _reconnect(
    link: Link,
    rec: TrialRecorder,
    stop: threading.Event,
    t0: float,
    duration: float | None,
    why: str,
) -> bool:
    """The link dropped: record the gap, reopen with backoff into the same file."""
    lost_ns = time.time_ns()
    lost = time.monotonic()
    rec.connected = False
    rec.write_stats(lost_ns)
    rec.trial_event("note", f"link lost: {why}", lost_ns)
    backoff = 0.05
    while not stop.is_set():
        if duration is not None and time.monotonic() - t0 >= duration:
            return False
        if link.reopen():
            gap = time.monotonic() - lost
            rec.connected = True
            rec.reconnects += 1
            rec.decoder.reset()
            now = time.time_ns()
            rec.trial_event(
                "note", f"link back after {gap:.2f} s (reconnect {rec.reconnects})", now
            )
            rec.write_stats(now)
            return True
        rec.tick(time.time_ns())  # stats (connected: false) and flushing go on
        stop.wait(backoff)
        backoff = min(backoff * 2, 0.25)  # opening a missing device is cheap
    return False


def _finish(rec: TrialRecorder, link: Link, sent: bool, status: str, reason: str) -> None:
    now_ns = time.time_ns()
    if sent:
        rec.command("S", "operator", f"recorder stopping: {reason}", now_ns)
    # read what is still in flight (the ack of S, last telemetry): best effort only,
    # the file is finished whatever happens here
    end = time.monotonic() + 0.15
    while time.monotonic() < end and link.connected:
        try:
            data = link.read()
            if data:
                rec.feed(data, time.time_ns())
        except WriteError:
            raise
        except Exception:
            break
    if rec.state.tipped and status == "ok":
        status = "fell"
    rec.finish(time.time_ns(), status, reason)


def _live_view(target: str | None, path: Path, log: IO[str]) -> Any:
    if not target:
        return None
    try:
        from recorder.live_view import LiveView

        view = LiveView(target, recording_id=path.stem)
    except Exception as e:
        print(f"twip-record: Rerun view unavailable ({e}); recording without it", file=log)
        return None
    if view.url:
        print(f"twip-record: Rerun view at {view.url}", file=log)
    return view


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
        return RenderSource(robot_renderer(lambda: sim_robot, cam, pl))
    return CvSource(opts.camera)


def _start_ccu(
    opts: RecordOptions,
    source: Any,
    rec: TrialRecorder,
    link: Link,
    commands: list[str],
    mission: Any,
) -> Any:
    from ccu.runner import Ccu, CcuConfig

    def send(cmd: str) -> bool:
        ok = link.write(cmd.encode())
        if ok:
            commands.append(cmd)
        return ok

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


def _send_stop(link: Link, commands: list[str]) -> bool:
    ok = link.write(b"S")
    if ok:
        commands.append("S")
    return ok


def _drain_truth(rec: TrialRecorder, truth: queue.Queue[dict[str, float]], live: Any) -> None:
    """In-process sim: ground truth comes straight from the model (not over the link)."""
    while True:
        try:
            tr = truth.get_nowait()
        except queue.Empty:
            return
        t_ns = live.epoch_ns + int(tr["t_s"] * 1e9)
        rec.writer.write(contract.SIM_TRUTH.name, tr, t_ns, t_ns)
