"""Sane link counters over a real pty: `twip-record` reading a scripted robot.

The robot here is this test, writing TWIP/1 frames (or CSV lines) into the
master side of a pty whose slave is the recorder's `--port`: repeated frames
are `duplicate`, swapped ones `reordered` (not hundreds of lost frames), CSV
`nan` never reaches the file, a backward `t_ms` glitch is neither a reboot nor
a stretch of the time axis, and real reboots (with and without `BOOT`) are
still counted.
"""

from __future__ import annotations

import json
import math
import os
import pty
import signal
import subprocess
import threading
import time
import tty
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from analysis import load_trial
from recorder import contract
from recorder.protocol import encode_event, encode_telemetry

from .conftest import cli
from .test_e2e_record import read_file

pytestmark = pytest.mark.slow

PERIOD_S = 0.01


class Robot:
    """The master side of a pty: frames written at a steady pace, commands drained."""

    def __init__(self) -> None:
        self.master, self.slave = pty.openpty()
        tty.setraw(self.slave)
        self.port = os.ttyname(self.slave)
        self.t0 = time.monotonic()
        self.seq = 0
        self.received = b""
        self._stop = threading.Event()
        self._drain = threading.Thread(target=self._read, daemon=True)
        self._drain.start()

    def _read(self) -> None:
        import select

        while not self._stop.is_set():
            r, _, _ = select.select([self.master], [], [], 0.05)
            if r:
                try:
                    self.received += os.read(self.master, 256)
                except OSError:
                    return

    def ms(self) -> int:
        """The robot's millis(): real elapsed time, so robot and host time agree."""
        return 100_000 + int((time.monotonic() - self.t0) * 1000)

    def send(self, data: bytes) -> None:
        os.write(self.master, data)
        time.sleep(PERIOD_S)

    def frame(self, t_ms: int | None = None, seq: int | None = None) -> bytes:
        """The next telemetry frame (advancing seq), at `t_ms` (default: now)."""
        s = self.seq if seq is None else seq
        if seq is None:
            self.seq = (self.seq + 1) % 256
        t = self.ms() if t_ms is None else t_ms
        return encode_telemetry(t, s, 0.5 * math.sin(t / 300), 10, -10)

    def close(self) -> None:
        self._stop.set()
        self._drain.join(2)
        os.close(self.master)
        os.close(self.slave)


@contextmanager
def recording(
    tmp: Path, env: dict[str, str], *extra: str
) -> Iterator[tuple[Robot, Callable[[], bool]]]:
    """Start `twip-record` on a pty; yield the robot and `ready()` (the trial file exists)."""
    robot = Robot()
    out = tmp / "trials"
    rec = subprocess.Popen(
        [*cli("twip-record"), "--port", robot.port, "--out", str(out), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )

    def ready() -> bool:
        return any(p.stat().st_size > 0 for p in out.glob("*.mcap")) and rec.poll() is None

    try:
        yield robot, ready
        time.sleep(0.3)
        rec.send_signal(signal.SIGINT)
        _out, err = rec.communicate(timeout=60)
        assert rec.returncode == 0, err
        assert "Traceback" not in err
    finally:
        if rec.poll() is None:
            rec.kill()
            rec.communicate(timeout=10)
        robot.close()


def lead_in(robot: Robot, ready: Callable[[], bool], line: Callable[[], bytes]) -> None:
    """Plain traffic until the recorder has its file open, and a little more."""
    deadline = time.monotonic() + 60
    while not ready():
        assert time.monotonic() < deadline, "twip-record did not start"
        robot.send(line())
    for _ in range(30):
        robot.send(line())


def the_file(tmp: Path) -> Path:
    (path,) = (tmp / "trials").glob("*.mcap")
    return path


def test_repeated_and_swapped_frames_are_counted_as_such(
    tmp_path: Path, env: dict[str, str]
) -> None:
    copies = swaps = 0
    with recording(tmp_path, env) as (robot, ready):
        lead_in(robot, ready, robot.frame)
        for i in range(240):  # past a seq wrap
            if i % 20 == 7:  # a swapped pair: n+1 before n
                a, b = robot.frame(), robot.frame()
                robot.send(b)
                robot.send(a)
                swaps += 1
            elif i % 15 == 3:  # the same frame twice
                f = robot.frame()
                robot.send(f)
                robot.send(f)
                copies += 1
            else:
                robot.send(robot.frame())
        for _ in range(20):
            robot.send(robot.frame())
    msgs, _, _ = read_file(the_file(tmp_path))
    stats = msgs[contract.LINK_STATS.name][-1]
    assert stats["lost_frames"] <= 2, stats
    assert stats["duplicate"] == copies, stats
    assert stats["reordered"] == swaps, stats
    assert stats["bad_checksum"] == 0
    # every count on /link/stats is cumulative: duplicate and reordered never go down
    for k in ("duplicate", "reordered"):
        series = [m[k] for m in msgs[contract.LINK_STATS.name]]
        assert series == sorted(series), k
    tel = msgs[contract.TELEMETRY.name]
    keys = [(m["t_robot_ms"], m["seq"]) for m in tel]
    assert len(keys) == len(set(keys))  # no copy reached the file
    assert stats["frames_ok"] == len(tel) + len(msgs.get(contract.COMMAND_ACK.name, []))
    # the report agrees
    rep = subprocess.run(
        [*cli("twip-report"), str(the_file(tmp_path)), "--json", "-"],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert rep.returncode == 0, rep.stderr
    (t,) = json.loads(rep.stdout)["trials"]
    assert t["lost_frames"] <= 2


def test_csv_nan_and_inf_never_reach_the_file(tmp_path: Path, env: dict[str, str]) -> None:
    bad = [b"nan", b"inf", b"-inf", b"NaN", b"ovf", b"1e308", b"-Infinity"]
    n = 0

    def line(pitch: bytes | None = None) -> bytes:
        nonlocal n
        n += 1
        p = pitch if pitch is not None else b"%.2f" % math.sin(n / 10)
        return b"%d,%s,%d,%d\r\n" % (100_000 + 10 * n, p, n % 200, -(n % 200))

    with recording(tmp_path, env, "--format", "csv", "--columns", "t_ms,pitch_deg,pwm_l,pwm_r") as (
        robot,
        ready,
    ):
        lead_in(robot, ready, line)
        for i in range(70):
            robot.send(line(bad[i % len(bad)] if i % 2 else None))
        for _ in range(10):
            robot.send(line())
    path = the_file(tmp_path)
    msgs, _, _ = read_file(path)
    tel = msgs[contract.TELEMETRY.name]
    assert len(tel) > 60
    assert all(math.isfinite(m["pitch_deg"]) and abs(m["pitch_deg"]) <= 1.0 for m in tel)
    stats = msgs[contract.LINK_STATS.name][-1]
    assert stats["malformed"] >= 35  # each bad line, none taken as a sample or as text
    texts = [m["text"] for m in msgs.get(contract.ROBOT_TEXT.name, [])]
    assert not any(w.decode() in s for s in texts for w in bad)
    raw = path.read_bytes()
    for word in (b"NaN", b"Infinity", b"nan", b"inf"):
        assert word not in raw, word  # not in a message, not anywhere
    rep = subprocess.run(
        [*cli("twip-report"), str(path), "--json", "-"],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert rep.returncode == 0, rep.stderr
    json.loads(rep.stdout)


def test_a_t_ms_glitch_is_one_bad_sample_and_real_reboots_still_count(
    tmp_path: Path, env: dict[str, str]
) -> None:
    with recording(tmp_path, env) as (robot, ready):
        lead_in(robot, ready, robot.frame)
        for _ in range(50):
            robot.send(robot.frame())
        robot.send(robot.frame(t_ms=17))  # one sample from nowhere: millis() reads back 17
        for _ in range(100):
            robot.send(robot.frame())
        glitch_done_ms = robot.ms()
        # a reboot with BOOT: millis() and seq restart
        time.sleep(0.2)
        robot.t0 = time.monotonic() + 99.997  # ms() restarts at 3
        robot.seq = 0
        robot.send(encode_event(robot.ms(), 0, "BOOT"))
        robot.seq = 1
        for _ in range(100):
            robot.send(robot.frame())
        # a reboot without BOOT (a brown-out, the event lost): it persists, so it counts
        time.sleep(0.2)
        robot.t0 = time.monotonic() + 99.995
        robot.seq = 0
        for _ in range(100):
            robot.send(robot.frame())
    path = the_file(tmp_path)
    msgs, _, _ = read_file(path)
    assert msgs[contract.CLOCK_SYNC.name][-1]["robot_reboots"] == 2
    stats = msgs[contract.LINK_STATS.name][-1]
    assert stats["lost_frames"] <= 2, stats
    assert stats["reordered"] == 0 and stats["duplicate"] == 0, stats
    tr = load_trial(path)
    tel = tr.telemetry
    t = tel["t_s"].to_numpy()
    ms = tel["t_robot_ms"].to_numpy()
    log_s = tel["log_time_ns"].to_numpy() / 1e9
    assert 17 in ms and glitch_done_ms > 100_000
    assert np.all(np.diff(t) >= 0)  # the axis never runs backwards
    # the first boot, glitch included, spans exactly its robot time: not stretched by ~100 s
    first = ms >= 100_000
    assert first.sum() > 150
    span = t[first | (ms == 17)].max() - t[first | (ms == 17)].min()
    # (the glitch itself is placed by host time: a stall of the machine around it may move
    # it by up to that stall, which once was 1.3 s in a loaded full run)
    assert span == pytest.approx((ms[first].max() - ms[first].min()) / 1000, abs=2.0)
    # robot time runs at host speed here: overall the axis spans about what the host saw
    # (plus frames queued in the pty before the recorder's first read)
    host_span = log_s.max() - log_s.min()
    assert host_span - 0.5 < t.max() - t.min() < host_span + 2.0, (t.max() - t.min(), host_span)
    assert np.diff(t).max() < 0.5  # no jump anywhere, around the glitch or the reboots
