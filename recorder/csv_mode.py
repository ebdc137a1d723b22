"""CSV mode (`--format csv --columns t_ms,pitch_deg,pwm_l,pwm_r`) for firmware that prints values.

Lines of numbers map to telemetry by column name; any other printable line
is robot text (docs/protocol.md, "CSV mode").
"""

from __future__ import annotations

from dataclasses import dataclass, field

from recorder.errors import ConfigError
from recorder.protocol import (
    MAX_LINE,
    Frame,
    LinkCounters,
    RobotText,
    Telemetry,
    _printable,
)
from recorder.robot_time import WRAP_MS


@dataclass(slots=True)
class CsvDecoder:
    """CSV mode (`--format csv --columns t_ms,pitch_deg,pwm_l,pwm_r`).

    Lines of numbers map to telemetry by column name; any other line is robot
    text. CSV has no `seq`, so the decoder numbers samples itself and cannot
    count lost frames. A column named `_` (or any unknown name) is ignored.
    """

    columns: tuple[str, ...]
    stats: LinkCounters = field(default_factory=LinkCounters)
    _buf: bytearray = field(default_factory=bytearray)
    _seq: int = 0

    REQUIRED: tuple[str, ...] = ("t_ms", "pitch_deg", "pwm_l", "pwm_r")

    def __post_init__(self) -> None:
        missing = [c for c in self.REQUIRED if c not in self.columns]
        if missing:
            raise ConfigError(f"--columns must include {', '.join(missing)}")

    def reset_sequence(self) -> None:
        """Nothing to forget: CSV carries no sequence numbers."""

    def reset(self) -> None:
        """After a reconnect: drop the partial line."""
        self._buf.clear()

    def feed(self, data: bytes) -> list[Frame]:
        self.stats.bytes += len(data)
        self._buf += data
        out: list[Frame] = []
        *lines, rest = self._buf.split(b"\n")
        self._buf = bytearray(rest)
        if len(self._buf) > MAX_LINE:
            self.stats.overlong += 1
            self._buf.clear()
        for raw in lines:
            line = bytes(raw.rstrip(b"\r").strip())
            if not line:
                continue
            if len(line) > MAX_LINE:
                self.stats.overlong += 1
                continue
            frame = self._parse(line)
            if frame is None:
                if _printable(line):
                    self.stats.text_lines += 1
                    out.append(RobotText(line.decode()))
                else:
                    self.stats.malformed += 1
                continue
            self.stats.frames_ok += 1
            self.stats.unchecked += 1
            out.append(frame)
        return out

    def _parse(self, line: bytes) -> Telemetry | None:
        parts = line.split(b",")
        if len(parts) != len(self.columns):
            return None
        vals: dict[str, float] = {}
        try:
            for name, p in zip(self.columns, parts, strict=True):
                vals[name] = float(p)
        except ValueError:
            return None
        seq = self._seq
        self._seq = (seq + 1) % 256
        try:
            return Telemetry(
                int(vals["t_ms"]) % WRAP_MS,
                seq,
                vals["pitch_deg"],
                max(-255, min(255, round(vals["pwm_l"]))),
                max(-255, min(255, round(vals["pwm_r"]))),
                vals.get("pitch_rate_dps"),
                round(vals["enc_l"]) if "enc_l" in vals else None,
                round(vals["enc_r"]) if "enc_r" in vals else None,
                checked=False,
            )
        except (ValueError, OverflowError):
            return None
