"""Hostile trial files, built here from real ones: damaged data is skipped and named,
the rest kept; bombs are refused fast with bounded memory; only regular files are read."""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
import sys
import threading
import zlib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from analysis.loader import load_trial
from recorder import contract
from recorder.errors import ScanError, TrialLoadError
from recorder.mcapscan import MAGIC, MAX_CHUNK_BYTES, scan_file
from recorder.writer import TrialWriter

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_logs" / "20260101-000000_speed_bump_20g_lqr_t01.mcap"


def records(buf: bytes) -> list[tuple[int, int, int]]:
    """(offset, opcode, total length) of every top-level record of an intact file."""
    out, off = [], len(MAGIC)
    while off + 9 <= len(buf):
        op, length = struct.unpack_from("<BQ", buf, off)
        out.append((off, op, 9 + length))
        if op == 0x02:
            break
        off += 9 + length
    return out


def chunks(buf: bytes) -> list[tuple[int, int]]:
    return [(o, n) for o, op, n in records(buf) if op == 0x06]


def chunk_with_indexes(buf: bytes, k: int) -> tuple[int, int]:
    """The byte range of chunk k and the message indexes that follow it."""
    recs = records(buf)
    i = [j for j, r in enumerate(recs) if r[1] == 0x06][k]
    end = recs[i][0] + recs[i][2]
    j = i + 1
    while recs[j][1] == 0x07:
        end = recs[j][0] + recs[j][2]
        j += 1
    return recs[i][0], end


def telemetry_count(path: Path) -> int:
    return len(load_trial(path).telemetry)


def write(tmp: Path, name: str, data: bytes) -> Path:
    p = tmp / name
    p.write_bytes(data)
    return p


# ---------------------------------------------------------------- damaged chunks


def test_one_flipped_byte_in_the_middle_chunk_is_named_and_the_rest_kept(tmp_path: Path) -> None:
    buf = bytearray(SAMPLE.read_bytes())
    cs = chunks(bytes(buf))
    off, n = cs[len(cs) // 2]
    buf[off + n // 2] ^= 0x40
    p = write(tmp_path, "flip.mcap", bytes(buf))
    # the official reader agrees the chunk is damaged
    with open(p, "rb") as f, pytest.raises(Exception, match=r"(?i)crc|decompress|zstd|size"):
        list(make_reader(f, validate_crcs=True).iter_messages())
    good = telemetry_count(SAMPLE)
    tr = load_trial(p)
    assert tr.finished and not any("unfinished" in w for w in tr.warnings)
    named = [w for w in tr.warnings if w.startswith(f"damaged chunk at byte {off}:")]
    assert len(named) == 1 and named[0].endswith("messages lost"), tr.warnings
    lost = int(named[0].split(": ")[1].split()[0])  # counted from the chunk's message indexes
    assert 0 < lost < 200
    assert len(tr.telemetry) >= 0.9 * good
    assert np.isfinite(tr.telemetry["pitch_deg"]).all()


def test_zeroed_range_inside_a_chunk_skips_that_chunk_only(tmp_path: Path) -> None:
    buf = bytearray(SAMPLE.read_bytes())
    off, _n = chunks(bytes(buf))[3]
    buf[off + 60 : off + 160] = bytes(100)
    tr = load_trial(write(tmp_path, "zero.mcap", bytes(buf)))
    assert [w for w in tr.warnings if "damaged chunk at byte" in w]
    assert tr.finished and len(tr.telemetry) >= 0.9 * telemetry_count(SAMPLE)


def test_a_broken_chunk_length_is_resynchronised(tmp_path: Path) -> None:
    buf = bytearray(SAMPLE.read_bytes())
    cs = chunks(bytes(buf))
    for k, value in ((2, 1 << 40), (5, 50)):  # far past the end; inside the chunk's bytes
        off, _n = cs[k]
        struct.pack_into("<Q", buf, off + 1, value)
    tr = load_trial(write(tmp_path, "len.mcap", bytes(buf)))
    assert tr.finished and len([w for w in tr.warnings if "at byte" in w]) == 2, tr.warnings
    assert len(tr.telemetry) >= 0.85 * telemetry_count(SAMPLE)


def test_huge_declared_lengths_do_not_allocate(tmp_path: Path) -> None:
    buf = bytearray(SAMPLE.read_bytes())
    off, _n = chunks(bytes(buf))[1]
    struct.pack_into("<Q", buf, off + 9 + 16, (1 << 64) - 1)  # uncompressed size
    off2, _n = chunks(bytes(buf))[4]
    struct.pack_into("<I", buf, off2 + 9 + 28, 0xFFFFFFFF)  # compression string length
    tr = load_trial(write(tmp_path, "huge.mcap", bytes(buf)))
    assert any("refused chunk" in w and f"at byte {off}" in w for w in tr.warnings), tr.warnings
    assert any(f"damaged chunk at byte {off2}" in w for w in tr.warnings), tr.warnings


def test_truncations_are_unfinished_and_keep_what_came_before(tmp_path: Path) -> None:
    data = SAMPLE.read_bytes()
    cs = chunks(data)
    full = telemetry_count(SAMPLE)
    last = 0
    for cut in (cs[3][0] + 5, cs[6][0] + cs[6][1] // 2, len(data) - 3, len(data) // 2):
        tr = load_trial(write(tmp_path, f"cut{cut}.mcap", data[:cut]))
        assert not tr.finished and any("unfinished" in w for w in tr.warnings)
        assert 0 < len(tr.telemetry) <= full
        last = len(tr.telemetry)
    assert last > 0
    with pytest.raises(TrialLoadError, match="truncated before any data"):
        load_trial(write(tmp_path, "tiny.mcap", data[: cs[0][0] + 3]))


def test_duplicated_chunks_are_counted_once(tmp_path: Path) -> None:
    data = SAMPLE.read_bytes()
    a, b = chunk_with_indexes(data, 4)
    dup = data[:b] + data[a:b] + data[b:]  # the chunk and its indexes, twice
    p = write(tmp_path, "dup.mcap", dup)
    s0, s1 = scan_file(str(SAMPLE)), scan_file(str(p))
    assert s1.counts == s0.counts
    assert s1.duplicate_chunks == 1
    assert any(f"duplicated chunk at byte {b} (the same as the chunk at byte {a})" in w
               for w in s1.warnings)  # fmt: skip
    assert len(load_trial(p).telemetry) == telemetry_count(SAMPLE)


# ---------------------------------------------------------------- bombs


def zstd_zeros(n: int, complete: bool = True) -> bytes:
    """A zstd frame of n zero bytes, by hand: RLE blocks of 128 KiB, 4 bytes each."""
    block = 128 * 1024
    frame = b"\x28\xb5\x2f\xfd" + b"\x00" + bytes([7 << 3])  # no size, 128 KiB window
    count = n // block
    rle = struct.pack("<I", (block << 3) | (1 << 1))[:3] + b"\x00"
    last = struct.pack("<I", (block << 3) | (1 << 1) | 1)[:3] + b"\x00"
    return frame + rle * (count - 1) + (last if complete else rle)


def record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def mcap_str(s: str) -> bytes:
    return struct.pack("<I", len(s)) + s.encode()


def chunk_record(inner: bytes, usize: int, crc: int = 0, comp: str = "zstd") -> bytes:
    head = struct.pack("<QQQI", 0, 0, usize, crc) + mcap_str(comp)
    return record(0x06, head + struct.pack("<Q", len(inner)) + inner)


def bomb(tmp: Path, name: str, usize: int, actual: int, torn: bool) -> Path:
    header = record(0x01, mcap_str("") + mcap_str("hand-made"))
    body = chunk_record(zstd_zeros(actual, complete=not torn), usize)
    if torn:  # the chunk claims more bytes than the file has
        body = body[:1] + struct.pack("<Q", struct.unpack_from("<Q", body, 1)[0] + 10**6) + body[9:]
        return write(tmp, name, MAGIC + header + body)
    data_end = record(0x0F, struct.pack("<I", 0))
    tail = MAGIC + header + body + data_end
    footer = record(0x02, struct.pack("<QQI", 0, 0, 0))
    return write(tmp, name, tail + footer + MAGIC)


CHILD = """
import json, resource, subprocess, sys, time
code = '''
import json, sys, time
from analysis.loader import load_trial
from recorder.errors import TrialLoadError
t = time.perf_counter()
try:
    tr = load_trial(sys.argv[1])
    out = {"ok": True, "warnings": tr.warnings, "telemetry": len(tr.telemetry)}
except TrialLoadError as e:
    out = {"ok": False, "error": str(e)}
out["load_s"] = time.perf_counter() - t
print(json.dumps(out))
'''
r = subprocess.run([sys.executable, "-c", code, sys.argv[1]], capture_output=True, text=True)
res = json.loads(r.stdout) if r.returncode == 0 else {"stderr": r.stderr}
res["max_rss_mb"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
print(json.dumps(res))
"""


def load_in_child(path: Path) -> dict[str, object]:
    """Load in a fresh process; report its outcome, load time and max RSS (RUSAGE_CHILDREN)."""
    r = subprocess.run(
        [sys.executable, "-c", CHILD, str(path)], capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stderr
    res: dict[str, object] = json.loads(r.stdout)
    assert "stderr" not in res, res
    return res


@pytest.mark.parametrize(
    ("name", "usize", "actual", "torn"),
    [
        ("complete-1GiB-declared.mcap", 1 << 30, 1 << 30, False),
        ("complete-1GiB-lying.mcap", 4096, 1 << 30, False),
        ("torn-2GiB-declared.mcap", 1 << 31, 1 << 31, True),
        ("torn-2GiB-lying.mcap", MAX_CHUNK_BYTES, 1 << 31, True),
    ],
)
def test_zip_bombs_are_refused_fast_with_bounded_memory(
    tmp_path: Path, name: str, usize: int, actual: int, torn: bool
) -> None:
    p = bomb(tmp_path, name, usize, actual, torn)
    assert p.stat().st_size < 70_000
    res = load_in_child(p)
    assert res["ok"] is False, res  # no telemetry: not a trial
    assert float(res["load_s"]) < 5.0, res  # type: ignore[arg-type]
    assert float(res["max_rss_mb"]) < 500, res  # type: ignore[arg-type]
    s = scan_file(str(p))
    assert sum(s.counts.values()) == 0
    if not torn:
        assert s.finished and s.damaged_chunks == 1 and s.warnings, s.warnings


# ---------------------------------------------------------------- message payloads


def rewrite(tmp: Path, name: str, bad: dict[int, bytes]) -> tuple[Path, int]:
    """The sample rewritten by TrialWriter, telemetry messages i replaced by raw bytes bad[i]."""
    p = tmp / name
    w = TrialWriter(p)
    n = 0
    with open(SAMPLE, "rb") as f:
        r = make_reader(f)
        for name_, meta in ((m.name, m.metadata) for m in r.iter_metadata()):
            w.metadata(name_, meta)
        for _s, ch, m in r.iter_messages(log_time_order=False):
            data = m.data
            if ch.topic == contract.TELEMETRY.name:
                data = bad.get(n, data)
                n += 1
            w.write_bytes(ch.topic, data, m.log_time, m.publish_time)
    w.close()
    return p, n


BAD_PAYLOADS = [
    b'{"t_robot_ms":1,"seq":1,"pitch_deg":NaN,"pwm_left":0,"pwm_right":0}',
    b'{"t_robot_ms":1,"seq":1,"pitch_deg":Infinity,"pwm_left":0,"pwm_right":0}',
    b'{"t_robot_ms":1,"seq":1,"pitch_deg":-Infinity,"pwm_left":0,"pwm_right":0}',
    b'{"t_robot_ms":1,"seq":1,"pitch_deg":1e999,"pwm_left":0,"pwm_right":0}',
    b'{"t_robot_ms":"1","seq":1,"pitch_deg":1.0,"pwm_left":0,"pwm_right":0}',
    b'{"t_robot_ms":1,"seq":1,"pitch_deg":true,"pwm_left":0,"pwm_right":0}',
    b'{"t_robot_ms":1.5,"seq":1,"pitch_deg":1.0,"pwm_left":0,"pwm_right":0}',
    b'{"t_robot_ms":1,"seq":1,"pitch_deg":1.0,"pwm_left":0}',
    b'{"t_robot_ms":1,"seq":1,"pitch_deg":null,"pwm_left":0,"pwm_right":0}',
    b'{"t_robot_ms":1,"seq":1,"pitch_deg":1.0,"pwm_left":0,"pwm_right":0,"enc_left":"x"}',
    b"[1,2,3]",
    b'"just a string"',
    b'{"t_robot_ms":1,"seq":1,',
    b"\xff\xfe not json",
    b"",
]


def test_undecodable_messages_are_counted_never_nan_rows(tmp_path: Path) -> None:
    bad = {10 + 7 * i: b for i, b in enumerate(BAD_PAYLOADS)}
    bad[200] = b'{"t_robot_ms":1,"seq":1,"pitch_deg":1e308,"pwm_left":0,"pwm_right":0}'
    p, n = rewrite(tmp_path, "payloads.mcap", bad)
    tr = load_trial(p)
    assert f"{len(BAD_PAYLOADS)} telemetry messages undecodable, skipped" in tr.warnings
    tel = tr.telemetry
    assert len(tel) == n - len(BAD_PAYLOADS)
    for col in ("t_robot_ms", "pitch_deg", "pwm_left", "pwm_right", "t_s"):
        assert np.isfinite(tel[col].to_numpy(dtype=float)).all(), col
    assert (tel["pitch_deg"] == 1e308).sum() == 1  # finite: the decoder's range check, not ours


def test_a_trial_whose_telemetry_is_all_damaged_is_a_load_error(tmp_path: Path) -> None:
    p, n = rewrite(tmp_path, "allbad.mcap", {i: b"{}" for i in range(400)})
    assert n < 400
    with pytest.raises(TrialLoadError, match=r"no usable telemetry: .*undecodable") as e:
        load_trial(p)
    assert str(p) in str(e.value)


# ---------------------------------------------------------------- not regular files


def test_a_fifo_named_mcap_is_refused_without_hanging(tmp_path: Path) -> None:
    fifo = tmp_path / "x.mcap"
    os.mkfifo(fifo)
    errors: list[BaseException] = []
    t = threading.Thread(target=lambda: _catch(errors, fifo), daemon=True)
    t.start()
    t.join(timeout=30)
    if t.is_alive():  # unblock the reader before failing
        with open(fifo, "wb"):
            pass
        pytest.fail("reading a FIFO hung")
    assert len(errors) == 1 and isinstance(errors[0], TrialLoadError)
    assert str(fifo) in str(errors[0]) and "a FIFO" in str(errors[0])


def _catch(errors: list[BaseException], p: Path) -> None:
    try:
        load_trial(p)
    except BaseException as e:
        errors.append(e)


def test_a_fifo_is_refused_by_a_real_subprocess_too(tmp_path: Path) -> None:
    fifo = tmp_path / "y.mcap"
    os.mkfifo(fifo)
    code = "import sys\nfrom recorder.mcapscan import scan_file\nscan_file(sys.argv[1])"
    r = subprocess.run(
        [sys.executable, "-c", code, str(fifo)], capture_output=True, text=True, timeout=60
    )
    assert (
        r.returncode == 1 and "ScanError" in r.stderr and f"{fifo}: not a regular file" in r.stderr
    )


def test_a_directory_and_a_device_are_not_trial_files(tmp_path: Path) -> None:
    d = tmp_path / "x.mcap"
    d.mkdir()
    with pytest.raises(ScanError, match="not a regular file \\(a directory\\)"):
        scan_file(str(d))
    with pytest.raises(TrialLoadError, match=r"x\.mcap: not a regular file"):
        load_trial(d)
    with pytest.raises(ScanError, match="/dev/null: not a regular file \\(a device\\)"):
        scan_file("/dev/null")


def test_empty_and_non_mcap_files_name_the_path(tmp_path: Path) -> None:
    e = write(tmp_path, "empty.mcap", b"")
    with pytest.raises(ScanError, match=r"empty\.mcap: empty file"):
        scan_file(str(e))
    j = write(tmp_path, "junk.mcap", b"hello world, not mcap")
    with pytest.raises(TrialLoadError, match=r"junk\.mcap: not an MCAP file"):
        load_trial(j)


def test_intact_files_read_exactly_as_the_official_reader(tmp_path: Path) -> None:
    for src in sorted((ROOT / "sample_logs").glob("2026*.mcap"))[:4]:
        s = scan_file(str(src))
        assert s.finished and not s.warnings and s.damaged_chunks == 0
        with open(src, "rb") as f:
            n = sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages())
        assert sum(s.counts.values()) == n
    copy = tmp_path / "copy.mcap"
    shutil.copy(SAMPLE, copy)
    assert zlib.crc32(copy.read_bytes()) == zlib.crc32(SAMPLE.read_bytes())


# ---------------------------------------------------------------- fuzz

_MUTATION = st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 10**9), st.integers(1, 255)),
    st.tuples(st.just("zero"), st.integers(0, 10**9), st.integers(1, 3000)),
    st.tuples(st.just("cut"), st.integers(0, 10**9), st.just(0)),
    st.tuples(st.just("dup"), st.integers(0, 10**9), st.integers(1, 5000)),
)


@settings(
    max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(st.lists(_MUTATION, min_size=1, max_size=4))
def test_fuzz_mutated_real_files_load_or_fail_with_a_reason(
    tmp_path: Path, muts: list[tuple[str, int, int]]
) -> None:
    buf = bytearray(SAMPLE.read_bytes())
    for kind, pos, arg in muts:
        i = pos % len(buf)
        if kind == "flip":
            buf[i] ^= arg
        elif kind == "zero":
            buf[i : i + arg] = bytes(len(buf[i : i + arg]))
        elif kind == "cut":
            del buf[max(i, 1) :]
        else:
            buf[i:i] = buf[i : i + arg]
    p = write(tmp_path, "fuzz.mcap", bytes(buf))
    try:
        tr = load_trial(p)
    except TrialLoadError as e:
        assert str(p) in str(e) and e.reason
        return
    tel = tr.telemetry
    assert len(tel) <= 2 * telemetry_count(SAMPLE)
    for col in ("t_robot_ms", "pitch_deg", "pwm_left", "pwm_right", "t_s"):
        assert np.isfinite(tel[col].to_numpy(dtype=float)).all(), col
