"""The TWIP/1 serial protocol of docs/protocol.md: a pure incremental decoder and the encoder.

The decoder takes bytes in any split and returns frames; it never raises on
input and counts everything it rejects. It has no I/O, no clock and no threads,
so it is tested byte by byte without hardware.

Choices the contract leaves open, made here (also in docs/protocol.md):

- The 128-byte limit applies to the line without its `\\r\\n`.
- `frames_ok` counts every accepted frame; `unchecked` is the subset that had
  no `*CS` (accepted unless `strict`).
- A printable line without `$` is robot text (`text_lines`, `/robot/text`);
  non-printable bytes outside a frame, junk before a `$`, and a frame cut short
  by a new `$` are `malformed`.
- `seq` gaps among accepted frames are `lost_frames`. A backwards jump of
  `t_ms` that is not a 32-bit wrap, or a `BOOT` event, is a reboot: the `seq`
  expectation restarts and no gap is counted across it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import reduce
from operator import xor
from typing import Final

from recorder.robot_time import WRAP_MS, is_reboot

MAX_LINE: Final = 128
# A backwards step of t_ms counts as a wrap only from the top of the range.
_HEX: Final = frozenset(b"0123456789abcdefABCDEF")
# The tail of a frame whose start was lost (e.g. a half line after a reconnect).
_FRAGMENT: Final = re.compile(rb"\*[0-9A-Fa-f]{2}$")


@dataclass(frozen=True, slots=True)
class Telemetry:
    t_ms: int
    seq: int
    pitch_deg: float
    pwm_left: int
    pwm_right: int
    pitch_rate_dps: float | None = None
    enc_left: int | None = None
    enc_right: int | None = None
    checked: bool = True


@dataclass(frozen=True, slots=True)
class RobotEvent:
    t_ms: int
    seq: int
    code: str
    text: str = ""
    checked: bool = True


@dataclass(frozen=True, slots=True)
class CommandAck:
    t_ms: int
    seq: int
    command: str
    checked: bool = True


@dataclass(frozen=True, slots=True)
class RobotText:
    text: str


Frame = Telemetry | RobotEvent | CommandAck | RobotText


@dataclass(slots=True)
class LinkCounters:
    """Cumulative counters, as published on `/link/stats`."""

    bytes: int = 0
    frames_ok: int = 0
    unchecked: int = 0
    bad_checksum: int = 0
    malformed: int = 0
    overlong: int = 0
    lost_frames: int = 0
    text_lines: int = 0
    reboots: int = 0

    @property
    def errors(self) -> int:
        return self.bad_checksum + self.malformed + self.overlong

    def as_dict(self) -> dict[str, int]:
        return {
            "bytes": self.bytes,
            "frames_ok": self.frames_ok,
            "unchecked": self.unchecked,
            "bad_checksum": self.bad_checksum,
            "malformed": self.malformed,
            "overlong": self.overlong,
            "lost_frames": self.lost_frames,
            "text_lines": self.text_lines,
        }


def checksum(body: bytes) -> int:
    """XOR of every byte between `$` and `*` (NMEA 0183 style)."""
    return reduce(xor, body, 0)


class _Invalid(Exception):
    """A frame whose fields do not parse (internal: becomes `malformed`)."""


def _int(b: bytes, lo: int, hi: int) -> int:
    # int() accepts "+5", " 5" and "5_0"; the wire format is plain digits.
    s = b[1:] if b[:1] == b"-" else b
    if not s.isdigit():
        raise _Invalid
    v = int(b)
    if not lo <= v <= hi:
        raise _Invalid
    return v


def _float(b: bytes) -> float:
    try:
        v = float(b)
    except ValueError:
        raise _Invalid from None
    if v != v or v in (float("inf"), float("-inf")) or b[:1] not in b"-0123456789.":
        raise _Invalid
    return v


def _parse_body(body: bytes, checked: bool) -> Frame:
    fields = body.split(b",")
    kind = fields[0]
    n = len(fields)
    if kind == b"T":
        if n not in (6, 7, 9):
            raise _Invalid
        rate = _float(fields[6]) if n >= 7 else None
        enc_l = _int(fields[7], -(2**31), 2**31 - 1) if n == 9 else None
        enc_r = _int(fields[8], -(2**31), 2**31 - 1) if n == 9 else None
        return Telemetry(
            _int(fields[1], 0, WRAP_MS - 1),
            _int(fields[2], 0, 255),
            _float(fields[3]),
            _int(fields[4], -255, 255),
            _int(fields[5], -255, 255),
            rate,
            enc_l,
            enc_r,
            checked,
        )
    if kind == b"E":
        if n < 4:
            raise _Invalid
        code = fields[3]
        if not (code.replace(b"_", b"").isalnum() and code.isupper() and code.isascii()):
            raise _Invalid
        text = b",".join(fields[4:])
        if not text.isascii():
            raise _Invalid
        return RobotEvent(
            _int(fields[1], 0, WRAP_MS - 1),
            _int(fields[2], 0, 255),
            code.decode(),
            text.decode(),
            checked,
        )
    if kind == b"A":
        if n != 4 or len(fields[3]) != 1 or not fields[3].isalpha():
            raise _Invalid
        return CommandAck(
            _int(fields[1], 0, WRAP_MS - 1), _int(fields[2], 0, 255), fields[3].decode(), checked
        )
    raise _Invalid


def _printable(line: bytes) -> bool:
    return line.isascii() and all(32 <= c < 127 or c == 9 for c in line)


class Decoder:
    """Incremental TWIP/1 decoder: `feed(bytes) -> list[Frame]`, counters in `stats`."""

    def __init__(self, strict: bool = False) -> None:
        self.strict = strict
        self.stats = LinkCounters()
        self._buf = bytearray()
        self._discarding = False  # inside an overlong line, until '\n' or '$'
        self._last_seq: int | None = None
        self._last_t_ms: int | None = None

    def reset_sequence(self) -> None:
        """Forget the `seq` expectation (after a reconnect: no gap is known)."""
        self._last_seq = None

    def reset(self) -> None:
        """After a reconnect: drop the partial line and the `seq` expectation."""
        self._buf.clear()
        self._discarding = False
        self._last_seq = None

    def feed(self, data: bytes) -> list[Frame]:
        self.stats.bytes += len(data)
        out: list[Frame] = []
        buf = self._buf
        buf += data
        start = 0
        while True:
            nl = buf.find(b"\n", start)
            if nl < 0:
                break
            line = bytes(buf[start:nl])
            start = nl + 1
            if self._discarding:
                self._discarding = False
                cut = line.find(b"$")
                if cut < 0:
                    continue
                line = line[cut:]
            self._line(line, out)
        del buf[:start]
        if len(buf) > MAX_LINE + 1:
            self._overflow()
        return out

    def _overflow(self) -> None:
        """The pending partial line grew past the limit: it is discarded (counted once).

        Decoding resynchronises at a later `$` in the pending bytes, if there is
        one close enough to the end to start a frame, else at the next `\n` or `$`.
        """
        buf = self._buf
        if not self._discarding:
            self.stats.overlong += 1
        cut = buf.rfind(b"$", 1)
        if cut > 0 and len(buf) - cut <= MAX_LINE + 1:
            del buf[:cut]
            self._discarding = False
        else:
            buf.clear()
            self._discarding = True

    def _line(self, line: bytes, out: list[Frame]) -> None:
        if line.endswith(b"\r"):
            line = line[:-1]
        if not line:
            return
        parts = line.split(b"$")
        prefix = parts[0]
        if len(parts) == 1:
            self._text(prefix, out)
            return
        # junk before the first '$', and frames interrupted by a new '$'
        self.stats.malformed += (1 if prefix else 0) + len(parts) - 2
        self._frame(parts[-1], out)

    def _text(self, line: bytes, out: list[Frame]) -> None:
        if len(line) > MAX_LINE:
            self.stats.overlong += 1
        elif _printable(line) and not _FRAGMENT.search(line):
            self.stats.text_lines += 1
            out.append(RobotText(line.decode()))
        else:
            self.stats.malformed += 1

    def _frame(self, frame: bytes, out: list[Frame]) -> None:
        st = self.stats
        if len(frame) + 1 > MAX_LINE:
            st.overlong += 1
            return
        star = frame.rfind(b"*")
        if star >= 0:
            cs = frame[star + 1 :]
            if len(cs) != 2 or not (cs[0] in _HEX and cs[1] in _HEX):
                st.malformed += 1
                return
            body = frame[:star]
            if checksum(body) != int(cs, 16):
                st.bad_checksum += 1
                return
            checked = True
        else:
            if self.strict:
                st.malformed += 1
                return
            body = frame
            checked = False
        try:
            parsed = _parse_body(body, checked)
        except (_Invalid, ValueError, UnicodeDecodeError):
            st.malformed += 1
            return
        assert not isinstance(parsed, RobotText)
        self._track(parsed)
        st.frames_ok += 1
        if not checked:
            st.unchecked += 1
        out.append(parsed)

    def _track(self, f: Telemetry | RobotEvent | CommandAck) -> None:
        last_t = self._last_t_ms
        rebooted = (isinstance(f, RobotEvent) and f.code == "BOOT") or is_reboot(last_t, f.t_ms)
        if rebooted and last_t is not None:
            self.stats.reboots += 1
        self._last_t_ms = f.t_ms
        if self._last_seq is not None and not rebooted:
            self.stats.lost_frames += (f.seq - self._last_seq - 1) % 256
        self._last_seq = f.seq


# ----------------------------------------------------------------------------- encoder


def _frame_bytes(body: str) -> bytes:
    raw = body.encode()
    return b"$" + raw + b"*%02X\r\n" % checksum(raw)


def encode_telemetry(
    t_ms: int,
    seq: int,
    pitch_deg: float,
    pwm_left: int,
    pwm_right: int,
    pitch_rate_dps: float | None = None,
    enc_left: int | None = None,
    enc_right: int | None = None,
) -> bytes:
    body = f"T,{t_ms % WRAP_MS},{seq % 256},{pitch_deg:.2f},{pwm_left},{pwm_right}"
    if pitch_rate_dps is not None:
        body += f",{pitch_rate_dps:.1f}"
        if enc_left is not None and enc_right is not None:
            body += f",{enc_left},{enc_right}"
    return _frame_bytes(body)


def encode_event(t_ms: int, seq: int, code: str, text: str = "") -> bytes:
    body = f"E,{t_ms % WRAP_MS},{seq % 256},{code}"
    if text:
        body += f",{text}"
    return _frame_bytes(body)


def encode_ack(t_ms: int, seq: int, command: str) -> bytes:
    return _frame_bytes(f"A,{t_ms % WRAP_MS},{seq % 256},{command}")
