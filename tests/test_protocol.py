"""The TWIP/1 decoder: every kind of bad input is counted, never fatal; splits don't matter."""

from __future__ import annotations

import math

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


# ----------------------------------------------------------------- finite, plausible numbers


def raw(body: bytes) -> bytes:
    return b"$" + body + b"*%02X\r\n" % checksum(body)


@pytest.mark.parametrize(
    "body",
    [
        b"T,10,0,nan,3,4",
        b"T,10,0,NaN,3,4",
        b"T,10,0,inf,3,4",
        b"T,10,0,-inf,3,4",
        b"T,10,0,-Infinity,3,4",
        b"T,10,0,1e308,3,4",
        b"T,10,0,1e999,3,4",  # overflows to inf
        b"T,10,0,180.01,3,4",  # pitch beyond +-180
        b"T,10,0,-181,3,4",
        b"T,10,0,1.0,3,4,5000.5",  # pitch rate beyond +-5000
        b"T,10,0,1.0,3,4,nan",
        b"T,10,0,1.0,3,4,-inf",
        b"T,10,0,1.0,3,4,1.0,2147483648,0",  # encoder beyond 32-bit signed
        b"T,10,0,1.0,3,4,1.0,0,-2147483649",
        b"T,10,0,1.0,-256,4",
    ],
)
def test_non_finite_and_implausible_values_are_malformed(body: bytes) -> None:
    d = Decoder()
    assert frames(d, raw(body)) == []
    assert d.stats.malformed == 1 and d.stats.frames_ok == 0, d.stats


def test_the_edges_of_each_range_are_accepted() -> None:
    d = Decoder()
    out = frames(
        d,
        raw(b"T,10,0,180,255,-255,5000,2147483647,-2147483648")
        + raw(b"T,50,1,-180.0,0,0,-5000.0")
        + raw(b"T,90,2,1e2,0,0"),
    )
    assert [f.pitch_deg for f in out] == [180.0, -180.0, 100.0]
    assert (out[0].pitch_rate_dps, out[0].enc_left, out[0].enc_right) == (
        5000.0,
        2**31 - 1,
        -(2**31),
    )
    assert d.stats.malformed == 0


# ----------------------------------------------------------------- duplicates and reordering


def tel(t_ms: int, seq: int, pitch: float = 0.0) -> bytes:
    return encode_telemetry(t_ms, seq, pitch, 0, 0)


def test_an_identical_repeated_frame_is_a_dropped_duplicate_not_255_lost() -> None:
    d = Decoder()
    out = frames(d, tel(0, 0) + tel(40, 1) + tel(40, 1) + tel(80, 2))
    assert [f.seq for f in out] == [0, 1, 2]
    assert (d.stats.duplicate, d.stats.lost_frames, d.stats.reordered) == (1, 0, 0)
    assert d.stats.frames_ok == 3  # frames passed on


def test_a_copy_of_an_older_frame_is_dropped_too() -> None:
    d = Decoder()
    out = frames(d, tel(0, 0) + tel(40, 1) + tel(80, 2) + tel(120, 3) + tel(40, 1) + tel(160, 4))
    assert [f.seq for f in out] == [0, 1, 2, 3, 4]
    assert (d.stats.duplicate, d.stats.lost_frames, d.stats.reordered, d.stats.reboots) == (
        1,
        0,
        0,
        0,
    )


def test_a_new_frame_with_a_repeated_seq_is_kept_and_counted() -> None:
    # e.g. firmware whose seq does not advance: new samples, one number
    d = Decoder()
    out = frames(d, tel(0, 7) + tel(40, 7) + tel(80, 7))
    assert [f.t_ms for f in out] == [0, 40, 80]
    assert (d.stats.duplicate, d.stats.lost_frames) == (2, 0)


def test_a_swapped_pair_is_reordered_not_254_lost() -> None:
    d = Decoder()
    out = frames(d, tel(0, 0) + tel(40, 1) + tel(120, 3) + tel(80, 2) + tel(160, 4))
    assert [f.seq for f in out] == [0, 1, 3, 2, 4]
    assert [f.late for f in out] == [False, False, False, True, False]
    assert (d.stats.reordered, d.stats.lost_frames, d.stats.duplicate) == (1, 0, 0)
    assert d.stats.reboots == 0


def test_a_frame_late_by_more_than_the_window_is_not_reordered() -> None:
    d = Decoder()
    frames(d, b"".join(tel(40 * s, s) for s in range(12)))
    frames(d, tel(40 * 2, 2))  # 9 behind: an old copy beyond the window
    assert d.stats.reordered == 0 and d.stats.duplicate == 0
    assert d.stats.lost_frames == 246  # counted as a forward gap, as before


def test_lost_frames_count_real_forward_gaps_across_the_seq_wrap() -> None:
    d = Decoder()
    frames(d, tel(0, 254) + tel(40, 255) + tel(160, 2) + tel(200, 3))
    assert d.stats.lost_frames == 2 and d.stats.reordered == 0


def test_a_duplicated_boot_event_is_one_reboot() -> None:
    d = Decoder()
    frames(d, tel(60_000, 50) + encode_event(3, 0, "BOOT") + encode_event(3, 0, "BOOT"))
    frames(d, tel(43, 1))
    assert (d.stats.reboots, d.stats.duplicate, d.stats.lost_frames) == (1, 1, 0)


# ----------------------------------------------------------------- robot time on the link


def test_a_backward_t_ms_glitch_is_not_a_reboot() -> None:
    d = Decoder()
    out = frames(d, tel(60_000, 0) + tel(60_040, 1) + tel(17, 2) + tel(60_120, 3) + tel(60_160, 4))
    assert len(out) == 5  # the bad sample is passed on; the analysis places it
    assert (d.stats.reboots, d.stats.lost_frames, d.stats.reordered) == (0, 0, 0)


def test_a_reboot_without_boot_is_detected_when_the_low_time_persists() -> None:
    d = Decoder()
    frames(d, b"".join(tel(60_000 + 40 * i, 100 + i) for i in range(5)))
    frames(d, tel(5, 0) + tel(45, 1) + tel(85, 2))  # millis and seq restart
    assert d.stats.reboots == 1
    assert d.stats.lost_frames == 0  # no gap across the reboot
    frames(d, tel(165, 4))
    assert d.stats.lost_frames == 1  # a gap inside the new boot still counts


def test_a_reboot_whose_seq_lands_just_behind_is_still_a_reboot() -> None:
    # the new boot's seq 0..2 is within 8 of the old seq 3, but its time is far behind
    d = Decoder()
    frames(d, tel(60_000, 0) + tel(60_040, 1) + tel(60_080, 2) + tel(60_120, 3))
    frames(d, tel(5, 0) + tel(45, 1) + tel(85, 2))
    assert d.stats.reboots == 1 and d.stats.reordered == 0 and d.stats.lost_frames == 0


def test_csv_rejects_non_finite_and_implausible_values_and_drops_repeats() -> None:
    d = CsvDecoder(("t_ms", "pitch_deg", "pwm_l", "pwm_r", "pitch_rate_dps"))
    data = (
        b"100,nan,1,2,0\n"
        b"140,1.0,1,2,inf\n"
        b"180,-Infinity,1,2,0\n"
        b"220,ovf,1,2,0\n"  # Arduino's Print for a float it cannot show
        b"260,1e308,1,2,0\n"
        b"300,1.0,256,2,0\n"
        b"nan,1.0,1,2,0\n"
        b"1e30,1.0,1,2,0\n"
        b"340,1.0,1,2,6000\n"
        b"380,1.5,1.4,-254.6,12.5\n"
        b"380,1.5,1.4,-254.6,12.5\n"  # the same line again
        b"420,1.5,1.4,-254.6,12.5\n"
        b"not,a,sample\n"
    )
    out = d.feed(data)
    tel_out = [f for f in out if isinstance(f, Telemetry)]
    assert [(f.t_ms, f.seq, f.pwm_left, f.pwm_right) for f in tel_out] == [
        (380, 0, 1, -255),
        (420, 1, 1, -255),
    ]
    assert d.stats.malformed == 9 and d.stats.duplicate == 1 and d.stats.text_lines == 1
    assert all(math.isfinite(f.pitch_deg) for f in tel_out)
