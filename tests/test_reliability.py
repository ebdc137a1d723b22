"""Faults reproduced for real: kill -9, a link that drops and comes back at the same path,
a robot reboot, a full disk, a removed file; and `S` reaching the robot on every exit path."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from analysis import load_trial
from recorder import contract
from recorder.recover import recover
from recorder.writer import TrialWriter

from .conftest import cli
from .test_e2e_record import read_file, start_sim

pytestmark = pytest.mark.slow


def stop_sim(sim: subprocess.Popen[str]) -> str:
    sim.send_signal(signal.SIGINT)
    _, err = sim.communicate(timeout=15)
    return err


def wait_for_file(d: Path, timeout: float = 20.0) -> Path:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        files = list(d.glob("*.mcap"))
        if files and files[0].stat().st_size > 2000:
            return files[0]
        time.sleep(0.1)
    raise AssertionError("no trial file appeared")


def test_kill_9_loses_at_most_a_second_and_the_file_reports(
    tmp_path: Path, env: dict[str, str]
) -> None:
    sim, port = start_sim(tmp_path, env, "--scenario", "flat")
    out = tmp_path / "trials"
    try:
        rec = subprocess.Popen(
            [*cli("twip-record"), "--port", port, "--out", str(out)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
        )
        wait_for_file(out)
        time.sleep(4.0)
        killed_ns = time.time_ns()
        os.kill(rec.pid, signal.SIGKILL)
        rec.wait(timeout=10)
    finally:
        stop_sim(sim)
    (path,) = out.glob("*.mcap")
    tr = load_trial(path)
    assert not tr.finished and any("unfinished" in w for w in tr.warnings)
    last_ns = int(tr.telemetry["log_time_ns"].max())
    lost_s = (killed_ns - last_ns) / 1e9
    assert 0 <= lost_s <= 1.0, f"lost {lost_s:.2f} s"
    rep = subprocess.run(
        [*cli("twip-report"), str(path), "--json", "-"],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert rep.returncode == 0
    t = json.loads(rep.stdout)["trials"][0]
    assert any("unfinished" in w for w in t["warnings"]) and t["telemetry_rate_hz"] > 20
    r = subprocess.run(
        [*cli("twip-record"), "--recover", str(path)],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    fixed = Path(r.stdout.strip())
    with open(fixed, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    fixed_tr = load_trial(fixed)
    assert fixed_tr.finished and len(fixed_tr.telemetry) == len(tr.telemetry)
    assert fixed_tr.metadata["trial"] == tr.metadata["trial"]


def test_recover_salvages_the_torn_last_chunk(tmp_path: Path) -> None:
    p = tmp_path / "t.mcap"
    w = TrialWriter(p, flush_interval_s=3600)  # one big chunk
    w.metadata("trial", {"scenario": "flat"})
    rng = np.random.default_rng(0)
    for i in range(400):
        text = rng.integers(0, 10**9, 60).astype(str)  # poorly compressible
        w.write(contract.ROBOT_TEXT.name, {"text": " ".join(text)}, i, i)
    w._writer.flush()  # the chunk is on disk, then the process "dies" mid-way through it
    size = p.stat().st_size
    w.abandon()
    data = p.read_bytes()
    p.write_bytes(data[: int(size * 0.7)])
    r = recover(p)
    assert 0 < r.salvaged_from_torn_chunk < 400 and r.messages == r.salvaged_from_torn_chunk
    assert load_trial(r.output).finished


def test_link_drop_and_rebind_at_the_same_path(tmp_path: Path, env: dict[str, str]) -> None:
    link = tmp_path / "rfcomm0"
    sim1, port = start_sim(tmp_path, env, "--link", str(link), "--scenario", "flat")
    assert port == str(link)
    out = tmp_path / "trials"
    rec = subprocess.Popen(
        [*cli("twip-record"), "--port", str(link), "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    sim2 = None
    try:
        wait_for_file(out)
        time.sleep(2.0)
        stop_sim(sim1)  # the device disappears (its symlink too)
        time.sleep(1.5)
        (tmp_path / "s2").mkdir()
        sim2, _port2 = start_sim(
            tmp_path / "s2", env, "--link", str(link), "--scenario", "flat", "--seed", "5"
        )
        back_ns = time.time_ns()
        time.sleep(3.0)
        rec.send_signal(signal.SIGINT)
        _, err = rec.communicate(timeout=20)
    finally:
        if rec.poll() is None:
            rec.kill()
        sim2_err = stop_sim(sim2) if sim2 is not None else ""
    assert rec.returncode == 0, err
    msgs, _, _ = read_file(next(out.glob("*.mcap")))
    stats = msgs[contract.LINK_STATS.name]
    assert any(s["connected"] is False for s in stats)
    assert stats[-1]["reconnects"] == 1 and stats[-1]["connected"] is True
    notes = [e["text"] for e in msgs[contract.TRIAL_EVENT.name] if e["kind"] == "note"]
    assert any(n.startswith("link lost") for n in notes)
    assert any(n.startswith("link back after") for n in notes)
    # telemetry from both robots is in the one file, and the gap is where the drop was
    tr = load_trial(next(out.glob("*.mcap")))
    log = tr.telemetry["log_time_ns"].to_numpy()
    first_after = log[log > back_ns]
    assert len(first_after) > 40
    reconnect_s = (first_after[0] - back_ns) / 1e9
    assert reconnect_s < 1.5, f"reconnect took {reconnect_s:.2f} s"
    assert np.diff(np.sort(log)).max() > 1.0
    assert sim2_err.rstrip().endswith("S")  # the new robot got the stop


def test_robot_reboot_mid_trial(tmp_path: Path, env: dict[str, str]) -> None:
    sim, port = start_sim(tmp_path, env, "--scenario", "flat", "--t0-ms", "500000")
    out = tmp_path / "trials"
    try:
        rec = subprocess.Popen(
            [*cli("twip-record"), "--port", port, "--out", str(out), "--duration", "7"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        wait_for_file(out)
        time.sleep(2.5)
        sim.send_signal(signal.SIGUSR1)
        _, err = rec.communicate(timeout=30)
    finally:
        sim_err = stop_sim(sim)
    assert rec.returncode == 0, err
    assert "after 1 reboots" in sim_err
    path = next(out.glob("*.mcap"))
    msgs, _, _ = read_file(path)
    assert msgs[contract.CLOCK_SYNC.name][-1]["robot_reboots"] == 1
    assert msgs[contract.LINK_STATS.name][-1]["lost_frames"] <= 1
    assert [e["code"] for e in msgs[contract.ROBOT_EVENT.name]].count("BOOT") >= 1
    tr = load_trial(path)
    t = tr.telemetry["t_s"].to_numpy()
    ms = tr.telemetry["t_robot_ms"].to_numpy()
    assert ms.min() < 2000 < 500000 < ms.max()  # millis restarted
    assert np.all(np.diff(t) > 0) and np.diff(t).max() < 0.3  # the time axis did not jump
    # publish times stay on the host clock across the reboot (frames read in one burst
    # share a receive time; the estimate places them earlier, never later)
    pub = tr.telemetry["publish_time_ns"].to_numpy()
    lag_ms = (tr.telemetry["log_time_ns"].to_numpy() - pub) / 1e6
    assert lag_ms.min() >= 0 and np.median(lag_ms) < 20 and lag_ms.max() < 250


def _tmpfs(path: Path, size: str) -> bool:
    path.mkdir()
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True
    )
    return r.returncode == 0


def test_full_disk_is_reported_loudly_and_the_robot_stopped(
    tmp_path: Path, env: dict[str, str]
) -> None:
    small = tmp_path / "small"
    if not _tmpfs(small, "600k"):
        pytest.skip(
            "cannot mount a tmpfs here (not root?); "
            "test_writer.py covers a full disk with a failing file object"
        )
    try:
        sim, port = start_sim(tmp_path, env, "--scenario", "flat", "--camera-port", "0")
        assert sim.stdout is not None
        url = sim.stdout.readline().split(" on ", 1)[1].strip()
        try:
            rec = subprocess.run(
                [
                    *cli("twip-record"),
                    "--port",
                    port,
                    "--camera",
                    url,
                    "--out",
                    str(small),
                    "--duration",
                    "30",
                ],
                capture_output=True,
                text=True,
                env=env,
                timeout=60,
            )
        finally:
            sim_err = stop_sim(sim)
        assert rec.returncode == 1
        assert "WRITE FAILED" in rec.stderr and "No space left" in rec.stderr
        assert "Traceback" not in rec.stderr
        assert sim_err.rstrip().endswith("S")
    finally:
        subprocess.run(["umount", str(small)], capture_output=True)


def test_removed_file_stops_the_recorder(tmp_path: Path, env: dict[str, str]) -> None:
    sim, port = start_sim(tmp_path, env, "--scenario", "flat")
    out = tmp_path / "trials"
    try:
        rec = subprocess.Popen(
            [*cli("twip-record"), "--port", port, "--out", str(out)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        path = wait_for_file(out)
        time.sleep(1.0)
        path.unlink()
        _, err = rec.communicate(timeout=20)
    finally:
        sim_err = stop_sim(sim)
    assert rec.returncode == 1
    assert "WRITE FAILED" in err and "removed" in err
    assert sim_err.rstrip().endswith("S")


@pytest.mark.parametrize("how", ["sigterm", "duration", "exception"])
def test_every_exit_path_sends_s_first(
    how: str, tmp_path: Path, env: dict[str, str], monkeypatch: pytest.MonkeyPatch
) -> None:
    sim, port = start_sim(tmp_path, env, "--scenario", "flat")
    out = tmp_path / "trials"
    try:
        if how == "exception":
            # in this process: the recorder's pipeline fails after a while
            from recorder.core import TrialRecorder
            from recorder.session import RecordOptions, record

            real = TrialRecorder.feed
            calls = [0]

            def failing(self: TrialRecorder, data: bytes, host_ns: int) -> None:
                calls[0] += 1
                if calls[0] > 40:
                    raise RuntimeError("injected failure")
                real(self, data, host_ns)

            monkeypatch.setattr(TrialRecorder, "feed", failing)
            with pytest.raises(RuntimeError, match="injected"):
                record(RecordOptions(port=port, out=out, status=False), threading.Event())
        else:
            args = ["--duration", "2"] if how == "duration" else []
            rec = subprocess.Popen(
                [*cli("twip-record"), "--port", port, "--out", str(out), *args],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
                text=True,
                env=env,
            )
            if how == "sigterm":
                wait_for_file(out)
                time.sleep(1.0)
                rec.send_signal(signal.SIGTERM)
            _, err = rec.communicate(timeout=20)
            assert rec.returncode == 0, err
    finally:
        sim_err = stop_sim(sim)
    assert sim_err.rstrip().endswith("commands received: S")
    msgs, _, _ = read_file(next(out.glob("*.mcap")))
    end = msgs[contract.TRIAL_EVENT.name][-1]
    assert end["kind"] == "end"
    assert end["status"] == ("aborted" if how == "exception" else "ok")
