"""Property-based tests of the decoder (hypothesis) and a fuzz run of random bytes."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from recorder.csv_mode import CsvDecoder
from recorder.protocol import (
    CommandAck,
    Decoder,
    RobotEvent,
    RobotText,
    Telemetry,
    encode_ack,
    encode_event,
    encode_telemetry,
)

telemetry = st.builds(
    Telemetry,
    st.integers(0, 2**32 - 1),
    st.integers(0, 255),
    st.floats(-180, 180, allow_nan=False).map(lambda x: round(x, 2)),
    st.integers(-255, 255),
    st.integers(-255, 255),
)
events = st.builds(
    RobotEvent,
    st.integers(0, 2**32 - 1),
    st.integers(0, 255),
    st.sampled_from(["BOOT", "LIFT", "GRIP", "TIP", "LOWBAT", "X_1"]),
    st.text(
        st.characters(min_codepoint=32, max_codepoint=126, blacklist_characters="$*"), max_size=40
    ),
)
acks = st.builds(
    CommandAck, st.integers(0, 2**32 - 1), st.integers(0, 255), st.sampled_from(list("FBLRSGOUD"))
)
frames = st.one_of(telemetry, events, acks)
# garbage that cannot complete or start a frame: no '$' and no newline
garbage = st.binary(max_size=60).map(lambda b: b.replace(b"$", b"").replace(b"\n", b""))


def encode(f: Telemetry | RobotEvent | CommandAck) -> bytes:
    if isinstance(f, Telemetry):
        return encode_telemetry(f.t_ms, f.seq, f.pitch_deg, f.pwm_left, f.pwm_right)
    if isinstance(f, RobotEvent):
        return encode_event(f.t_ms, f.seq, f.code, f.text)
    return encode_ack(f.t_ms, f.seq, f.command)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2000), st.integers(1, 64))
def test_arbitrary_bytes_never_raise(data: bytes, chunk: int) -> None:
    d = Decoder()
    for i in range(0, len(data), chunk):
        for f in d.feed(data[i : i + chunk]):
            assert isinstance(f, Telemetry | RobotEvent | CommandAck | RobotText)
    assert d.stats.bytes == len(data)
    c = CsvDecoder(("t_ms", "pitch_deg", "pwm_l", "pwm_r"))
    c.feed(data)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(garbage, frames), max_size=25), st.integers(1, 50))
def test_valid_frames_among_any_garbage_are_all_recovered(
    items: list[tuple[bytes, Telemetry | RobotEvent | CommandAck]], chunk: int
) -> None:
    # garbage lines end with a newline, so a frame always starts a line; seq in order
    items = [(g, replace(f, seq=i)) for i, (g, f) in enumerate(items)]
    data = b"".join(g + b"\n" + encode(f) for g, f in items)
    d = Decoder()
    got = []
    for i in range(0, len(data), chunk):
        got += [f for f in d.feed(data[i : i + chunk]) if not isinstance(f, RobotText)]
    assert got == [f for _, f in items]


@settings(max_examples=200, deadline=None)
@given(st.lists(frames, min_size=1, max_size=20), st.binary(max_size=30))
def test_garbage_glued_before_a_frame_on_its_line_does_not_hide_it(
    fs: list[Telemetry | RobotEvent | CommandAck], junk: bytes
) -> None:
    junk = junk.replace(b"\n", b"").replace(b"$", b"")
    fs = [replace(f, seq=i) for i, f in enumerate(fs)]
    data = b"".join(junk + encode(f) for f in fs)
    got = [f for f in Decoder().feed(data) if not isinstance(f, RobotText)]
    assert got == fs


def test_fuzz_a_million_random_bytes() -> None:
    rng = np.random.default_rng(1234)
    d = Decoder()
    total = 0
    for i in range(100):
        valid = encode_telemetry(40 * i, i, 3.0, 4, 5)  # a new frame each time, not a copy
        block = rng.integers(0, 256, 10_000, dtype=np.uint8).tobytes()
        # sprinkle protocol-looking bytes so the parser's deeper paths run too
        block = block.replace(b"\x24", b"$T,").replace(b"\x0a", b"*1F\n") + valid
        for j in range(0, len(block), 997):
            d.feed(block[j : j + 997])
        total += len(block)
    assert total >= 1_000_000
    assert d.stats.bytes == total
    assert d.stats.frames_ok >= 100  # every planted frame after the noise got through
    assert len(d._buf) <= 129


@settings(max_examples=200, deadline=None)
@given(st.integers(2, 600), st.data())
def test_swaps_and_copies_are_counted_as_such_and_nothing_is_lost(
    n: int, data: st.DataObject
) -> None:
    sent = [encode_telemetry(1_000 + 40 * i, i % 256, 0.0, 0, 0) for i in range(n)]
    swap_at = data.draw(st.sets(st.integers(0, n - 2), max_size=n // 3))
    copy_at = data.draw(st.sets(st.integers(0, n - 1), max_size=n // 3))
    order = list(range(n))
    swaps = 0
    i = 0
    while i < n - 1:
        if i in swap_at:
            order[i], order[i + 1] = order[i + 1], order[i]
            swaps += 1
            i += 2
        else:
            i += 1
    wire = []
    for pos, k in enumerate(order):
        wire.append(sent[k])
        if pos in copy_at:
            wire.append(sent[k])  # the same frame again
    chunk = data.draw(st.integers(1, 80))
    blob = b"".join(wire)
    d = Decoder()
    got = []
    for j in range(0, len(blob), chunk):
        got += d.feed(blob[j : j + chunk])
    assert sorted(f.t_ms for f in got) == [1_000 + 40 * i for i in range(n)]  # each once
    assert d.stats.reordered == swaps
    assert d.stats.duplicate == len(copy_at)
    assert d.stats.lost_frames == 0 and d.stats.reboots == 0
    assert sum(f.late for f in got) == swaps


@settings(max_examples=200, deadline=None)
@given(st.integers(3, 240), st.data())
def test_lost_frames_are_exactly_the_frames_missing_between_the_first_and_last(
    n: int, data: st.DataObject
) -> None:
    dropped = data.draw(st.sets(st.integers(1, n - 2), max_size=n - 2))
    blob = b"".join(
        encode_telemetry(40 * i, i % 256, 0.0, 0, 0) for i in range(n) if i not in dropped
    )
    d = Decoder()
    d.feed(blob)
    assert d.stats.lost_frames == len(dropped)
    assert d.stats.reordered == d.stats.duplicate == d.stats.reboots == 0


@settings(max_examples=200, deadline=None)
@given(st.integers(5, 400), st.data())
def test_isolated_backward_glitches_never_stretch_the_time_axis(
    n: int, data: st.DataObject
) -> None:
    from recorder.robot_time import RobotClock, robot_seconds

    ms = 100_000 + 40 * np.arange(n)
    spots = data.draw(st.sets(st.integers(1, n - 2), max_size=n // 4))
    spots = {s for s in spots if s - 1 not in spots}  # isolated: the next sample is good
    for s in spots:
        ms[s] = data.draw(st.integers(0, int(ms[s - 1]) - 1))
    host = (
        10**18
        + 40_000_000 * np.arange(n)
        + np.array(data.draw(st.lists(st.integers(0, 5_000_000), min_size=n, max_size=n)))
    )
    t = robot_seconds(ms, host)
    assert t[-1] == (ms[-1] - ms[0]) / 1000
    rc = RobotClock()
    for v in ms:
        rc.observe(int(v))
    assert rc.reboots == 0
