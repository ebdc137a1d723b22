"""`--recover`: only verified data, sequences and metadata kept, chunks <= 1 MiB, written
through a temporary file, and nothing at all for a file that is already finished."""

from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader

from analysis.loader import load_trial
from recorder import contract
from recorder.errors import RecoverError
from recorder.mcapscan import scan_file
from recorder.recover import recover
from recorder.writer import CHUNK_LIMIT

from .conftest import cli

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_logs" / "20260101-000000_speed_bump_20g_lqr_t01.mcap"
TRIAL_ID = "7d0c1f9e-1f43-4c6b-9a51-3c8f0e4a2b11"

# A camera recording as the recorder writes one: TrialWriter, 30 fps JPEG frames of
# 40-100 KB on /camera/image (foxglove.CompressedImage), telemetry at 100 Hz, in real time.
RECORDER = """
import sys, time
import cv2, numpy as np
from ccu.runner import _image_schema, encode_image
from recorder import contract
from recorder.writer import TrialWriter

rng = np.random.default_rng(1)
jpegs = []
for q in (45, 55, 65, 75):
    for _ in range(3):
        img = cv2.GaussianBlur((rng.random((480, 640, 3)) * 255).astype(np.uint8), (3, 3), 0)
        jpegs.append(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, q])[1].tobytes())
w = TrialWriter(sys.argv[1])
w.metadata("trial", {"scenario": "flat", "payload_g": "0", "controller": "lqr",
                     "trial_id": sys.argv[2], "campaign": ""})
w.register_raw_channel(contract.CAMERA_IMAGE_TOPIC, contract.CAMERA_SCHEMA_NAME, "protobuf",
                       _image_schema(), "protobuf")
print(min(map(len, jpegs)), max(map(len, jpegs)), flush=True)
t0 = time.time_ns()
i = 0
while True:
    now = time.time_ns()
    w.write(contract.TELEMETRY.name, {"t_robot_ms": i * 10, "seq": i % 256, "pitch_deg": 0.5,
            "pwm_left": 10, "pwm_right": 11}, now, now)
    if i % 3 == 0:
        w.write_bytes(contract.CAMERA_IMAGE_TOPIC, encode_image(jpegs[i // 3 % 12], now), now, now)
    w.maybe_flush(now)
    i += 1
    time.sleep(max(0.0, (t0 + i * 10_000_000 - time.time_ns()) / 1e9))
"""


def messages(path: Path) -> list[tuple[int, int, int]]:
    """(channel id, sequence, log_time) of every message the official stream reader gets to,
    in file order; an unfinished file is read up to where it stops."""
    out = []
    with open(path, "rb") as f:
        try:
            for r in StreamReader(f, skip_magic=False).records:
                if isinstance(r, Message):
                    out.append((r.channel_id, r.sequence, r.log_time))
        except Exception:  # the cut-off end of an unfinished file
            pass
    return out


def chunk_sizes(path: Path) -> list[int]:
    with open(path, "rb") as f:
        return [
            r.uncompressed_size
            for r in StreamReader(f, emit_chunks=True).records
            if isinstance(r, Chunk)
        ]


def test_a_killed_camera_recording_recovers_with_small_chunks_and_its_sequences(
    tmp_path: Path, env: dict[str, str]
) -> None:
    p = tmp_path / "camera.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", RECORDER, str(p), TRIAL_ID],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        assert proc.stdout is not None
        lo, hi = map(int, proc.stdout.readline().split())
        assert lo >= 40_000 and hi <= 100_000, (lo, hi)  # JPEG frames of 40-100 KB
        end = time.monotonic() + 60
        while time.monotonic() < end and (not p.exists() or p.stat().st_size < 8_000_000):
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        _out, err = proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert p.stat().st_size >= 8_000_000, err
    before = messages(p)
    r = subprocess.run(
        [*cli("twip-record"), "--recover", str(p)],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    out = tmp_path / "camera.recovered.mcap"
    assert r.stdout.strip() == str(out)
    assert [x.name for x in tmp_path.iterdir() if x.name.endswith(".partial")] == []
    sizes = chunk_sizes(out)
    assert len(sizes) > 8 and max(sizes) <= CHUNK_LIMIT, max(sizes)
    with open(out, "rb") as f:  # indexed, CRC-valid, and every message kept in order
        reader = make_reader(f, validate_crcs=True)
        assert reader.get_summary() is not None
        got = [
            (c.topic, m.sequence, m.log_time)
            for _s, c, m in reader.iter_messages(log_time_order=False)
        ]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    topics = {cid: info.topic for cid, info in scan_file(str(p)).channels.items()}
    want = [(topics[c], s, t) for c, s, t in before]
    assert got[: len(want)] == want  # sequences (and times) are the original's
    assert len(got) - len(want) in (0, *range(1, 400))
    assert len({s for _t, s, _l in got}) == len(got)  # the writer's sequences are unique
    assert any(t == contract.CAMERA_IMAGE_TOPIC for t, _s, _l in got)
    assert meta["trial"]["trial_id"] == TRIAL_ID


def test_an_already_finished_file_is_left_alone(tmp_path: Path, env: dict[str, str]) -> None:
    res = recover(SAMPLE, tmp_path / "out.mcap")
    assert res.was_finished and res.output is None
    assert res.describe() == f"{SAMPLE} is already finished; nothing to recover"
    assert list(tmp_path.iterdir()) == []
    assert res.messages == sum(scan_file(str(SAMPLE)).counts.values())


def test_a_damaged_chunk_is_not_recovered_and_the_copy_is_crc_valid(tmp_path: Path) -> None:
    data = bytearray(SAMPLE.read_bytes())
    offs, off = [], 8
    while True:
        op, length = struct.unpack_from("<BQ", data, off)
        if op == 0x0F:
            break
        if op == 0x06:
            offs.append((off, 9 + length))
        off += 9 + length
    cut = data[: off - 1]  # unfinished: no data end, summary or footer
    bad_off, n = offs[len(offs) // 2]
    cut[bad_off + n // 2] ^= 0x01
    p = tmp_path / "damaged.mcap"
    p.write_bytes(bytes(cut))
    res = recover(p)
    assert res.output == tmp_path / "damaged.recovered.mcap" and not res.was_finished
    assert any(f"damaged chunk at byte {bad_off}" in w for w in res.warnings), res.warnings
    assert f"damaged chunk at byte {bad_off}" in res.describe()
    with open(res.output, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        n_out = sum(1 for _ in reader.iter_messages())
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    with open(SAMPLE, "rb") as f:
        reader = make_reader(f)
        n_all = sum(1 for _ in reader.iter_messages())
        meta0 = {m.name: m.metadata for m in reader.iter_metadata()}
    assert 0.9 * n_all <= n_out < n_all
    assert meta == meta0  # the metadata, unchanged
    tr = load_trial(res.output)
    assert tr.finished and not tr.warnings


def test_duplicated_chunks_are_recovered_once(tmp_path: Path) -> None:
    data = SAMPLE.read_bytes()
    off, chunk = 8, None
    while True:
        op, length = struct.unpack_from("<BQ", data, off)
        if op == 0x06 and chunk is None and off > 20_000:
            chunk = data[off : off + 9 + length]
            at = off + 9 + length
        if op == 0x0F:
            break
        off += 9 + length
    assert chunk is not None
    p = tmp_path / "dup.mcap"
    p.write_bytes(data[:at] + chunk + chunk + data[at:off])  # unfinished, a chunk three times
    res = recover(p)
    assert res.output is not None
    with open(res.output, "rb") as f:
        n_out = sum(1 for _ in make_reader(f).iter_messages())
    with open(SAMPLE, "rb") as f:
        assert n_out == sum(1 for _ in make_reader(f).iter_messages())
    assert sum("duplicated chunk" in w for w in res.warnings) == 2


def test_an_existing_output_is_never_overwritten(tmp_path: Path) -> None:
    data = SAMPLE.read_bytes()
    p = tmp_path / "u.mcap"
    p.write_bytes(data[: len(data) // 2])
    taken = tmp_path / "u.recovered.mcap"
    taken.write_bytes(b"mine")
    with pytest.raises(RecoverError, match=r"u\.recovered\.mcap: exists"):
        recover(p)
    assert taken.read_bytes() == b"mine"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["u.mcap", "u.recovered.mcap"]


def test_a_killed_recover_leaves_no_partial_output(tmp_path: Path, env: dict[str, str]) -> None:
    # a large unfinished file, so that the copy takes a while: 60 MB of incompressible frames
    code = (
        "import os, sys\n"
        "from recorder.writer import TrialWriter\n"
        "w = TrialWriter(sys.argv[1])\n"
        "w.register_raw_channel('/camera/image', '', '', b'', 'jpeg')\n"
        "for i in range(800):\n"
        "    w.write_bytes('/camera/image', os.urandom(80_000), i, i)\n"
        "w._stream.flush()\n"
        "os._exit(0)\n"
    )
    p = tmp_path / "big.mcap"
    subprocess.run([sys.executable, "-c", code, str(p)], check=True, env=env, timeout=120)
    assert p.stat().st_size > 60_000_000
    proc = subprocess.Popen(
        [*cli("twip-record"), "--recover", str(p)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    end = time.monotonic() + 120
    partial: list[Path] = []
    while time.monotonic() < end and proc.poll() is None:
        partial = [x for x in tmp_path.iterdir() if x.name.endswith(".partial")]
        if partial and partial[0].stat().st_size > 1_000_000:
            break
        time.sleep(0.002)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert partial, "the copy was never seen in progress"
    assert proc.returncode == -signal.SIGKILL
    out = tmp_path / "big.recovered.mcap"
    assert not out.exists()  # no partial output under the real name
    assert sorted(x.name for x in tmp_path.glob("*.mcap")) == ["big.mcap"]
    assert partial[0].name.startswith(".big.recovered.mcap.")  # hidden, not *.mcap


def test_kill_9_recover_report_is_one_trial(tmp_path: Path, env: dict[str, str]) -> None:
    """A recorder killed with kill -9, its file recovered, the folder reported: one trial."""
    import json

    rec = subprocess.Popen(
        [*cli("twip-record"), "--port", "sim", "--scenario", "flat", "--out", str(tmp_path),
         "--quiet"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            files = list(tmp_path.glob("*.mcap"))
            if files and files[0].stat().st_size > 20_000:
                break
            time.sleep(0.2)
        else:
            raise AssertionError("the recorder wrote nothing")
        os.kill(rec.pid, signal.SIGKILL)
    finally:
        rec.wait(timeout=30)
    (killed,) = tmp_path.glob("*.mcap")
    r = subprocess.run(
        [*cli("twip-record"), "--recover", str(killed)],
        env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    recovered = Path(r.stdout.strip())
    assert recovered.exists() and recovered != killed
    rep = subprocess.run(
        [*cli("twip-report"), str(tmp_path), "--json", "-"],
        env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    report = json.loads(rep.stdout)
    (trial,) = report["trials"]
    assert Path(trial["file"]) == recovered, "the recovered copy is the one counted"
    assert any(killed.name in w for w in trial["warnings"])
    again = subprocess.run(
        [*cli("twip-record"), "--recover", str(recovered)],
        env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert again.returncode == 0 and "already finished" in again.stderr
    assert sorted(tmp_path.glob("*.mcap")) == sorted([killed, recovered])
