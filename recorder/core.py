"""The recording pipeline without I/O: bytes and host times in, trial-file records out.

`TrialRecorder` decodes link bytes, maps robot time to host time through the
clock estimate, and writes every record of docs/file-format.md through a `TrialWriter`.
The live session feeds it from a serial port; the simulator's batch matrix
feeds it the simulated firmware's bytes with simulated receive times, so both
produce the same files by the same code.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from recorder import contract
from recorder.clock import ClockEstimator
from recorder.csv_mode import CsvDecoder
from recorder.protocol import (
    CommandAck,
    Decoder,
    RobotEvent,
    RobotText,
    Telemetry,
)
from recorder.writer import TrialWriter

STATS_PERIOD_NS = 500_000_000
SYNC_PERIOD_NS = 1_000_000_000

# Robot events that are also trial events (documented in docs/protocol.md).
EVENT_TO_TRIAL_KIND = {"DISTURBANCE": "disturbance", "LIFT": "payload_lift", "TIP": "tip_over"}


def telemetry_message(f: Telemetry) -> dict[str, Any]:
    m: dict[str, Any] = {
        "t_robot_ms": f.t_ms,
        "seq": f.seq,
        "pitch_deg": f.pitch_deg,
        "pwm_left": f.pwm_left,
        "pwm_right": f.pwm_right,
    }
    if f.pitch_rate_dps is not None:
        m["pitch_rate_dps"] = f.pitch_rate_dps
    if f.enc_left is not None:
        m["enc_left"] = f.enc_left
        m["enc_right"] = f.enc_right
    if not f.checked:
        m["checked"] = False
    return m


@dataclass
class LiveState:
    """What the status line shows."""

    telemetry: int = 0
    last_pitch_deg: float | None = None
    last_telemetry_ns: int | None = None  # host time of the last telemetry frame
    tipped: bool = False
    events: list[str] = field(default_factory=list)


class TrialRecorder:
    def __init__(
        self,
        writer: TrialWriter,
        decoder: Decoder | CsvDecoder,
        clock: ClockEstimator | None = None,
        view: Any = None,
    ) -> None:
        self.writer = writer
        self.view: Any = None  # a live view (analysis.live_view.LiveView), fed after the file
        self._first_robot_ms: int | None = None
        if view is not None:
            self.attach_view(view)
        self.decoder = decoder
        self.clock = clock or ClockEstimator()
        self.state = LiveState()
        self.connected = True
        self.reconnects = 0
        self._next_stats_ns: int | None = None
        self._next_sync_ns: int | None = None
        # the camera encoder's counters (recorder.video.VideoRecorder.stats), when recording H.264
        self.camera_stats: Callable[[], dict[str, Any]] | None = None

    # ------------------------------------------------------------------ input
    def attach_view(self, view: Any) -> None:
        """Feed `view` every record after it is written, placed on robot time."""
        self.view = view
        view.robot_s = self.robot_s

    def feed(self, data: bytes, host_ns: int) -> None:
        for f in self.decoder.feed(data):
            if isinstance(f, RobotText):
                self.writer.write(contract.ROBOT_TEXT.name, {"text": f.text}, host_ns, host_ns)
                continue
            if f.late:  # reordered on the link: placed on the estimate, not observed
                pub = self.clock.place(f.t_ms, host_ns)
            else:
                boot = isinstance(f, RobotEvent) and f.code == "BOOT"
                pub = self.clock.observe(f.t_ms, host_ns, boot=boot)
            if isinstance(f, Telemetry):
                self.writer.write(contract.TELEMETRY.name, telemetry_message(f), host_ns, pub)
                self.state.telemetry += 1
                self.state.last_pitch_deg = f.pitch_deg
                self.state.last_telemetry_ns = host_ns
                if self.view is not None and not f.late:
                    ms = self.clock.last_robot_ms or 0
                    if self._first_robot_ms is None:
                        self._first_robot_ms = ms
                    t = (ms - self._first_robot_ms) / 1000.0
                    self.view.telemetry(t, f.pitch_deg, f.pwm_left, f.pwm_right)
            elif isinstance(f, RobotEvent):
                msg = {"t_robot_ms": f.t_ms, "seq": f.seq, "code": f.code, "text": f.text}
                self.writer.write(contract.ROBOT_EVENT.name, msg, host_ns, pub)
                self.state.events.append(f.code)
                if self.view is not None:
                    self.view.text("events", pub, f"{f.code}: {f.text}")
                kind = EVENT_TO_TRIAL_KIND.get(f.code)
                if kind is not None:
                    if kind == "tip_over":
                        self.state.tipped = True
                    text = f"robot event {f.code}" + (f": {f.text}" if f.text else "")
                    self.trial_event(kind, text, host_ns, pub, t_robot_ms=f.t_ms)
            elif isinstance(f, CommandAck):
                msg = {"t_robot_ms": f.t_ms, "seq": f.seq, "command": f.command}
                self.writer.write(contract.COMMAND_ACK.name, msg, host_ns, pub)
        self.tick(host_ns)

    def robot_s(self, host_ns: int) -> float | None:
        """Seconds on the robot's clock since the first telemetry sample, for a host time."""
        ms = self.clock.to_robot_ms(host_ns)
        if ms is None or self._first_robot_ms is None:
            return None
        return (ms - self._first_robot_ms) / 1000.0

    def tick(self, host_ns: int) -> None:
        """Periodic records: link stats twice a second, clock sync once a second; flushing."""
        if self._next_stats_ns is None or host_ns >= self._next_stats_ns:
            self.write_stats(host_ns)
            self._next_stats_ns = host_ns + STATS_PERIOD_NS
        if self._next_sync_ns is None or host_ns >= self._next_sync_ns:
            if self.clock.samples:
                st = self.clock.state().as_dict()
                self.writer.write(contract.CLOCK_SYNC.name, st, host_ns, host_ns)
            self._next_sync_ns = host_ns + SYNC_PERIOD_NS
        self.writer.maybe_flush(host_ns)

    def write_stats(self, host_ns: int) -> None:
        msg: dict[str, Any] = dict(self.decoder.stats.as_dict())
        msg["connected"] = self.connected
        msg["reconnects"] = self.reconnects
        self.writer.write(contract.LINK_STATS.name, msg, host_ns, host_ns)
        if self.camera_stats is not None:
            self.writer.write(contract.CAMERA_STATS.name, self.camera_stats(), host_ns, host_ns)

    # ------------------------------------------------------------------ host side
    def trial_event(
        self,
        kind: str,
        text: str,
        host_ns: int,
        publish_ns: int | None = None,
        status: str | None = None,
        t_robot_ms: int | None = None,
    ) -> None:
        msg: dict[str, Any] = {"kind": kind, "text": text}
        if status is not None:
            msg["status"] = status
        if t_robot_ms is not None:
            msg["t_robot_ms"] = t_robot_ms
        self.writer.write(contract.TRIAL_EVENT.name, msg, host_ns, publish_ns or host_ns)
        if self.view is not None:
            self.view.text(
                "events",
                publish_ns or host_ns,
                f"{kind}: {text}" + (f" [{status}]" if status else ""),
            )

    def command(self, command: str, source: str, reason: str, host_ns: int) -> None:
        msg = {"command": command, "source": source, "reason": reason}
        self.writer.write(contract.COMMAND.name, msg, host_ns, host_ns)
        if self.view is not None:
            self.view.text("commands", host_ns, f"{command} ({source}): {reason}")

    def finish(self, host_ns: int, status: str, text: str) -> None:
        self.write_stats(host_ns)
        if self.clock.samples:
            st = self.clock.state().as_dict()
            self.writer.write(contract.CLOCK_SYNC.name, st, host_ns, host_ns)
        self.trial_event("end", text, host_ns, status=status)
        self.writer.close()
