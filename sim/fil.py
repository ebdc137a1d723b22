"""Firmware in the loop: the harness process (`firmware/fil/twip_fil`) and its lockstep protocol.

The harness runs the sketch's ELF on a simulated ATmega328P (libsimavr,
16 MHz) and exchanges, once per physics step, the world's side over its
stdin/stdout: the specific force and rates at the MPU6050, the encoders'
quadrature states and the bytes for the UART's receiver go in; the motor
duty read from the timer and port registers and the bytes the UART sent come
back. `FirmwareHarness.step` is one exchange; `sim.fil_robot` builds the
simulated robot around it.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import struct
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from recorder.errors import ConfigError, LinkError

F_CPU_HZ = 16_000_000
REQ = struct.Struct("<I3f3f2iH")  # cycles, acc g xyz, gyro deg/s xyz, enc q L R, n_rx
REP = struct.Struct("<Q2h5BBBBIHBBH")  # cycle, duty L R, tccr0a ocr0a ocr0b portd portb,
#                                     mpu awake, mpu config, cpu state, twi reads,
#                                     ubrr0, ucsr0a, ucsr0b, n_tx
CPU_CRASHED = 7  # simavr's cpu_Crashed
U2X0 = 1 << 1  # UCSR0A: double speed, divisor 8
TXEN0 = 1 << 3  # UCSR0B: transmitter on
STANDARD_BAUDS = (
    300,
    1200,
    2400,
    4800,
    9600,
    14400,
    19200,
    28800,
    38400,
    57600,
    115200,
    230400,
    250000,
    500000,
    1000000,
)
ROOT = Path(__file__).resolve().parents[1]
FIRMWARE_DIR = ROOT / "firmware"


def harness_path() -> Path:
    """The harness binary: $TWIP_FIL_HARNESS, else `make -C firmware fil`'s output."""
    env = os.environ.get("TWIP_FIL_HARNESS")
    return Path(env) if env else FIRMWARE_DIR / "build" / "twip_fil"


@dataclass(frozen=True)
class FirmwareInfo:
    path: Path
    sha256: str

    @property
    def name(self) -> str:
        return self.path.name


def check_firmware(elf: Path, opt: str = "--firmware") -> FirmwareInfo:
    """The ELF readable and an AVR ELF, the harness built: else a `ConfigError` naming `opt`."""
    try:
        data = elf.read_bytes()
    except OSError as e:
        raise ConfigError(f"{opt} {elf}: cannot read it ({e.strerror or e})") from None
    # ELF magic, 32-bit, little-endian, e_machine 83 (Atmel AVR)
    if data[:4] != b"\x7fELF" or len(data) < 20 or struct.unpack_from("<H", data, 18)[0] != 83:
        raise ConfigError(
            f"{opt} {elf}: not an AVR ELF file (build it with make -C firmware sketch)"
        )
    h = harness_path()
    if not os.access(h, os.X_OK):
        how = (
            f"TWIP_FIL_HARNESS names it; build it with make -C {FIRMWARE_DIR} fil"
            if os.environ.get("TWIP_FIL_HARNESS")
            else f"make -C {FIRMWARE_DIR} fil; needs libsimavr-dev"
        )
        raise ConfigError(f"{opt}: the harness {h} is not built ({how})")
    return FirmwareInfo(elf, hashlib.sha256(data).hexdigest())


@dataclass
class StepResult:
    cycle: int
    duty_left: float  # -1..1, + = forward (IN1 high, IN2 low)
    duty_right: float
    tx: bytes
    mpu_awake: bool
    mpu_config: int
    twi_reads: int
    baud: int | None = None  # UART0's, from UBRR0 and U2X0; None until the sketch enables TX


def register_baud(ubrr0: int, ucsr0a: int, ucsr0b: int) -> int | None:
    """The baud UART0's registers give at 16 MHz, as the standard rate it rounds (<3 %)."""
    if not ucsr0b & TXEN0:
        return None
    actual = F_CPU_HZ / ((8 if ucsr0a & U2X0 else 16) * (ubrr0 + 1))
    near = min(STANDARD_BAUDS, key=lambda b: abs(b - actual))
    return near if abs(near - actual) / near < 0.03 else round(actual)


class FirmwareHarness:
    """One simulated ATmega328P running `elf`, from reset, stepped by the caller."""

    def __init__(self, fw: FirmwareInfo) -> None:
        self.fw = fw
        self._err = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(
            [str(harness_path()), str(fw.path)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._err,
            bufsize=0,
        )
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self._w = self.proc.stdin.fileno()
        self._r = self.proc.stdout.fileno()
        self.cycle = 0

    def _read(self, n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            chunk = os.read(self._r, n - len(buf))
            if not chunk:
                raise LinkError(f"firmware harness stopped: {self.stderr_tail()}")
            buf += chunk
        return buf

    def stderr_tail(self) -> str:
        self._err.seek(0)
        lines = [ln for ln in self._err.read().decode(errors="replace").splitlines() if ln]
        return lines[-1] if lines else f"exit status {self.proc.poll()}"

    def step(
        self,
        cycles: int,
        acc_g: tuple[float, float, float],
        gyro_dps: tuple[float, float, float],
        enc_q: tuple[int, int],
        rx: bytes = b"",
    ) -> StepResult:
        try:
            os.write(self._w, REQ.pack(cycles, *acc_g, *gyro_dps, *enc_q, len(rx)) + rx)
        except (BrokenPipeError, OSError) as e:
            raise LinkError(f"firmware harness stopped: {self.stderr_tail()}") from e
        (cycle, dl, dr, _t, _a, _b, _d, _p, awake, cfg, state, reads, ubrr, ua, ub, n_tx) = (
            REP.unpack(self._read(REP.size))
        )
        tx = self._read(n_tx) if n_tx else b""
        if state == CPU_CRASHED:
            raise LinkError(f"the firmware crashed under simavr at cycle {cycle}")
        self.cycle = cycle
        return StepResult(
            cycle, dl / 256, dr / 256, tx, bool(awake), cfg, reads, register_baud(ubrr, ua, ub)
        )

    def close(self) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(OSError):
                os.write(self._w, REQ.pack(0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
            try:
                self.proc.wait(timeout=2)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for f in (self.proc.stdin, self.proc.stdout):
            if f is not None:
                f.close()
        self._err.close()


def probe_baud(fw: FirmwareInfo, max_ms: int = 200) -> int | None:
    """The baud the sketch sets, read off UART0's registers: a separate harness runs it
    from reset (robot upright and still) until its transmitter is on, at most `max_ms`."""
    h = FirmwareHarness(fw)
    try:
        for _ in range(max_ms):
            r = h.step(F_CPU_HZ // 1000, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0, 0))
            if r.baud is not None:
                return r.baud
        return None
    finally:
        h.close()
