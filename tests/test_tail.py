"""recorder/tail.py: following a trial file while it grows, against the whole-file reader."""

from __future__ import annotations

import random
import threading
import time
from pathlib import Path

import pytest

from recorder import contract
from recorder.errors import ScanError
from recorder.mcapscan import MAGIC, scan_file
from recorder.tail import McapTail, TailMessage
from recorder.writer import TrialWriter

from .conftest import SAMPLES

FINISHED = sorted(SAMPLES.glob("2026*.mcap"))[:4]
UNFINISHED = SAMPLES / "unfinished_speed_bump_20g_lqr.mcap"


def _whole(path: Path) -> list[tuple[str, int, int, bytes]]:
    """Every message of the file in file order, as the whole-file reader sees them."""
    out: list[tuple[int, int, int, bytes]] = []

    def sink(cid: int, _seq: int, log: int, pub: int, data: memoryview) -> None:
        out.append((cid, log, pub, bytes(data)))

    scan = scan_file(str(path), seq_sink=sink)
    return [(scan.channels[c].topic, lt, pt, d) for c, lt, pt, d in out]


def _as_tuples(msgs: list[TailMessage]) -> list[tuple[str, int, int, bytes]]:
    return [(m.topic, m.log_time, m.publish_time, m.data) for m in msgs]


@pytest.mark.parametrize("src", [*FINISHED, UNFINISHED], ids=lambda p: p.name)
def test_a_file_copied_in_random_pieces_reads_as_the_whole_file(src: Path, tmp_path: Path) -> None:
    data = src.read_bytes()
    dst = tmp_path / "growing.mcap"
    dst.write_bytes(b"")
    rng = random.Random(src.name)
    got: list[TailMessage] = []
    finished_at = None
    with McapTail(dst) as tail, dst.open("ab") as f:
        off = 0
        while off < len(data):
            n = rng.choice((1, 7, 9, 100, 4096, 30_000))
            f.write(data[off : off + n])
            f.flush()
            off += n
            got += tail.poll()
            if tail.finished and finished_at is None:
                finished_at = off
        got += tail.poll()
        assert not tail.behind()
        assert tail.warnings == []
    assert _as_tuples(got) == _whole(src)
    if src == UNFINISHED:
        assert finished_at is None
    else:
        assert finished_at is not None and finished_at >= len(data)  # not before the magic


def test_max_bytes_reads_a_long_file_in_steps(tmp_path: Path) -> None:
    src = FINISHED[0]
    with McapTail(src) as tail:
        got: list[TailMessage] = []
        polls = 0
        while not tail.finished:
            got += tail.poll(max_bytes=5000)
            polls += 1
            assert polls < 10_000
    assert polls > src.stat().st_size // 5000 - 1
    assert _as_tuples(got) == _whole(src)


def test_want_keeps_only_the_topics_asked_for_and_knows_every_channel() -> None:
    with McapTail(FINISHED[0], want=lambda t: t == contract.TELEMETRY.name) as tail:
        got = tail.poll()
        assert tail.finished
    assert got and {m.topic for m in got} == {contract.TELEMETRY.name}
    assert len(got) == sum(1 for t, *_ in _whole(FINISHED[0]) if t == contract.TELEMETRY.name)
    topics = {c.topic for c in tail.channels.values()}
    assert {contract.TELEMETRY.name, contract.TRIAL_EVENT.name} <= topics
    assert contract.META_TRIAL in tail.metadata


def test_a_live_writer_is_followed_chunk_by_chunk(tmp_path: Path) -> None:
    """The real writer in another thread: messages come as chunks close, the end at the footer."""
    path = tmp_path / "live.mcap"
    w = TrialWriter(path, flush_interval_s=0.05)
    sent: list[int] = []

    def write() -> None:
        for i in range(60):
            now = time.time_ns()
            msg = {"t_robot_ms": i, "seq": i % 256, "pitch_deg": 0.5, "pwm_left": 1, "pwm_right": 2}
            w.write(contract.TELEMETRY.name, msg, now, now)
            sent.append(now)
            w.maybe_flush(now)
            time.sleep(0.005)
        w.close()

    t = threading.Thread(target=write)
    with McapTail(path) as tail:
        t.start()
        got: list[TailMessage] = []
        batches = 0
        deadline = time.monotonic() + 30
        while not tail.finished and time.monotonic() < deadline:
            new = tail.poll()
            batches += bool(new)
            got += new
            time.sleep(0.01)
        t.join()
        assert tail.finished
    assert [m.log_time for m in got] == sent
    assert batches >= 3  # it arrived chunk by chunk, not at the end


def test_damaged_bytes_are_skipped_and_named(tmp_path: Path) -> None:
    data = bytearray(FINISHED[0].read_bytes())
    whole = _whole(FINISHED[0])
    # garbage between two records, well inside the data section
    scan = scan_file(str(FINISHED[0]))
    assert scan.data_end_offset is not None
    cut = len(MAGIC)
    with McapTail(FINISHED[0]) as t:  # find a record boundary: after the first poll's records
        t.poll(max_bytes=scan.data_end_offset // 2)
        cut = t.offset
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data[:cut]) + b"\xff" * 300 + bytes(data[cut:]))
    with McapTail(bad) as tail:
        got = tail.poll()
        assert tail.finished
    assert any("damaged data at byte" in w for w in tail.warnings), tail.warnings
    assert f"at byte {cut}" in " ".join(tail.warnings)  # the file's offset, not the buffer's
    assert _as_tuples(got) == whole  # garbage between records loses nothing


def test_not_an_mcap_file_a_shrinking_file_and_a_folder_are_errors(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello, this is not MCAP at all")
    with McapTail(junk) as tail, pytest.raises(ScanError, match="bad magic"):
        tail.poll()
    short = tmp_path / "short.mcap"
    short.write_bytes(FINISHED[0].read_bytes()[:5000])
    with McapTail(short) as tail:
        tail.poll()
        short.write_bytes(b"")
        with pytest.raises(ScanError, match="shrank"):
            tail.poll()
    with pytest.raises(ScanError, match="not a regular file"):
        McapTail(tmp_path)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with McapTail(empty) as tail:
        assert tail.poll() == [] and not tail.finished and not tail.behind()
