"""The channel-selective reader (recorder/mcapindex.py) and the batch decoder (analysis/columns.py)
against the tolerant reader and plain json.loads: the same messages, the same frames, on
finished, unfinished and damaged files; only the chunks holding wanted channels are read."""

from __future__ import annotations

import json
import struct
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis.columns import _exact, _records_to_columns, decode, valid
from analysis.loader import load_trial
from recorder import contract
from recorder.mcapindex import indexed, read_channels
from recorder.mcapscan import MAGIC, Scan, scan_file
from recorder.robot_time import robot_seconds
from recorder.writer import TrialWriter

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = sorted((ROOT / "sample_logs").glob("*.mcap"))
SAMPLE = ROOT / "sample_logs" / "20260101-000000_speed_bump_20g_lqr_t01.mcap"
UNFINISHED = ROOT / "sample_logs" / "unfinished_speed_bump_20g_lqr.mcap"
TEL = contract.TELEMETRY.name

WANTS: dict[str, Callable[[str], bool]] = {
    "all": lambda _t: True,
    "telemetry": lambda t: t == TEL,
    "not truth": lambda t: t != contract.SIM_TRUTH.name,
    "none": lambda _t: False,
}
FIELDS = ("channels", "schemas", "metadata", "log", "pub", "data", "counts", "finished")
FIELDS += ("torn", "warnings", "data_end_offset")


def same(a: Scan, b: Scan) -> None:
    for k in FIELDS:
        assert getattr(a, k) == getattr(b, k), k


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


def write(tmp: Path, name: str, data: bytes) -> Path:
    p = tmp / name
    p.write_bytes(data)
    return p


@pytest.mark.parametrize("want", list(WANTS))
@pytest.mark.parametrize("path", SAMPLES, ids=lambda p: p.name)
def test_every_sample_reads_message_for_message_as_the_tolerant_reader(
    path: Path, want: str
) -> None:
    same(scan_file(str(path), WANTS[want]), read_channels(str(path), WANTS[want]))
    fast = indexed(path.read_bytes(), WANTS[want])
    assert (fast is not None) == (path != UNFINISHED)  # finished files take the indexed path


def _flip_middle_chunk(b: bytearray) -> None:
    cs = [(o, n) for o, op, n in records(bytes(b)) if op == 0x06]
    off, n = cs[len(cs) // 2]
    b[off + n // 2] ^= 0x40


def _flip_message_index_offset(b: bytearray) -> None:
    mi = [(o, n) for o, op, n in records(bytes(b)) if op == 0x07]
    off = next(o for o, n in mi[len(mi) // 2 :] if n > 40)
    b[off + 9 + 6 + 8 + 2] ^= 0x01  # the offset field of its first entry


def _zero_inside_chunk(b: bytearray) -> None:
    off = [o for o, op, _n in records(bytes(b)) if op == 0x06][3]
    b[off + 60 : off + 160] = bytes(100)


def _flip_summary(b: bytearray) -> None:
    start = struct.unpack_from("<Q", b, len(b) - len(MAGIC) - 20)[0]
    b[start + 20] ^= 0x10


DAMAGE = {
    "flipped byte in the middle chunk": _flip_middle_chunk,
    "flipped offset in a message index": _flip_message_index_offset,
    "zeroed range inside a chunk": _zero_inside_chunk,
    "flipped byte in the summary": _flip_summary,
}


@pytest.mark.parametrize("want", ["all", "telemetry", "not truth"])
@pytest.mark.parametrize("damage", list(DAMAGE))
def test_damaged_files_fall_back_to_the_tolerant_reader(
    tmp_path: Path, damage: str, want: str
) -> None:
    b = bytearray(SAMPLE.read_bytes())
    DAMAGE[damage](b)
    p = write(tmp_path, "d.mcap", bytes(b))
    tolerant = scan_file(str(p), WANTS[want])
    same(tolerant, read_channels(str(p), WANTS[want]))
    fast = indexed(bytes(b), WANTS[want])
    if damage != "flipped offset in a message index" or want == "all":
        assert fast is None  # nothing it cannot check is trusted
    # (a damaged index of a channel not wanted is never read: the result is the same)


def test_duplicated_truncated_and_inserted_data_fall_back(tmp_path: Path) -> None:
    data = SAMPLE.read_bytes()
    recs = records(data)
    i = [j for j, r in enumerate(recs) if r[1] == 0x06][4]
    a, j = recs[i][0], i + 1
    while recs[j][1] == 0x07:
        j += 1
    b = recs[j][0]
    variants = {
        "dup": data[:b] + data[a:b] + data[b:],  # a chunk and its indexes, twice
        "cut": data[: len(data) * 2 // 3],  # a killed recorder
        "junk": data[:b] + b"\x00" * 64 + data[b:],  # unindexed bytes between chunks
    }
    for name, v in variants.items():
        p = write(tmp_path, f"{name}.mcap", v)
        tolerant = scan_file(str(p), WANTS["all"])
        same(tolerant, read_channels(str(p)))
        assert indexed(v, WANTS["all"]) is None, name
        assert tolerant.warnings or not tolerant.finished, name


def test_only_chunks_with_wanted_channels_are_decompressed(tmp_path: Path) -> None:
    """A chunk of camera bytes alone, damaged: a telemetry read never opens it (the
    indexed path stands and the telemetry is whole); an all-channel read falls back."""
    p = tmp_path / "cam.mcap"
    w = TrialWriter(p)
    w.register_raw_channel(contract.CAMERA_IMAGE_TOPIC, "", "", b"", "jpeg")
    for i in range(50):
        t = 10**9 + i * 10**7
        w.write(TEL, {"t_robot_ms": i * 10, "seq": i % 256, "pitch_deg": 0.5,
                      "pwm_left": 1, "pwm_right": 2}, t, t)  # fmt: skip
    w._flush_locked()
    for i in range(5):
        w.write_bytes(contract.CAMERA_IMAGE_TOPIC, bytes([i]) * 5000, 2 * 10**9 + i, 2 * 10**9 + i)
    w._flush_locked()
    for i in range(50, 60):
        w.write(TEL, {"t_robot_ms": i * 10, "seq": i % 256, "pitch_deg": 0.5,
                      "pwm_left": 1, "pwm_right": 2}, 3 * 10**9 + i, 3 * 10**9 + i)  # fmt: skip
    w.close()
    data = bytearray(p.read_bytes())
    cs = [(o, n) for o, op, n in records(bytes(data)) if op == 0x06]
    assert len(cs) == 3
    off, n = cs[1]  # the camera chunk
    data[off + n - 10] ^= 0xFF
    bad = write(tmp_path, "bad.mcap", bytes(data))
    tel = read_channels(str(bad), lambda t: t == TEL)
    assert indexed(bytes(data), lambda t: t == TEL) is not None
    assert not tel.warnings and len(next(iter(tel.data.values()))) == 60
    assert tel.counts == scan_file(str(p), lambda t: t == TEL).counts  # from the indexes
    every = read_channels(str(bad))
    assert any("damaged chunk" in x for x in every.warnings)  # the tolerant reader names it
    assert len(load_trial(bad).telemetry) == 60


# ---------------------------------------------------------------- the loader's frames


def reference_frames(path: Path) -> dict[str, pd.DataFrame]:
    """Frames the plain way: the tolerant reader, json.loads per message, the schema
    check, DataFrame.from_records, telemetry sorted by publish time with its t_s."""
    scan = scan_file(str(path), lambda t: t != contract.CAMERA_IMAGE_TOPIC)
    out: dict[str, pd.DataFrame] = {}
    for cid, ch in scan.channels.items():
        if ch.message_encoding != "json" or not scan.data.get(cid):
            continue
        rows, log, pub = [], [], []
        for d, lt, pt in zip(scan.data[cid], scan.log[cid], scan.pub[cid], strict=True):
            try:
                m = json.loads(d, parse_constant=lambda c: 1 / 0)
            except (ValueError, ZeroDivisionError):
                continue
            if valid(ch.topic, m):
                rows.append(m)
                log.append(lt)
                pub.append(pt)
        if rows:
            df = pd.DataFrame.from_records(rows)
            df["log_time_ns"] = np.asarray(log, dtype=np.int64)
            df["publish_time_ns"] = np.asarray(pub, dtype=np.int64)
            out[ch.topic] = df
    tel = out[TEL].sort_values("publish_time_ns", kind="stable").reset_index(drop=True)
    ms = tel["t_robot_ms"].to_numpy(dtype=np.int64)
    tel["t_s"] = robot_seconds(ms, tel["publish_time_ns"].to_numpy())
    out[TEL] = tel
    return out


def _damaged_copies(tmp: Path) -> list[Path]:
    out = []
    for name, fn in DAMAGE.items():
        b = bytearray(SAMPLE.read_bytes())
        fn(b)
        out.append(write(tmp, name.replace(" ", "_") + ".mcap", bytes(b)))
    return out


def test_frames_match_the_plain_way_on_finished_unfinished_and_damaged_files(
    tmp_path: Path,
) -> None:
    for path in [*SAMPLES, *_damaged_copies(tmp_path)]:
        ref = reference_frames(path)
        tr = load_trial(path)
        assert list(tr.topics) == list(ref), path
        for topic, want in ref.items():
            got = tr.df(topic)
            cols = [c for c in want.columns if c != "t_s"] + (["t_s"] if topic == TEL else [])
            names = list(got.columns)
            if topic != TEL and "t_s" not in want.columns:  # placed on robot time, last
                assert names.pop() == "t_s"
            assert names == list(want.columns), (path, topic)
            pd.testing.assert_frame_equal(got[cols], want[cols], check_exact=True)
            for c in cols:  # the arrays the metrics read, without the DataFrame
                a = tr.column(topic, c)
                assert a is not None
                assert list(pd.Series(a)) == list(got[c]) or np.array_equal(
                    a, got[c].to_numpy(), equal_nan=True
                ), (topic, c)


PAYLOADS = [
    [b'{"t_robot_ms":1,"seq":1,"pitch_deg":0.5,"pwm_left":1,"pwm_right":2}'] * 3,
    [  # keys in differing orders, optional ones missing, null where optional
        b'{"seq":1,"t_robot_ms":1,"pitch_deg":1,"pwm_left":1,"pwm_right":2}',
        b'{"t_robot_ms":2,"pitch_deg":0.5,"pwm_left":1,"pwm_right":2,"checked":false}',
        b'{"t_robot_ms":3,"pitch_deg":0.5,"pwm_left":1,"pwm_right":2,"pitch_rate_dps":null}',
    ],
    [  # the bad ones among good ones: each must go, never a NaN row
        b'{"t_robot_ms":1,"seq":1,"pitch_deg":0.5,"pwm_left":1,"pwm_right":2}',
        b'{"t_robot_ms":2,"seq":1,"pitch_deg":NaN,"pwm_left":1,"pwm_right":2}',
        b'{"t_robot_ms":3,"seq":1,"pitch_deg":1e400,"pwm_left":1,"pwm_right":2}',
        b'{"t_robot_ms":4.0,"seq":1,"pitch_deg":1,"pwm_left":1,"pwm_right":2}',
        b'{"t_robot_ms":5,"seq":true,"pitch_deg":1,"pwm_left":1,"pwm_right":2}',
        b'{"t_robot_ms":6,"pitch_deg":1,"pwm_left":1}',
        b"[1,2]",
        b'{"t_robot_ms":7,"seq":1,"pitch_deg":0.5,"pwm_left":1,"pwm_right":2},{"a":1}',
        b'{"t_robot_ms":8,"seq":1,"pitch_deg":0.5,"pwm_left":1,"pwm_right":2,"extra":[1]}',
        b'{"t_robot_ms":9,"seq":null,"pitch_deg":0.5,"pwm_left":1,"pwm_right":2}',
    ],
]


@pytest.mark.parametrize("i", range(len(PAYLOADS)))
def test_batch_decode_equals_json_loads_and_the_schema_check(i: int) -> None:
    datas = PAYLOADS[i]
    cols, keep = decode(TEL, datas)
    msgs, keep_ref = _exact(TEL, datas)
    assert keep == keep_ref
    ref = pd.DataFrame.from_records(msgs)
    pd.testing.assert_frame_equal(pd.DataFrame(cols), ref, check_exact=True)
    assert _records_to_columns(msgs).keys() == cols.keys()


def test_event_and_command_topics_need_a_typed_key() -> None:
    datas = [b'{"source":"ccu"}', b'{"command":"F","source":"ccu","reason":"go"}']
    cols, keep = decode(contract.COMMAND.name, datas)
    assert keep == [1] and cols == {"command": ["F"], "source": ["ccu"], "reason": ["go"]}


def test_a_lazy_topic_counts_its_damage_when_first_read(tmp_path: Path) -> None:
    p = tmp_path / "truth.mcap"
    w = TrialWriter(p)
    for i in range(20):
        t = 10**9 + i * 10**7
        w.write(TEL, {"t_robot_ms": i * 10, "seq": i, "pitch_deg": 0.1 * i,
                      "pwm_left": 1, "pwm_right": 2}, t, t)  # fmt: skip
        truth = {k: 0.0 for k in ("t_s", "x_m", "y_m", "yaw_deg", "pitch_deg")}
        w.write(contract.SIM_TRUTH.name, {**truth, "pitch_rate_dps": 0, "roll_deg": 0}, t, t)
    w.write_bytes(contract.SIM_TRUTH.name, b'{"t_s":"late"}', 2 * 10**9, 2 * 10**9)
    w.close()
    tr = load_trial(p)
    assert not tr.warnings  # the telemetry is whole; the ground truth is not decoded yet
    assert len(tr.df(contract.SIM_TRUTH.name)) == 20
    assert tr.warnings == ["1 /sim/truth messages undecodable, skipped"]
    assert list(tr.topics) == [TEL, contract.SIM_TRUTH.name]


def test_chunks_are_gathered_in_bounded_batches(monkeypatch: pytest.MonkeyPatch) -> None:
    """A camera file's chunks all hold telemetry: they are gathered a few MiB at a time,
    never all held at once; batch boundaries change nothing."""
    import recorder.mcapindex as mi

    monkeypatch.setattr(mi, "_BATCH_BYTES", 30_000)  # a batch every chunk or two
    for path in SAMPLES[:4]:
        same(scan_file(str(path)), read_channels(str(path)))
