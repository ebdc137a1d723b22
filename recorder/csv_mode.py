"""CSV mode (`--format csv --columns t_ms,pitch_deg,pwm_l,pwm_r`) for firmware that prints values.

Lines of numbers map to telemetry by column name; any other printable line
is robot text (docs/protocol.md, "CSV mode"). A line of numbers with a
non-finite or implausible value (the ranges of `recorder.protocol`) is
`malformed` and never reaches the file; a line repeating the previous sample
exactly is a `duplicate` and dropped.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Final, Literal

from recorder.errors import ConfigError
from recorder.protocol import (
    ENC_MAX,
    ENC_MIN,
    MAX_LINE,
    PITCH_RANGE_DEG,
    PWM_RANGE,
    RATE_RANGE_DPS,
    Frame,
    LinkCounters,
    RobotText,
    Telemetry,
    _printable,
)
from recorder.robot_time import WRAP_MS

# A number as printed by Arduino's Serial.print, or its words for a value it cannot print
# (`nan`, `inf`, `ovf`): a line of these is a sample, and one with a word is malformed.
_NUMBER: Final = re.compile(
    rb"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?(?:nan|inf(?:inity)?)", re.I
)
_OVF: Final = b"ovf"
# millis() printed unsigned or as a signed long: both fit here, and are taken modulo 2^32.
_T_MIN: Final = -(2**31)


class _Implausible(Exception):
    """A line of numbers with a value outside its range (internal: becomes `malformed`)."""


def _within(v: float, lo: float, hi: float) -> float:
    if not (math.isfinite(v) and lo <= v <= hi):
        raise _Implausible
    return v


def _whole(v: float, lo: int, hi: int) -> int:
    if not math.isfinite(v):
        raise _Implausible
    n = round(v)
    if not lo <= n <= hi:
        raise _Implausible
    return n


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
    _last: tuple[float, ...] | None = None  # the values of the previous sample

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
        self._last = None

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
            try:
                frame = self._parse(line)
            except _Implausible:
                self.stats.malformed += 1
                continue
            if frame is None:
                if _printable(line):
                    self.stats.text_lines += 1
                    out.append(RobotText(line.decode()))
                else:
                    self.stats.malformed += 1
                continue
            if frame is False:
                self.stats.duplicate += 1
                continue
            self.stats.frames_ok += 1
            self.stats.unchecked += 1
            out.append(frame)
        return out

    def _parse(self, line: bytes) -> Telemetry | Literal[False] | None:
        """A sample; None for a line that is not one; False for a repeat of the previous one."""
        parts = [p.strip() for p in line.split(b",")]
        if len(parts) != len(self.columns):
            return None
        if not all(_NUMBER.fullmatch(p) or p.lower() == _OVF for p in parts):
            return None
        values = tuple(math.nan if p.lower() == _OVF else float(p) for p in parts)
        vals = dict(zip(self.columns, values, strict=True))
        t_ms = int(_within(vals["t_ms"], _T_MIN, WRAP_MS - 1)) % WRAP_MS
        pitch = _within(vals["pitch_deg"], -PITCH_RANGE_DEG, PITCH_RANGE_DEG)
        pwm_l = _whole(vals["pwm_l"], -PWM_RANGE, PWM_RANGE)
        pwm_r = _whole(vals["pwm_r"], -PWM_RANGE, PWM_RANGE)
        rate = vals.get("pitch_rate_dps")
        if rate is not None:
            rate = _within(rate, -RATE_RANGE_DPS, RATE_RANGE_DPS)
        enc = [_whole(vals[k], ENC_MIN, ENC_MAX) if k in vals else None for k in ("enc_l", "enc_r")]
        if values == self._last:
            return False
        self._last = values
        seq = self._seq
        self._seq = (seq + 1) % 256
        return Telemetry(t_ms, seq, pitch, pwm_l, pwm_r, rate, enc[0], enc[1], checked=False)
