"""One live recording: link in, trial file out, status line, clean stop.

`record()` composes a trial from parts found by name (recorder/plugins.py):
the link source (`--port`: a serial device or URL, or a plug-in such as the
simulated robot), the camera source (`--camera`), and the participants (the
CCU, the live view). Each is a context manager entered in one `ExitStack`,
so whatever fails on the way in, what was opened is closed. Whatever ends
the trial (duration, Ctrl-C, SIGTERM, an error), `S` is sent to the robot
first.
"""

from __future__ import annotations

import re
import sys
import threading
import time
import uuid
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from recorder import contract, plugins
from recorder.core import TrialRecorder
from recorder.csv_mode import CsvDecoder
from recorder.errors import LinkError, TrialAborted, TwipError, WriteError
from recorder.link import Link, LinkLost
from recorder.metadata import TrialMeta
from recorder.mission import Mission
from recorder.plugins import LinkSource, Participant, TrialContext
from recorder.protocol import Decoder
from recorder.status import StatusLine
from recorder.writer import SOFTWARE, TrialWriter

__all__ = [
    "LinkError",
    "RecordOptions",
    "RecordResult",
    "label_warnings",
    "next_trial_index",
    "record",
]


@dataclass(frozen=True)
class RecordOptions:
    """Everything `twip-record` can be told (docs/report.md lists the options)."""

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
    firmware: Path | None = None  # --port sim: the sketch's ELF, run under simavr in the loop
    file: Path | None = None
    status: bool | None = None  # None: only on a TTY
    extra_metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    camera: str = "none"  # none, a camera plug-in's name (sim), or what OpenCV opens
    camera_codec: str = "h264"  # how frames are stored: h264 (/camera/video) or jpeg
    mission: Path | None = None
    arena_w_cm: float = 244.0
    arena_h_cm: float = 244.0
    marker_size_cm: float = 11.0
    robot_marker_id: int = 0
    camera_height_cm: float = 250.0
    marker_height_cm: float | None = None  # enables the marker height/lean correction
    px_per_cm: float | None = None
    rerun: str | None = None  # live Rerun view: spawn, serve, PATH.rrd or a rerun+http URL
    foxglove: int | None = None  # Foxglove live view on 127.0.0.1:PORT (analysis/foxglove_live.py)
    trial_id: str | None = None  # None: a fresh uuid4 for this recording
    campaign: str = ""  # the campaign plan's name (twip-record --campaign)


@dataclass
class RecordResult:
    path: Path
    status: str
    reason: str
    telemetry: int
    link: dict[str, int]
    commands_sent: list[str]
    participants: dict[str, Any] = field(default_factory=dict)  # name -> its result()
    summaries: list[str] = field(default_factory=list)  # one line each, for the operator
    trial_id: str = ""


def next_trial_index(out: Path, scenario: str, payload_g: float, controller: str) -> int:
    pat = re.compile(
        rf"_{re.escape(scenario)}_{re.escape(f'{payload_g:g}')}g_{re.escape(controller)}_t(\d+)\.mcap$"
    )
    found = [int(m.group(1)) for p in out.glob("*.mcap") if (m := pat.search(p.name))]
    return max(found, default=0) + 1


def record(
    opts: RecordOptions,
    stop: threading.Event | None = None,
    log: IO[str] = sys.stderr,
) -> RecordResult:
    """Record one trial. A part that cannot start raises its `TwipError` before any data."""
    ctx = TrialContext(opts, log)
    with ExitStack() as stack:
        source = stack.enter_context(plugins.link_source(ctx))
        ctx.mission = _mission(opts, source)
        camera = plugins.camera_source(ctx)
        if camera is not None:
            stack.callback(camera.close)
            ctx.camera = camera
        link = stack.enter_context(Link(source.port, opts.baud))
        opts.out.mkdir(parents=True, exist_ok=True)
        index, path = _trial_path(opts)
        writer = TrialWriter(path)
        stack.callback(lambda: None if writer.closed else writer.abandon())
        rec = TrialRecorder(writer, _decoder(opts))
        ctx.path, ctx.recorder, ctx.send = path, rec, _sender(link, ctx.commands)
        parts = [stack.enter_context(p) for p in plugins.participants(ctx)]
        trial = _LiveTrial(ctx, source, link, rec, parts, stop or threading.Event())
        meta = _trial_meta(opts, source, index)
        trial.run(meta)
    res = trial.result()
    res.trial_id = meta.trial_id
    return res


def label_warnings(opts: RecordOptions, mission: Mission | None) -> list[str]:
    """Labels that contradict the setup: each a sentence naming the option at fault."""
    out = []
    acts = {a for w in (mission.waypoints if mission else ()) for a in w.actions}
    lifting = sorted(acts & {"grip", "lift"})
    if lifting and opts.payload_g == 0:
        name = f"mission {mission.name!r}" if mission and mission.name else "the mission"
        out.append(
            f"--payload-g is 0 but {name} has a {'/'.join(lifting)} action: "
            "the trial is labelled 0 g though the robot picks up a payload"
        )
    if opts.scenario == "navigation" and mission is None:
        out.append(
            "--scenario navigation without a mission and camera: nothing drives the robot "
            "through the course (give --camera and --mission)"
        )
    return out


def _mission(opts: RecordOptions, source: LinkSource) -> Mission | None:
    if opts.camera == "none":
        return None
    if opts.mission is not None:
        return Mission.load(opts.mission)
    return source.default_mission


def _decoder(opts: RecordOptions) -> Decoder | CsvDecoder:
    return Decoder(strict=opts.strict) if opts.fmt == "twip" else CsvDecoder(opts.columns)


def _trial_path(opts: RecordOptions) -> tuple[int, Path]:
    index = (
        opts.trial
        if opts.trial is not None
        else next_trial_index(opts.out, opts.scenario, opts.payload_g, opts.controller)
    )
    name = contract.trial_file_name(
        time.strftime("%Y%m%d-%H%M%S"), opts.scenario, opts.payload_g, opts.controller, index
    )
    return index, opts.file or opts.out / name


def _trial_meta(opts: RecordOptions, source: LinkSource, index: int) -> TrialMeta:
    return TrialMeta(
        scenario=opts.scenario,
        payload_g=opts.payload_g,
        payload_side=opts.payload_side,
        controller=opts.controller,
        trial_index=index,
        robot_id=opts.robot_id or source.robot_id,
        source=opts.source or source.source_label,
        operator=opts.operator,
        notes=opts.note,
        software=SOFTWARE,
        trial_id=opts.trial_id or str(uuid.uuid4()),
        campaign=opts.campaign,
    )


def _sender(link: Link, commands: list[str]) -> Any:
    def send(cmd: str) -> bool:
        ok = link.write(cmd.encode())
        if ok:
            commands.append(cmd)
        return ok

    return send


class _LiveTrial:
    """The loop of one recording, from the start event to the finished file."""

    def __init__(
        self,
        ctx: TrialContext,
        source: LinkSource,
        link: Link,
        rec: TrialRecorder,
        parts: list[Participant],
        stop: threading.Event,
    ) -> None:
        self.ctx, self.opts = ctx, ctx.options
        self.source, self.link, self.rec, self.parts, self.stop = source, link, rec, parts, stop
        self.duration = self.opts.duration
        if self.duration is None and ctx.mission is None:
            self.duration = source.default_duration_s
        tty = ctx.log.isatty() if self.opts.status is None else self.opts.status
        self.status_line = StatusLine(ctx.log, tty)
        self.status, self.reason = "ok", "trial complete"
        self.t0 = time.monotonic()

    def run(self, meta: TrialMeta) -> None:
        rec, write_failed = self.rec, False
        try:
            rec.writer.metadata(contract.META_TRIAL, meta.to_record())
            for name, m in {**self.source.metadata(), **self.opts.extra_metadata}.items():
                rec.writer.metadata(name, m)
            # a simulated robot knows its UART's speed (a sketch under simavr sets its own)
            baud = getattr(self.source, "link_baud", self.opts.baud)
            speed = f"{baud} bit/s" if baud is not None else "a baud the firmware did not set"
            text = f"recording {self.opts.port} at {speed}"
            rec.trial_event("start", text, time.time_ns())
            for w in label_warnings(self.opts, self.ctx.mission):
                print(f"twip-record: warning: {w}", file=self.ctx.log, flush=True)
                rec.trial_event("note", f"label warning: {w}", time.time_ns())
            self.source.start()
            for p in self.parts:
                p.start(self.ctx)
            self._loop()
        except WriteError as e:
            self.status, self.reason, write_failed = "aborted", str(e), True
            raise
        except TwipError as e:
            self.status, self.reason = "aborted", f"recorder error: {e!r}"
            raise TrialAborted(f"{self.rec.writer.path}: trial aborted: {e}") from e
        except BaseException as e:
            self.status, self.reason = "aborted", f"recorder error: {e!r}"
            raise
        finally:
            self._end(write_failed)

    def _loop(self) -> None:
        while (end := self._should_end()) is None:
            try:
                data = self.link.read()
            except LinkLost as e:
                if not self._reconnect(str(e)):
                    self.reason = "stopped while the link was down"
                continue
            now_ns = time.time_ns()
            if data:
                self.rec.feed(data, now_ns)
            else:
                self.rec.tick(now_ns)
            self.source.poll(self.rec)
            self.status_line.update(self.rec, self.t0)
        self.status, self.reason = end

    def _should_end(self) -> tuple[str, str] | None:
        for p in self.parts:
            if (end := p.check()) is not None:
                return end
        el = time.monotonic() - self.t0
        max_s = self.source.max_mission_s
        if self.ctx.mission is not None and max_s is not None and el >= max_s:
            return "aborted", f"mission not complete after {max_s:g} s"
        if self.stop.is_set():
            if self.duration is not None and el < self.duration:
                return "ok", "stopped by the operator before the set duration"
            return "ok", "stopped by the operator"
        if self.duration is not None and el >= self.duration:
            return "ok", f"duration {self.duration:g} s reached"
        return None

    def _reconnect(self, why: str) -> bool:
        """The link dropped: record the gap, reopen with backoff into the same file."""
        rec, lost_ns, lost = self.rec, time.time_ns(), time.monotonic()
        rec.connected = False
        rec.write_stats(lost_ns)
        rec.trial_event("note", f"link lost: {why}", lost_ns)
        backoff = 0.05
        while not self.stop.is_set():
            if self.duration is not None and time.monotonic() - self.t0 >= self.duration:
                return False
            if self.link.reopen():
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
            self.stop.wait(backoff)
            backoff = min(backoff * 2, 0.25)  # opening a missing device is cheap
        return False

    def _end(self, write_failed: bool) -> None:
        """The robot first: S; then the participants stop; then the file is finished."""
        self.link.seal()
        sent = self.ctx.send("S")
        for p in self.parts:
            p.stop()
        try:
            if not write_failed:
                self._finish(sent)
        finally:
            self.status_line.update(self.rec, self.t0, force=True)
            self.status_line.done()

    def _finish(self, sent: bool) -> None:
        rec = self.rec
        if sent:
            rec.command("S", "operator", f"recorder stopping: {self.reason}", time.time_ns())
        # read what is still in flight (the ack of S, last telemetry): best effort only,
        # the file is finished whatever happens here
        end = time.monotonic() + 0.15
        while time.monotonic() < end and self.link.connected:
            try:
                data = self.link.read()
                if data:
                    rec.feed(data, time.time_ns())
            except WriteError:
                raise
            except LinkLost:
                break
            except Exception as e:  # decoding failed: said in the file, which ends here
                rec.trial_event(
                    "note", f"final read abandoned: {type(e).__name__}: {e}", time.time_ns()
                )
                break
        status = "fell" if rec.state.tipped and self.status == "ok" else self.status
        rec.finish(time.time_ns(), status, self.reason)

    def result(self) -> RecordResult:
        status = "fell" if self.rec.state.tipped and self.status == "ok" else self.status
        return RecordResult(
            self.rec.writer.path,
            status,
            self.reason,
            self.rec.state.telemetry,
            self.rec.decoder.stats.as_dict(),
            self.ctx.commands,
            {p.name: p.result() for p in self.parts},
            [s for p in self.parts if (s := p.summary())],
        )
