"""One protocol, two sides: the shared vectors against the Python decoder and encoder and the
host-compiled firmware library; the reference sketch builds for the ATmega328P; marker sheets."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import cv2
import pytest

from ccu.markers import main as markers_main
from ccu.vision import Detector
from recorder.protocol import (
    CommandAck,
    Decoder,
    RobotEvent,
    Telemetry,
    encode_ack,
    encode_event,
    encode_telemetry,
)

from .conftest import ROOT

FW = ROOT / "firmware"


def vectors() -> list[list[str]]:
    lines = (FW / "test" / "vectors.tsv").read_text().splitlines()
    return [ln.split("\t") for ln in lines if ln and not ln.startswith("#")]


def test_vectors_decode_in_python_and_the_encoder_reproduces_them() -> None:
    rows = vectors()
    assert len(rows) >= 20
    for kind, t, seq, a, b, c, d, e, f, frame in rows:
        dec = Decoder()
        out = dec.feed(frame.encode() + b"\r\n")
        if kind == "BAD":
            assert out == [] and getattr(dec.stats, t) == 1, (frame, dec.stats)
            continue
        (got,) = out
        if kind in ("T", "TX"):
            assert isinstance(got, Telemetry)
            assert (got.t_ms, got.seq, got.pwm_left, got.pwm_right) == (
                int(t),
                int(seq),
                int(b),
                int(c),
            )
            assert round(got.pitch_deg * 100) == int(a)
            rate = int(d) / 10 if kind == "TX" else None
            enc = (int(e), int(f)) if kind == "TX" else (None, None)
            assert got.pitch_rate_dps == rate and (got.enc_left, got.enc_right) == enc
            again = encode_telemetry(int(t), int(seq), int(a) / 100, int(b), int(c), rate, *enc)
        elif kind == "E":
            assert got == RobotEvent(int(t), int(seq), a, b)
            again = encode_event(int(t), int(seq), a, b)
        else:
            assert got == CommandAck(int(t), int(seq), a)
            again = encode_ack(int(t), int(seq), a)
        assert again == frame.encode() + b"\r\n"


@pytest.mark.skipif(shutil.which("g++") is None, reason="g++ not installed")
def test_firmware_library_passes_the_vectors_on_the_host(tmp_path: Path) -> None:
    r = subprocess.run(
        ["make", "-C", str(FW), f"BUILD={tmp_path}", "host-test"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "vectors, commands, line limit, rate limit: ok" in r.stdout


@pytest.mark.skipif(
    shutil.which("avr-gcc") is None
    or not Path("/usr/share/arduino/hardware/arduino/avr/cores").is_dir(),
    reason="gcc-avr, avr-libc and arduino-core-avr are not installed (.ci/run installs them)",
)
def test_sketch_compiles_for_the_atmega328p(tmp_path: Path) -> None:
    r = subprocess.run(
        ["make", "-C", str(FW), f"BUILD={tmp_path}", "sketch"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    flash = re.search(r"Program:\s+(\d+) bytes \(([\d.]+)% Full\)", r.stdout)
    ram = re.search(r"Data:\s+(\d+) bytes \(([\d.]+)% Full\)", r.stdout)
    assert flash and ram, r.stdout
    print(
        f"\nATmega328P: flash {flash.group(1)} bytes ({flash.group(2)} %), "
        f"RAM {ram.group(1)} bytes ({ram.group(2)} %)"
    )
    assert int(flash.group(1)) < 30 * 1024 and int(ram.group(1)) < 1536


def test_marker_sheets_detect_with_the_right_ids(tmp_path: Path) -> None:
    assert markers_main(["--out", str(tmp_path), "--dpi", "100", "--targets", "1-3,7"]) == 0
    pages = sorted(tmp_path.glob("markers_page*.png"))
    assert pages
    found: set[int] = set()
    for p in pages:
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        found |= {m.id for m in Detector().detect(img)}
    assert found == {0, 46, 47, 48, 49, 1, 2, 3, 7}
    # printed size: the robot marker's black square is 11 cm at 100 dpi = 433 px (to a cell)
    robot = next(
        m
        for p in pages
        for m in Detector().detect(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE))
        if m.id == 0
    )
    assert abs(robot.side_px - 11 / 2.54 * 100) < 11 / 2.54 * 100 / 6
    assert markers_main(["--out", str(tmp_path), "--targets", "60"]) == 2


@pytest.mark.slow
@pytest.mark.skipif(
    shutil.which("simavr") is None or shutil.which("avr-gcc") is None,
    reason="simavr and gcc-avr are not installed (.ci/run installs them)",
)
def test_compiled_firmware_under_simavr_is_recorded(tmp_path: Path, env: dict[str, str]) -> None:
    import json
    import signal
    import sys

    from .conftest import cli

    r = subprocess.run(
        ["make", "-C", str(FW), f"BUILD={tmp_path}", "sim-demo"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    bridge = subprocess.Popen(
        [
            sys.executable,
            str(FW / "sim_demo" / "simavr_bridge.py"),
            str(tmp_path / "uart_demo.elf"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        assert bridge.stdout is not None
        port = bridge.stdout.readline().split(" on ", 1)[1].strip()
        rec = subprocess.run(
            [*cli("twip-record"), "--port", port, "--duration", "3", "--out", str(tmp_path / "t")],
            capture_output=True,
            text=True,
            env=env,
            timeout=60,
        )
    finally:
        bridge.send_signal(signal.SIGINT)
        bridge.wait(timeout=10)
        bridge.stdout.close() if bridge.stdout else None
    assert rec.returncode == 0, rec.stderr
    rep = subprocess.run(
        [*cli("twip-report"), str(tmp_path / "t"), "--json", "-"],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    t = json.loads(rep.stdout)["trials"][0]
    assert 20 < t["telemetry_rate_hz"] < 30 and t["lost_frames"] == 0
