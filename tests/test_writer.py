"""The trial writer: chunks <= 1 MiB, flushed on time, readable before it is finished."""

from __future__ import annotations

from pathlib import Path

from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

from analysis.loader import load_trial
from recorder import contract
from recorder.writer import CHUNK_LIMIT, TrialWriter


def test_chunks_stay_under_a_mebibyte(tmp_path: Path) -> None:
    p = tmp_path / "t.mcap"
    w = TrialWriter(p, flush_interval_s=3600)
    big = "x" * 20_000
    for i in range(300):
        w.write(contract.ROBOT_TEXT.name, {"text": big}, i, i)
    w.close()
    with open(p, "rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) >= 5
    assert max(c.uncompressed_size for c in chunks) <= CHUNK_LIMIT
    assert all(c.compression == "zstd" for c in chunks)


def test_unfinished_file_is_readable_up_to_the_last_flush(tmp_path: Path) -> None:
    p = tmp_path / "t.mcap"
    w = TrialWriter(p, flush_interval_s=0.5)
    w.metadata("trial", {"scenario": "flat"})
    for i in range(100):
        msg = {
            "t_robot_ms": i * 40,
            "seq": i % 256,
            "pitch_deg": 0.1 * i,
            "pwm_left": 1,
            "pwm_right": 2,
        }
        w.write(contract.TELEMETRY.name, msg, i * 40_000_000, i * 40_000_000)
        w.maybe_flush(i * 40_000_000)
    # simulate kill -9: the stream is never finished
    w._stream.flush()
    tr = load_trial(p)
    assert not tr.finished and any("unfinished" in x for x in tr.warnings)
    n = len(tr.telemetry)
    assert 100 - n <= 0.5 / 0.04 + 1  # at most one flush interval is missing
    w.close()
    with open(p, "rb") as f:
        assert make_reader(f).get_summary() is not None
    assert len(load_trial(p).telemetry) == 100


class FullDisk:
    """A file object that fails like a full disk after `room` bytes."""

    def __init__(self, room: int) -> None:
        self.room = room
        self.n = 0

    def write(self, b: bytes) -> int:
        if self.n + len(b) > self.room:
            import errno

            raise OSError(errno.ENOSPC, "No space left on device")
        self.n += len(b)
        return len(b)

    def tell(self) -> int:
        return self.n

    def flush(self) -> None:
        pass


def test_a_full_disk_is_a_write_error_not_silence() -> None:
    import pytest

    from recorder.core import TrialRecorder
    from recorder.protocol import Decoder, encode_telemetry
    from recorder.writer import WriteError

    w = TrialWriter("full.mcap", flush_interval_s=0.1, stream=FullDisk(20_000))  # type: ignore[arg-type]
    rec = TrialRecorder(w, Decoder())
    with pytest.raises(WriteError, match="No space left"):
        for i in range(100_000):
            rec.feed(encode_telemetry(i * 40, i % 256, 1.0, 2, 3), i * 40_000_000)
    assert i < 100_000 - 1  # it failed early, loudly


def test_non_finite_numbers_become_null_counted_and_loud(tmp_path: Path) -> None:
    import json
    import math
    import warnings

    import pytest

    from recorder.writer import NonFiniteWarning

    p = tmp_path / "nan.mcap"
    w = TrialWriter(p)
    good = {"t_robot_ms": 0, "seq": 0, "pitch_deg": 1.0, "pwm_left": 1, "pwm_right": 2}
    for i in range(20):
        w.write(contract.TELEMETRY.name, {**good, "t_robot_ms": i * 40, "seq": i}, i, i)
    with pytest.warns(
        NonFiniteWarning, match="nan.mcap: a non-finite number in a /robot/telemetry"
    ):
        w.write(contract.TELEMETRY.name, {**good, "pitch_deg": math.nan}, 30, 30)
    with pytest.warns(NonFiniteWarning):
        w.write(contract.CLOCK_SYNC.name, {"offset_ns": 1, "drift_ppm": [math.inf]}, 31, 31)
    # under the test suite's warnings-as-errors it is an exception: the bug upstream is loud
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(NonFiniteWarning):
            w.write(contract.TELEMETRY.name, {**good, "pwm_left": -math.inf}, 32, 32)
    w.close()
    assert w.non_finite == 3
    with open(p, "rb") as f:
        payloads = [m.data for _s, _c, m in make_reader(f).iter_messages()]
    for d in payloads:
        json.loads(d, parse_constant=lambda c: pytest.fail(f"{c} in the file"))  # strict JSON
    assert b'"pitch_deg":null' in payloads[20] and b'"drift_ppm":[null]' in payloads[21]
    tr = load_trial(p)  # the nulled telemetry rows are dropped and counted, never NaN rows
    assert len(tr.telemetry) == 20
    assert "1 telemetry messages undecodable, skipped" in tr.warnings


def test_a_full_disk_at_start_leaves_no_file(tmp_path: Path) -> None:
    import subprocess

    import pytest

    from recorder.writer import WriteError

    small = tmp_path / "small"
    small.mkdir()
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(small)], capture_output=True
    )
    if r.returncode != 0:
        pytest.skip("cannot mount a tmpfs here (not root?)")
    try:
        with open(small / "filler", "wb", buffering=0) as f:  # fill the disk
            try:
                while True:
                    f.write(b"x" * 512)
            except OSError:
                pass
        p = small / "trial.mcap"
        with pytest.raises(WriteError, match=f"cannot write {p}: No space left"):
            TrialWriter(p)
        assert not p.exists()
        (small / "filler").unlink()
        w = TrialWriter(p)  # with room again, the same name works
        w.close()
        assert load_trial(p).finished
    finally:
        subprocess.run(["umount", str(small)], capture_output=True)


def test_write_bytes_keeps_a_given_sequence(tmp_path: Path) -> None:
    p = tmp_path / "seq.mcap"
    w = TrialWriter(p)
    for i, seq in enumerate((7, 7, 123456, 0xFFFFFFFF)):
        w.write_bytes(contract.ROBOT_TEXT.name, b'{"text":"x"}', i, i, sequence=seq)
    w.write_bytes(contract.ROBOT_TEXT.name, b'{"text":"y"}', 9, 9)
    w.close()
    with open(p, "rb") as f:
        seqs = [m.sequence for _s, _c, m in make_reader(f).iter_messages()]
    assert seqs == [7, 7, 123456, 0xFFFFFFFF, 4]


def test_size_is_known_after_close(tmp_path: Path) -> None:
    """The recorder's last status line, printed after the file is finished, shows its size."""
    from recorder.writer import TrialWriter

    w = TrialWriter(tmp_path / "s.mcap")
    w.metadata("trial", {"scenario": "flat"})
    w.close()
    assert w.size_bytes() == (tmp_path / "s.mcap").stat().st_size > 0
