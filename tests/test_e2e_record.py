"""End to end: `twip-sim serve` and `twip-record` as separate processes over a real pty."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from recorder import contract
from recorder.protocol import Decoder, RobotText

from .conftest import cli

pytestmark = pytest.mark.slow


def start_sim(tmp: Path, env: dict[str, str], *extra: str) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen(
        [*cli("twip-sim"), "serve", "--sent-log", str(tmp / "sent.jsonl"), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert line.startswith("twip-sim: robot on "), line + (
        proc.stderr.read() if proc.stderr else ""
    )
    return proc, line.split(" on ", 1)[1].strip()


def read_file(
    path: Path,
) -> tuple[dict[str, list[dict]], dict[str, str], dict[str, dict[str, str]]]:
    with open(path, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        assert summary is not None, "file has no summary: it was not finished"
        schemas = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
        msgs: dict[str, list[dict]] = {}
        for _s, ch, m in r.iter_messages():
            msgs.setdefault(ch.topic, []).append(json.loads(m.data))
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
    return msgs, schemas, meta


def sent_frames(log: Path) -> list[tuple[object, bool]]:
    out = []
    for line in log.read_text().splitlines():
        rec = json.loads(line)
        (f,) = [x for x in Decoder().feed(rec["frame"].encode()) if not isinstance(x, RobotText)]
        out.append((f, rec["corrupted"]))
    return out


def key(kind: str, m: dict) -> tuple:
    return (kind, m["t_robot_ms"], m["seq"])


def test_record_live_sim_over_pty_then_report(tmp_path: Path, env: dict[str, str]) -> None:
    sim, port = start_sim(
        tmp_path,
        env,
        "--scenario",
        "speed_bump",
        "--payload-g",
        "20",
        "--seed",
        "4",
        "--corrupt",
        "0.05",
        "--noise",
        "0.03",
    )
    try:
        rec = subprocess.run(
            [
                *cli("twip-record"),
                "--port",
                port,
                "--out",
                str(tmp_path / "trials"),
                "--duration",
                "6",
                "--scenario",
                "speed_bump",
                "--payload-g",
                "20",
                "--controller",
                "lqr",
                "--note",
                "e2e",
            ],
            capture_output=True,
            text=True,
            env=env,
            timeout=60,
        )
    finally:
        sim.send_signal(signal.SIGINT)
        _, sim_err = sim.communicate(timeout=10)
    assert rec.returncode == 0, rec.stderr
    assert "Traceback" not in rec.stderr
    (path,) = (tmp_path / "trials").glob("*.mcap")
    assert path.name.endswith("_speed_bump_20g_lqr_t01.mcap")
    assert rec.stdout.strip() == str(path)
    msgs, schemas, meta = read_file(path)

    # topics and schemas of the contract
    for topic in (
        contract.TELEMETRY,
        contract.ROBOT_EVENT,
        contract.COMMAND_ACK,
        contract.LINK_STATS,
        contract.CLOCK_SYNC,
        contract.TRIAL_EVENT,
        contract.COMMAND,
    ):
        assert schemas[topic.name] == topic.schema_name
        assert msgs[topic.name], topic.name
    assert meta["trial"]["scenario"] == "speed_bump"
    assert meta["trial"]["payload_g"] == "20" and meta["trial"]["notes"] == "e2e"
    assert meta["trial"]["source"] == "robot"

    # every valid frame the sim sent while recording is in the file, no corrupt one is
    got = {key("T", m) for m in msgs[contract.TELEMETRY.name]}
    got |= {key("E", m) for m in msgs[contract.ROBOT_EVENT.name]}
    got |= {key("A", m) for m in msgs[contract.COMMAND_ACK.name]}
    sent = sent_frames(tmp_path / "sent.jsonl")
    kinds = {"Telemetry": "T", "RobotEvent": "E", "CommandAck": "A"}
    sent_keys = [((kinds[type(f).__name__], f.t_ms, f.seq), bad) for f, bad in sent]
    idx = [i for i, (k, bad) in enumerate(sent_keys) if k in got]
    first, last = idx[0], idx[-1]
    window = sent_keys[first + 1 : last]  # the first may have been cut by the port's open
    missing = [k for k, bad in window if not bad and k not in got]
    assert not missing, f"valid frames missing from the file: {missing[:5]}"
    corrupted_in_file = [k for k, bad in sent_keys if bad and k in got]
    assert not corrupted_in_file
    n_bad = sum(bad for _, bad in window)
    stats = msgs[contract.LINK_STATS.name][-1]
    assert n_bad > 0
    assert n_bad <= stats["bad_checksum"] <= n_bad + 2
    assert stats["malformed"] >= 1  # noise lines
    assert stats["frames_ok"] == len(got)
    # corrupt frames show up as seq gaps, nothing else is lost on a pty
    assert stats["lost_frames"] <= stats["bad_checksum"] + 1
    assert len(msgs[contract.TELEMETRY.name]) > 6 * 22  # ~25 Hz for 6 s

    # the trial events: start, disturbance (from the robot's DISTURBANCE event), end
    kinds_seen = [e["kind"] for e in msgs[contract.TRIAL_EVENT.name]]
    assert kinds_seen[0] == "start" and kinds_seen[-1] == "end"
    assert "disturbance" in kinds_seen
    assert msgs[contract.TRIAL_EVENT.name][-1]["status"] == "ok"
    # the recorder stopped the robot and the robot acknowledged it
    assert msgs[contract.COMMAND.name][-1]["command"] == "S"
    assert any(a["command"] == "S" for a in msgs[contract.COMMAND_ACK.name])
    assert "commands received: FS" in sim_err or "commands received: S" in sim_err

    rep = subprocess.run(
        [*cli("twip-report"), str(path), "--json", "-"],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert rep.returncode == 0, rep.stderr
    report = json.loads(rep.stdout)
    (t,) = report["trials"]
    assert t["scenario"] == "speed_bump" and t["payload_g"] == 20
    assert t["success"] is True and t["tip_over"] is False
    assert 8.0 < t["peak_pitch_deg"] < 25.0
    assert t["onset_s"] is not None and t["peak_time_s"] > t["onset_s"]
    assert 22 < t["telemetry_rate_hz"] < 27
    assert report["errors"] == []
    assert "speed_bump" in rep.stderr  # the table went to stderr with --json -


def test_sigint_finishes_the_file_and_stops_the_robot(tmp_path: Path, env: dict[str, str]) -> None:
    sim, port = start_sim(tmp_path, env, "--scenario", "flat", "--t0-ms", str(2**32 - 1500))
    try:
        rec = subprocess.Popen(
            [*cli("twip-record"), "--port", port, "--out", str(tmp_path)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        time.sleep(4.0)
        rec.send_signal(signal.SIGINT)
        _out, err = rec.communicate(timeout=20)
    finally:
        sim.send_signal(signal.SIGTERM)
        sim.communicate(timeout=10)
    assert rec.returncode == 0, err
    assert "Traceback" not in err
    (path,) = tmp_path.glob("*.mcap")
    msgs, _, _ = read_file(path)
    assert msgs[contract.TRIAL_EVENT.name][-1]["kind"] == "end"
    assert any(a["command"] == "S" for a in msgs[contract.COMMAND_ACK.name])
    # robot millis wrapped during the recording: the report's time axis does not jump
    ms = [m["t_robot_ms"] for m in msgs[contract.TELEMETRY.name]]
    assert max(ms) > 2**32 - 1000 and min(ms) < 2000
    rep = subprocess.run(
        [*cli("twip-report"), str(path), "--json", "-"],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    t = json.loads(rep.stdout)["trials"][0]
    assert 22 < t["telemetry_rate_hz"] < 27


def test_record_in_process_sim(tmp_path: Path, env: dict[str, str]) -> None:
    rec = subprocess.run(
        [
            *cli("twip-record"),
            "--port",
            "sim",
            "--scenario",
            "speed_bump",
            "--payload-g",
            "20",
            "--seed",
            "2",
            "--out",
            str(tmp_path),
            "--duration",
            "7",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert rec.returncode == 0, rec.stderr
    (path,) = tmp_path.glob("*.mcap")
    msgs, schemas, meta = read_file(path)
    assert meta["trial"]["source"] == "sim" and json.loads(meta["sim"]["model"])["lqr_k"]
    truth = msgs[contract.SIM_TRUTH.name]
    assert schemas[contract.SIM_TRUTH.name] == "twip.SimTruth"
    assert len(truth) > 90 * 6  # 100 Hz
    assert any(e["kind"] == "disturbance" for e in msgs[contract.TRIAL_EVENT.name])


def test_record_over_a_socket_url(tmp_path: Path, env: dict[str, str]) -> None:
    sim, port = start_sim(tmp_path, env, "--tcp", "0", "--scenario", "flat")
    assert port.startswith("socket://127.0.0.1:")
    try:
        rec = subprocess.run(
            [*cli("twip-record"), "--port", port, "--out", str(tmp_path), "--duration", "3"],
            capture_output=True,
            text=True,
            env=env,
            timeout=60,
        )
    finally:
        sim.send_signal(signal.SIGINT)
        _, err = sim.communicate(timeout=10)
    assert rec.returncode == 0, rec.stderr
    (path,) = tmp_path.glob("*.mcap")
    msgs, _, _ = read_file(path)
    assert len(msgs[contract.TELEMETRY.name]) > 50
    assert "commands received: " in err and err.rstrip().endswith("S")


def test_csv_mode_over_a_socket(tmp_path: Path, env: dict[str, str]) -> None:
    import socket
    import threading

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]

    def robot() -> None:
        conn, _ = srv.accept()
        time.sleep(0.3)  # pyserial's socket:// flushes its input just after connecting
        conn.sendall(b"MPU6050 ready\r\n")
        for i in range(60):
            conn.sendall(f"{i * 40},{0.1 * i:.2f},{i},{-i}\r\n".encode())
            time.sleep(0.01)
        conn.recv(16)
        conn.close()

    th = threading.Thread(target=robot, daemon=True)
    th.start()
    rec = subprocess.run(
        [
            *cli("twip-record"),
            "--port",
            f"socket://127.0.0.1:{port}",
            "--format",
            "csv",
            "--columns",
            "t_ms,pitch_deg,pwm_l,pwm_r",
            "--out",
            str(tmp_path),
            "--duration",
            "2",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    th.join(5)
    srv.close()
    assert rec.returncode == 0, rec.stderr
    (path,) = tmp_path.glob("*.mcap")
    msgs, _, _ = read_file(path)
    tel = msgs[contract.TELEMETRY.name]
    assert len(tel) == 60 and tel[10]["pitch_deg"] == 1.0 and tel[10]["pwm_right"] == -10
    assert all(t["checked"] is False for t in tel)
    assert msgs[contract.ROBOT_TEXT.name][0]["text"] == "MPU6050 ready"


def test_live_status_line_on_a_tty(tmp_path: Path, env: dict[str, str]) -> None:
    import os
    import pty

    master, slave = pty.openpty()
    rec = subprocess.Popen(
        [
            *cli("twip-record"),
            "--port",
            "sim",
            "--out",
            str(tmp_path),
            "--duration",
            "3",
            "--seed",
            "1",
        ],
        stdout=subprocess.DEVNULL,
        stderr=slave,
        env=env,
    )
    os.close(slave)
    seen = b""
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            chunk = os.read(master, 4096)
        except OSError:
            break
        if not chunk:
            break
        seen += chunk
    rec.wait(timeout=20)
    os.close(master)
    text = seen.decode(errors="replace")
    assert "REC" in text and "telemetry" in text and "Hz" in text and "KiB" in text
    assert "\r" in text  # one line, rewritten in place
    # and without a TTY the recorder is quiet but for its summary
    quiet = subprocess.run(
        [*cli("twip-record"), "--port", "sim", "--out", str(tmp_path), "--duration", "1"],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert "REC" not in quiet.stderr and quiet.returncode == 0
