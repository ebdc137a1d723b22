"""The TWIP/1 serial protocol of docs/protocol.md: a pure incremental decoder and the encoder.

The decoder takes bytes in any split and returns frames; it never raises on
input and counts everything it rejects. It has no I/O, no clock and no threads,
so it is tested byte by byte without hardware.

The choices the contract leaves open (the 128-byte limit, what is `malformed`,
the plausible range of each number, duplicates, reordering, lost frames,
glitches and reboots) are documented in docs/protocol.md, "The decoder as
implemented"; robot time follows `recorder.robot_time.RobotClock`.
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, replace
from functools import reduce
from operator import xor
from typing import Final

from recorder.robot_time import WRAP_MS, RobotClock, step_ms

MAX_LINE: Final = 128
# Plausible ranges (inclusive); a value outside is `malformed`.
PITCH_RANGE_DEG: Final = 180.0
RATE_RANGE_DPS: Final = 5000.0
PWM_RANGE: Final = 255
ENC_MIN: Final = -(2**31)
ENC_MAX: Final = 2**31 - 1
# How far back (in seq and in t_ms) a frame may arrive late and still be placed.
SEQ_WINDOW: Final = 8
LATE_MAX_MS: Final = 10_000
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
    late: bool = False  # reordered: arrived after a frame with a later seq


@dataclass(frozen=True, slots=True)
class RobotEvent:
    t_ms: int
    seq: int
    code: str
    text: str = ""
    checked: bool = True
    late: bool = False  # reordered: arrived after a frame with a later seq


@dataclass(frozen=True, slots=True)
class CommandAck:
    t_ms: int
    seq: int
    command: str
    checked: bool = True
    late: bool = False  # reordered: arrived after a frame with a later seq


@dataclass(frozen=True, slots=True)
class RobotText:
    text: str


Frame = Telemetry | RobotEvent | CommandAck | RobotText
_Seqd = Telemetry | RobotEvent | CommandAck  # the frames with a seq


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
    duplicate: int = 0
    reordered: int = 0
    text_lines: int = 0
    reboots: int = 0  # not on /link/stats: the clock's robot_reboots is

    @property
    def errors(self) -> int:
        return self.bad_checksum + self.malformed + self.overlong

    def as_dict(self) -> dict[str, int]:
        return {k: v for k, v in asdict(self).items() if k != "reboots"}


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


def _float(b: bytes, limit: float) -> float:
    """A finite number within ±`limit` (NaN, infinities and `1e308` are refused)."""
    if b[:1] not in b"-0123456789." or not b.isascii():
        raise _Invalid
    try:
        v = float(b)
    except ValueError:
        raise _Invalid from None
    if not -limit <= v <= limit:  # also false for NaN
        raise _Invalid
    return v


def _parse_body(body: bytes, checked: bool) -> Frame:
    fields = body.split(b",")
    kind = fields[0]
    n = len(fields)
    if kind not in (b"T", b"E", b"A") or n < 4:
        raise _Invalid
    t_ms, seq = _int(fields[1], 0, WRAP_MS - 1), _int(fields[2], 0, 255)
    if kind == b"T":
        if n not in (6, 7, 9):
            raise _Invalid
        pitch = _float(fields[3], PITCH_RANGE_DEG)
        pwm_l, pwm_r = (_int(f, -PWM_RANGE, PWM_RANGE) for f in fields[4:6])
        rate = _float(fields[6], RATE_RANGE_DPS) if n >= 7 else None
        enc_l = _int(fields[7], ENC_MIN, ENC_MAX) if n == 9 else None
        enc_r = _int(fields[8], ENC_MIN, ENC_MAX) if n == 9 else None
        return Telemetry(t_ms, seq, pitch, pwm_l, pwm_r, rate, enc_l, enc_r, checked)
    if kind == b"E":
        code = fields[3]
        if not (code.replace(b"_", b"").isalnum() and code.isupper() and code.isascii()):
            raise _Invalid
        text = b",".join(fields[4:])
        if not text.isascii():
            raise _Invalid
        return RobotEvent(t_ms, seq, code.decode(), text.decode(), checked)
    if n != 4 or len(fields[3]) != 1 or not fields[3].isalpha():
        raise _Invalid
    return CommandAck(t_ms, seq, fields[3].decode(), checked)


def _printable(line: bytes) -> bool:
    return line.isascii() and all(32 <= c < 127 or c == 9 for c in line)


class Decoder:
    """Incremental TWIP/1 decoder: `feed(bytes) -> list[Frame]`, counters in `stats`."""

    def __init__(self, strict: bool = False) -> None:
        self.strict = strict
        self.stats = LinkCounters()
        self._buf = bytearray()
        self._discarding = False  # inside an overlong line, until '\n' or '$'
        self.clock = RobotClock()  # robot time, for reboots (shared rule)
        self._front: int | None = None  # the latest seq in sequence
        self._recent: dict[int, _Seqd] = {}  # seq -> last frame, up to SEQ_WINDOW behind
        self._missing: set[int] = set()  # seqs counted lost, up to SEQ_WINDOW behind
        self._held: tuple[_Seqd, int] | None = None  # a frame behind the timeline, its gap

    def reset_sequence(self) -> None:
        """Forget the `seq` expectation (after a reconnect: no gap is known)."""
        self._front = None
        self._recent.clear()
        self._missing.clear()
        self._held = None

    def reset(self) -> None:
        """After a reconnect: drop the partial line and the `seq` expectation."""
        self._buf.clear()
        self._discarding = False
        self.reset_sequence()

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
        kept = self._track(parsed)
        if kept is None:
            return
        st.frames_ok += 1
        if not checked:
            st.unchecked += 1
        out.append(kept)

    def _track(self, f: _Seqd) -> _Seqd | None:
        """`seq` and robot-time bookkeeping; the frame to pass on, or None for a copy."""
        st = self.stats
        front = self._front
        seen = self._recent.get(f.seq)
        if seen is not None and type(seen) is type(f) and seen.t_ms == f.t_ms:
            st.duplicate += 1
            return None
        if isinstance(f, RobotEvent) and f.code == "BOOT":
            before = self.clock.reboots
            self.clock.restart(f.t_ms)
            st.reboots += self.clock.reboots - before
            self.reset_sequence()
            self._advance(f)
            return f
        last_t = self.clock.last_raw_ms
        if (
            front is not None
            and last_t is not None
            and 1 <= (front - f.seq) % 256 <= SEQ_WINDOW
            and -LATE_MAX_MS <= step_ms(last_t, f.t_ms) <= 0
        ):
            st.reordered += 1
            if f.seq in self._missing:
                self._missing.discard(f.seq)
                st.lost_frames -= 1  # it was counted lost, and it came after all
            self._recent[f.seq] = f
            return replace(f, late=True)
        held = self._held
        self._held = None
        _, rebooted = self.clock.observe(f.t_ms)
        if rebooted and held is not None:
            st.reboots += 1
            st.lost_frames = max(0, st.lost_frames - held[1])  # no gap across a reboot
            self.reset_sequence()
            self._advance(held[0])
            front = held[0].seq
        gap = 0
        if front is not None:
            if f.seq == front:
                st.duplicate += 1  # a new frame with a repeated seq: kept
            else:
                gap = (f.seq - front - 1) % 256
                st.lost_frames += gap
                self._missing.update((f.seq - k) % 256 for k in range(1, min(gap, SEQ_WINDOW) + 1))
        if self.clock.behind:
            self._held = (f, gap)
        self._advance(f)
        return f

    def _advance(self, f: _Seqd) -> None:
        self._front = f.seq
        recent = self._recent
        recent[f.seq] = f
        recent.pop((f.seq - SEQ_WINDOW - 1) % 256, None)  # the usual step of 1
        if len(recent) > SEQ_WINDOW + 1 or self._missing:
            keep = {(f.seq - k) % 256 for k in range(SEQ_WINDOW + 1)}
            self._recent = {s: g for s, g in recent.items() if s in keep}
            self._missing &= keep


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
