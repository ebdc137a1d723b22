"""Firmware in the loop: the real sketch under simavr (firmware/fil/) balancing the robot.

Everything real: the sketch and the harness are built here with avr-gcc and gcc
against libsimavr, the harness runs the ELF on a simulated ATmega328P, and the
end-to-end tests record `twip-sim serve --firmware` through its pty and
`twip-record --port sim --firmware` in process, then read the trial files.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from mcap.reader import make_reader

from recorder.protocol import CommandAck, Decoder, RobotEvent, Telemetry

from .conftest import ROOT, cli
from .test_e2e_record import start_sim
from .test_sim_serve import stop

FW = ROOT / "firmware"
HAVE_TOOLS = (
    shutil.which("avr-gcc") is not None
    and Path("/usr/share/arduino/hardware/arduino/avr/cores").is_dir()
    and Path("/usr/include/simavr/sim_avr.h").is_file()
    and shutil.which("gcc") is not None
)
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        not HAVE_TOOLS,
        reason="gcc-avr, avr-libc, arduino-core-avr and libsimavr-dev are not installed "
        "(.ci/run installs them)",
    ),
]


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, Path]]:
    """(sketch ELF, harness) built by `make -C firmware sketch fil` into a fresh folder."""
    build = tmp_path_factory.mktemp("fil_build")
    r = subprocess.run(
        ["make", "-C", str(FW), f"BUILD={build}", "sketch", "fil"],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    yield build / "twip_robot.elf", build / "twip_fil"


@pytest.fixture(scope="module")
def built115(built: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The sketch's ELF built with `make -C firmware sketch BAUD=115200` (its own folder)."""
    b115 = tmp_path_factory.mktemp("fil_b115")
    shutil.copytree(built[0].parent / "core", b115 / "core", copy_function=shutil.copy2)
    r = subprocess.run(
        ["make", "-C", str(FW), f"BUILD={b115}", "BAUD=115200", "sketch"],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return b115 / "twip_robot.elf"


@pytest.fixture
def fil_env(env: dict[str, str], built: tuple[Path, Path]) -> dict[str, str]:
    return {**env, "TWIP_FIL_HARNESS": str(built[1])}


def run_harness(
    harness: Path, elf: Path, steps: int, acc_g: tuple[float, float, float], rx_at: dict[int, bytes]
) -> tuple[list[object], list[tuple[int, int]], bool, int]:
    """Step the harness with fixed sensors: (decoded frames, duties per step, MPU awake, config)."""
    import os

    from sim.fil import FirmwareHarness, FirmwareInfo

    os.environ["TWIP_FIL_HARNESS"] = str(harness)
    try:
        h = FirmwareHarness(FirmwareInfo(elf, ""))
        dec = Decoder()
        frames: list[object] = []
        duties = []
        r = None
        for i in range(steps):
            r = h.step(16000, acc_g, (0.0, 0.0, 0.0), (0, 0), rx_at.get(i, b""))
            frames += dec.feed(r.tx)
            duties.append((round(r.duty_left * 256), round(r.duty_right * 256)))
        h.close()
    finally:
        del os.environ["TWIP_FIL_HARNESS"]
    assert r is not None
    return frames, duties, r.mpu_awake, r.mpu_config


def test_the_sketch_reads_the_virtual_mpu6050_and_drives_the_motors(
    built: tuple[Path, Path],
) -> None:
    """Held 5 deg forward, the sketch's pitch converges to 5 deg (I2C, scaling, axes) and it
    drives forward to catch itself (duty off the timer registers, + = forward)."""
    import math

    elf, harness = built
    th = math.radians(5.0)
    # a static tilt forward: specific force in the chip's frame (X forward, Z up)
    frames, duties, awake, config = run_harness(
        harness, elf, 3000, (-math.sin(th), 0.0, math.cos(th)), {2000: b"S"}
    )
    assert awake and config == 3  # PWR_MGMT_1 woken, CONFIG = DLPF 44 Hz, as the sketch sets
    tel = [f for f in frames if isinstance(f, Telemetry)]
    assert isinstance(frames[0], RobotEvent) and frames[0].code == "BOOT"
    assert 70 <= len(tel) <= 80  # 25 Hz for 3 s
    late = [t.pitch_deg for t in tel if t.t_ms > 2500]
    assert late and all(abs(p - 5.0) < 0.3 for p in late), late
    assert all(d[0] > 0 and d[1] > 0 for d in duties[1500:])  # leaning forward: drive forward
    acks = [f for f in frames if isinstance(f, CommandAck)]
    assert [a.command for a in acks] == ["S"] and 1995 <= acks[0].t_ms <= 2010


def test_encoder_edges_are_counted_by_the_sketch(built: tuple[Path, Path], built115: Path) -> None:
    """Quadrature edges on D2/D4 and D3/D12 reach the sketch's counters exactly, both signs,
    through its pull-ups (at 115200 bit/s its telemetry carries the counts)."""
    import os

    from sim.fil import FirmwareHarness, FirmwareInfo

    os.environ["TWIP_FIL_HARNESS"] = str(built[1])
    try:
        h = FirmwareHarness(FirmwareInfo(built115, ""))
        dec = Decoder()
        tel: list[Telemetry] = []
        for i in range(2500):
            q = min(i, 2000)  # left 3 states per ms forward, right 1 per ms backward
            r2 = h.step(16000, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (3 * q, -q), b"")
            tel += [f for f in dec.feed(r2.tx) if isinstance(f, Telemetry)]
        h.close()
    finally:
        del os.environ["TWIP_FIL_HARNESS"]
    last = tel[-1]
    assert (last.enc_left, last.enc_right) == (3000, -1000), last  # 2 states per count


def record_serve(
    tmp: Path, env: dict[str, str], elf: Path, scenario: str, payload: str, duration: float
) -> tuple[Path, str]:
    sim, port = start_sim(
        tmp,
        env,
        "--firmware",
        str(elf),
        "--scenario",
        scenario,
        "--payload-g",
        payload,
        "--seed",
        "1",
    )
    try:
        r = subprocess.run(
            [
                *cli("twip-record"),
                "--port",
                port,
                "--out",
                str(tmp / "t"),
                "--duration",
                str(duration),
                "--scenario",
                scenario,
                "--payload-g",
                payload,
                "--quiet",
            ],
            capture_output=True,
            text=True,
            env=env,
            timeout=180,
        )
        assert r.returncode == 0, r.stderr
    finally:
        err = stop(sim)
    (path,) = (tmp / "t").glob("*.mcap")
    return path, err


def topics(path: Path) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    with open(path, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages():
            out.setdefault(ch.topic, []).append(json.loads(m.data))
    return out


def report(path: Path, env: dict[str, str]) -> dict:
    r = subprocess.run(
        [*cli("twip-report"), str(path), "--json", "-"],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)["trials"][0]


def test_serve_firmware_flat_trial_balances_acks_and_stops(
    tmp_path: Path, fil_env: dict[str, str], built: tuple[Path, Path]
) -> None:
    path, err = record_serve(tmp_path, fil_env, built[0], "flat", "0", 8)
    assert "firmware twip_robot.elf under simavr" in err
    t = report(path, fil_env)
    assert t["success"] and not t["tip_over"], t
    assert t["telemetry_rate_hz"] >= 20 and t["lost_frames"] == 0, t
    m = topics(path)
    boot = [e for e in m["/robot/event"] if e.get("code") == "BOOT"]
    assert boot and "reference firmware" in boot[0]["text"]  # the sketch's own BOOT
    acks = [a["command"] for a in m["/robot/ack"]]
    assert acks[:2] == ["F", "S"], acks  # the operator's script, through the UART
    tel = m["/robot/telemetry"]
    assert all(abs(x["pitch_deg"]) < 15 for x in tel)
    # S: the drive stops, the motors come back to holding the balance only
    s_ms = next(a["t_robot_ms"] for a in m["/robot/ack"] if a["command"] == "S")
    f_ms = next(a["t_robot_ms"] for a in m["/robot/ack"] if a["command"] == "F")
    late = [x for x in tel if x["t_robot_ms"] > s_ms + 2500]
    driving = [x for x in tel if f_ms + 200 < x["t_robot_ms"] < s_ms]
    mean = lambda xs: sum(abs(x["pwm_left"] + x["pwm_right"]) / 2 for x in xs) / len(xs)  # noqa: E731
    assert late and driving and mean(late) < 20 and mean(late) < mean(driving), (
        mean(late),
        mean(driving),
    )


def test_serve_firmware_speed_bump_recovers(
    tmp_path: Path, fil_env: dict[str, str], built: tuple[Path, Path]
) -> None:
    path, err = record_serve(tmp_path, fil_env, built[0], "speed_bump", "20", 12)
    # the command it prints records with the labels of what it runs
    assert "record it with: twip-record --port /dev/pts/" in err, err
    assert " --scenario speed_bump --payload-g 20\n" in err, err
    # its last line: the time it served and the recording's own length, not the idle robot's
    last = err.strip().splitlines()[-1]
    assert re.search(
        r"stopped after 0 reboots, 1 recordings \(the last 1[12]\.\d s .*, \d+\.\d s served;", last
    ), last
    t = report(path, fil_env)
    assert t["success"] and t["recovered"], t
    assert t["telemetry_rate_hz"] >= 20 and t["lost_frames"] == 0, t
    assert [a["command"] for a in topics(path)["/robot/ack"]][:2] == ["F", "S"]


def record_sim(tmp: Path, env: dict[str, str], elf: Path, *extra: str) -> tuple[Path, dict]:
    """`twip-record --port sim --firmware elf` with `extra`: (trial file, its metadata)."""
    argv = ["--port", "sim", "--firmware", str(elf), "--out", str(tmp), *extra, "--quiet"]
    r = subprocess.run(
        [*cli("twip-record"), *argv],
        capture_output=True,
        text=True,
        env=env,
        timeout=180,
    )
    assert r.returncode == 0, r.stderr
    (path,) = tmp.glob("*.mcap")
    with open(path, "rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    return path, meta


def test_record_port_sim_firmware_has_the_elf_in_its_metadata(
    tmp_path: Path, fil_env: dict[str, str], built: tuple[Path, Path]
) -> None:
    """The sketch's controller is the user's: --controller labels it, truthfully, everywhere."""
    import hashlib

    elf = built[0]
    path, meta = record_sim(
        tmp_path, fil_env, elf, "--scenario", "speed_bump", "--payload-g", "20", "--seed", "1",
        "--controller", "pid",
    )  # fmt: skip
    assert path.name.endswith("_speed_bump_20g_pid_t01.mcap"), path.name
    assert meta["trial"]["controller"] == "pid", meta["trial"]
    assert meta["sim"]["firmware"] == "twip_robot.elf"
    assert meta["sim"]["firmware_sha256"] == hashlib.sha256(elf.read_bytes()).hexdigest()
    model = json.loads(meta["sim"]["model"])
    setup = model["setup"]
    assert setup["controller"] == "pid" and "USER CODE" in setup["controller_is"]
    # the Python model's gains are not what ran: not in the record
    assert "pid" not in model and "lqr_k" not in model, sorted(model)
    assert setup["baud"] == 9600 and "telemetry_hz" not in setup, setup
    t = report(path, fil_env)
    assert t["success"] and t["recovered"] and t["onset_s"] is not None, t
    truth = topics(path)["/sim/truth"]
    assert max(abs(x["pitch_deg"]) for x in truth) < 30


@pytest.mark.parametrize(
    ("argv", "msg"),
    [
        (
            ["twip-record", "--port", "/dev/null", "--firmware", "x.elf"],
            "--firmware needs --port sim",
        ),
        (["twip-sim", "serve", "--firmware", "nope.elf"], "--firmware nope.elf: cannot read it"),
        (["twip-sim", "serve", "--firmware", "pyproject.toml"], "not an AVR ELF file"),
        (
            ["twip-record", "--port", "sim", "--firmware", "ELF", "--baud", "115200"],
            "--baud does not apply with --firmware",
        ),
        (
            ["twip-sim", "serve", "--firmware", "ELF", "NOHARNESS"],
            "the harness /nonexistent is not built (TWIP_FIL_HARNESS names it; build it "
            f"with make -C {FW.resolve()} fil)",
        ),
    ],
)
def test_bad_firmware_options_are_refused_in_one_line(
    argv: list[str], msg: str, fil_env: dict[str, str], built: tuple[Path, Path]
) -> None:
    argv = [str(built[0]) if a == "ELF" else a for a in argv]
    if "NOHARNESS" in argv:
        argv.remove("NOHARNESS")
        fil_env = {**fil_env, "TWIP_FIL_HARNESS": "/nonexistent"}
    r = subprocess.run(
        [*cli(argv[0]), *argv[1:]],
        capture_output=True,
        text=True,
        env=fil_env,
        timeout=60,
        cwd=ROOT,
    )
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and msg in lines[0], r.stderr


def test_record_port_sim_firmware_at_115200_says_the_sketchs_baud(
    tmp_path: Path, fil_env: dict[str, str], built115: Path
) -> None:
    """A BAUD=115200 sketch: the start event and the sim metadata give its UBRR0's baud."""
    path, meta = record_sim(
        tmp_path, fil_env, built115, "--duration", "2", "--seed", "2", "--controller", "my pd"
    )
    setup = json.loads(meta["sim"]["model"])["setup"]
    assert setup["baud"] == 115200 and setup["controller"] == "my pd", setup
    assert "telemetry_hz" not in setup, setup
    m = topics(path)
    (start,) = [e for e in m["/trial/event"] if e["kind"] == "start"]
    assert start["text"] == "recording sim at 115200 bit/s", start
    tel = m["/robot/telemetry"]
    assert tel and all(x.get("enc_left") is not None for x in tel), tel[:2]


@pytest.mark.parametrize(
    ("regs", "baud"),
    [
        ((207, 0x02, 0x18), 9600),  # Arduino's Serial.begin(9600): U2X0, UBRR0 207
        ((16, 0x02, 0x18), 115200),  # 117647 bit/s, 2.1 % fast: the 115200 of Arduinos
        ((16, 0x00, 0x18), 57600),  # no U2X0 (Arduino's 57600 at 16 MHz)
        ((3, 0x00, 0x18), 250000),
        ((1000, 0x00, 0x18), 999),  # no standard rate within 3 %: the register's own
        ((207, 0x02, 0x00), None),  # transmitter off: the sketch has not set it yet
    ],
)
def test_the_baud_comes_from_uart0s_registers(regs: tuple[int, int, int], baud: int) -> None:
    from sim.fil import register_baud

    assert register_baud(*regs) == baud


def test_the_harness_hint_names_the_installed_firmware_folder(
    built: tuple[Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Without TWIP_FIL_HARNESS the missing harness is the installed tree's: the hint names
    that folder absolutely, whatever the current folder is."""
    import sim.fil
    from recorder.errors import ConfigError

    monkeypatch.delenv("TWIP_FIL_HARNESS", raising=False)
    monkeypatch.setattr(sim.fil, "FIRMWARE_DIR", tmp_path / "firmware")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError) as e:
        sim.fil.check_firmware(built[0])
    h = tmp_path / "firmware" / "build" / "twip_fil"
    assert str(e.value) == (
        f"--firmware: the harness {h} is not built "
        f"(make -C {tmp_path / 'firmware'} fil; needs libsimavr-dev)"
    )
