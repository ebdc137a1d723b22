"""The TWIP/1 decoder: every kind of bad input is counted, never fatal; splits don't matter."""

from __future__ import annotations

import pytest

from recorder.csv_mode import CsvDecoder
from recorder.protocol import (
    MAX_LINE,
    CommandAck,
    Decoder,
    RobotEvent,
    RobotText,
    Telemetry,
    checksum,
    encode_ack,
    encode_event,
    encode_telemetry,
)


def frames(d: Decoder, data: bytes) -> list:
    return [f for f in d.feed(data) if not isinstance(f, RobotText)]


def test_checksum_is_nmea_xor() -> None:
    # NMEA's classic example body and its published checksum
    assert checksum(b"GPGLL,5300.97914,N,00259.98174,E,125926,A") == 0x28
    assert (
        encode_telemetry(1, 2, 0.5, 3, -4)
        == b"$T,1,2,0.50,3,-4*" + b"%02X" % checksum(b"T,1,2,0.50,3,-4") + b"\r\n"
    )


def test_all_frame_kinds_round_trip() -> None:
    data = (
        encode_telemetry(1000, 0, -1.25, -120, 118)
        + encode_telemetry(1040, 1, 2.5, 10, 12, 33.5)
        + encode_telemetry(1080, 2, 2.5, 10, 12, -3.0, 1400, -7)
        + encode_event(1100, 3, "LIFT", "payload, 20 g")
        + encode_ack(1120, 4, "F")
    )
    d = Decoder()
    out = frames(d, data)
    assert out[0] == Telemetry(1000, 0, -1.25, -120, 118)
    assert out[1].pitch_rate_dps == 33.5 and out[1].enc_left is None
    assert (out[2].enc_left, out[2].enc_right) == (1400, -7)
    assert out[3] == RobotEvent(1100, 3, "LIFT", "payload, 20 g")
    assert out[4] == CommandAck(1120, 4, "F")
    assert d.stats.frames_ok == 5 and d.stats.errors == 0 and d.stats.lost_frames == 0


def stream() -> tuple[bytes, int]:
    parts = [
        b"boot text: MPU6050 ok\r\n",
        encode_telemetry(5, 0, 0.0, 0, 0),
        b"\x00\xff\x13garbage\n",
        encode_telemetry(45, 1, 1.0, 5, 5),
        b"xx" + encode_telemetry(85, 2, 1.5, 6, 6),  # junk before '$': frame still read
        b"$T,125,3,1.0,5,5*00\r\n",  # bad checksum
        encode_telemetry(165, 4, 2.0, 7, 7),
    ]
    return b"".join(parts), 4


@pytest.mark.parametrize("chunk", [1, 2, 3, 7, 64, 10_000])
def test_any_split_gives_the_same_frames(chunk: int) -> None:
    data, n_ok = stream()
    whole = Decoder()
    ref = whole.feed(data)
    d = Decoder()
    got = []
    for i in range(0, len(data), chunk):
        got += d.feed(data[i : i + chunk])
    assert got == ref
    assert d.stats == whole.stats
    assert d.stats.frames_ok == n_ok
    assert d.stats.bad_checksum == 1
    assert d.stats.malformed == 2  # the binary garbage line, the junk prefix
    assert d.stats.text_lines == 1
    assert d.stats.lost_frames == 1  # seq 3 was the corrupt frame


def test_split_at_every_byte_position() -> None:
    data, _ = stream()
    ref = Decoder().feed(data)
    for i in range(len(data) + 1):
        d = Decoder()
        assert d.feed(data[:i]) + d.feed(data[i:]) == ref, i


def test_unchecked_lines_accepted_and_counted_strict_rejects() -> None:
    line = b"$T,10,0,1.5,3,4\r\n"
    d = Decoder()
    (f,) = frames(d, line)
    assert f.checked is False and f.pitch_deg == 1.5
    assert d.stats.unchecked == 1 and d.stats.frames_ok == 1
    s = Decoder(strict=True)
    assert frames(s, line) == []
    assert s.stats.malformed == 1 and s.stats.frames_ok == 0


@pytest.mark.parametrize(
    "bad",
    [
        b"$T,10,0,1.5,3*",  # star without checksum
        b"$T,10,0,1.5,3,4*G1",  # non-hex checksum
        b"$T,10,0,abc,3,4",  # not a number
        b"$T,10,0,1.5,300,4",  # PWM out of range
        b"$T,10,256,1.5,3,4",  # seq out of range
        b"$T,-1,0,1.5,3,4",  # negative millis
        b"$T,10,0,1.5,3,4,1.0,5",  # 8 fields
        b"$T,10,0,nan,3,4",
        b"$Q,10,0,1",  # unknown type
        b"$E,10,0,lower,text",  # event word must be upper case
        b"$A,10,0,FF",  # command is one byte
        b"$",
    ],
)
def test_malformed_frames_are_counted(bad: bytes) -> None:
    d = Decoder()
    assert frames(d, bad + b"\r\n") == []
    assert d.stats.malformed == 1, d.stats


def test_frame_interrupted_by_new_dollar_resyncs() -> None:
    d = Decoder()
    out = frames(d, b"$T,1,0,1." + encode_telemetry(2, 1, 0.0, 0, 0))
    assert len(out) == 1 and out[0].t_ms == 2
    assert d.stats.malformed == 1


def test_overlong_lines_are_discarded_and_decoding_resumes() -> None:
    long = b"$T," + b"1" * (MAX_LINE + 10) + b"\r\n"
    d = Decoder()
    out = frames(d, long + encode_telemetry(3, 0, 0.0, 0, 0))
    assert [f.t_ms for f in out] == [3]
    assert d.stats.overlong == 1
    # a long line with no newline at all does not grow the buffer without bound
    d2 = Decoder()
    for _ in range(1000):
        d2.feed(b"A" * 100)
    assert len(d2._buf) <= MAX_LINE + 1
    assert frames(d2, b"\n" + encode_telemetry(4, 0, 0.0, 0, 0))[0].t_ms == 4
    assert d2.stats.overlong == 1
    # exactly at the limit is fine
    body = b"E,1,0,NOTE," + b"x" * (MAX_LINE - 1 - len(b"E,1,0,NOTE,") - 3)
    ok = b"$" + body + b"*%02X" % checksum(body)
    assert len(ok) == MAX_LINE
    assert len(frames(Decoder(), ok + b"\n")) == 1


def test_sequence_gaps_and_wraparound() -> None:
    d = Decoder()
    seqs = [250, 251, 252, 255, 0, 1, 5]  # gaps: 2 (253, 254) + 3 (2, 3, 4)
    data = b"".join(encode_telemetry(10 * i, s, 0.0, 0, 0) for i, s in enumerate(seqs))
    frames(d, data)
    assert d.stats.lost_frames == 5


def test_millis_wrap_is_not_a_reboot_but_restart_is() -> None:
    top = 2**32 - 20
    d = Decoder()
    frames(d, encode_telemetry(top, 0, 0, 0, 0) + encode_telemetry(top + 40, 1, 0, 0, 0))
    assert d.stats.reboots == 0 and d.stats.lost_frames == 0
    # reboot: millis and seq restart, no gap counted across it
    frames(d, encode_event(3, 0, "BOOT") + encode_telemetry(43, 1, 0, 0, 0))
    assert d.stats.reboots == 1 and d.stats.lost_frames == 0


def test_csv_mode_maps_columns_and_keeps_text() -> None:
    d = CsvDecoder(("t_ms", "pitch_deg", "_", "pwm_l", "pwm_r"))
    out = d.feed(b"Calibrating...\r\n100,1.5,9,-20,22\n200,2.0,9\nabc,1,2,3,4\n")
    tel = [f for f in out if isinstance(f, Telemetry)]
    text = [f.text for f in out if isinstance(f, RobotText)]
    assert tel == [Telemetry(100, 0, 1.5, -20, 22, checked=False)]
    assert text == ["Calibrating...", "200,2.0,9", "abc,1,2,3,4"]
    with pytest.raises(ValueError, match="pwm_l"):
        CsvDecoder(("t_ms", "pitch_deg"))
