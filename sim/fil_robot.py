"""The simulated robot with its firmware in the loop: the sketch under simavr, the physics here.

`FilRobot` is a `SimRobot` whose firmware is the real sketch: per 1 ms
physics step the harness (`sim.fil`) runs the ATmega328P for 16000 cycles
with the MPU6050 holding the step's sensor values, reads the motor duty off
the timer and port registers, and returns the UART's bytes; the physics then
integrates the step with that duty. Everything the Python firmware model does
(estimator, controller, telemetry, acks, events) is the sketch's: the commands
(the operator's script or the link's) travel into its UART at its baud, and
its frames come back out. The world stays here: ground, payload, sensor
physics and noise, the same seed's trial-to-trial variation. The gripper and
arm are part of the world too: G / O / U / D move the payload as in the model.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass

import numpy as np

from sim import kernel as K
from sim.fil import F_CPU_HZ, FirmwareHarness, FirmwareInfo, probe_baud
from sim.fil_kernel import imu, step
from sim.params import G, RobotParams
from sim.robot import BLOCK_STEPS, Emitted, SimRobot, TrialSetup

# quadrature states per wheel revolution: the sketch counts each edge of channel A,
# 2 states per count, so its 1400 counts per revolution are the model's
QUAD_PER_REV = 2 * RobotParams().enc_cpr


@dataclass
class FilStats:
    steps: int = 0
    twi_reads: int = 0
    mpu_awake: bool = False
    mpu_config: int = 0


class FilRobot(SimRobot):
    def __init__(
        self,
        setup: TrialSetup,
        fw: FirmwareInfo,
        params: RobotParams | None = None,
        baud: int | None = None,
    ) -> None:
        self.fw = fw
        self.uart_baud = baud  # what the sketch set (`probe_baud`), None if not known
        self._rx = bytearray()
        self._line = bytearray()
        self.stats = FilStats()
        self._world: list[tuple[float, str, str]] = []
        self._contact_told = False
        super().__init__(setup, params)
        # the virtual MPU6050 applies the DLPF its CONFIG register selects: no filter here
        self.p[K.P_ACC_LP] = 1e9
        self.p[K.P_MOTORS_ON] = 1.0
        self._cycles = round(F_CPU_HZ * self.params.dt)
        self._quad = QUAD_PER_REV / (2 * math.pi)
        imu(self.x, self.p, self.path.gamma, self.path.kappa, np.zeros(K.NOISE_COLS))
        self.harness = FirmwareHarness(fw)

    # the firmware sends its own BOOT, acks, events and telemetry
    def _event(self, code: str, text: str = "", t_s: float | None = None) -> None:
        return

    def _configure_controller(self, p: np.ndarray) -> None:
        """The sketch's USER CODE is the controller: `setup.controller` is only its label."""
        self.lqr_k = None
        self.pid = None

    def metadata(self) -> dict[str, str]:
        """The model's record, saying what the firmware run is, not the Python model's defaults.

        The setup's `baud` is the one the sketch set in UBRR0 (absent if it was not
        known), `controller` the label the user gave the sketch's controller; the
        telemetry rate is the sketch's own (the report measures it), so absent.
        """
        md = super().metadata()
        model = json.loads(md["model"])
        setup = model["setup"]
        setup.pop("telemetry_hz", None)
        setup.pop("baud", None)
        if self.uart_baud is not None:
            setup["baud"] = self.uart_baud
        setup["controller_is"] = "the label of the sketch's USER CODE controller"
        setup["telemetry"] = "the sketch's own rate (not declared; the report measures it)"
        md["model"] = json.dumps(model, sort_keys=True)
        md["firmware"] = self.fw.name
        md["firmware_sha256"] = self.fw.sha256
        md["firmware_harness"] = "simavr atmega328p 16 MHz, lockstep 1 ms"
        return md

    def command(self, c: str) -> None:
        """A command byte for the robot: into the sketch's UART; the arm and gripper move here."""
        if not c or len(c) != 1:
            return
        self._rx += c.encode("ascii", "replace")
        x, pr = self.x, self.params
        if c == "G" and not self.gripped:
            self.gripped = True
        elif c == "O" and self.gripped:
            self.gripped = False
            x[K.MP_TGT] = 0.0
        elif c == "U" and not self.arm_up:
            self.arm_up = True
            if self.gripped and pr.payload_g > 0:
                x[K.MP_TGT] = pr.payload_kg
                self.lift_time_s = self.t_s
        elif c == "D" and self.arm_up:
            self.arm_up = False
            x[K.MP_TGT] = 0.0

    def _lockstep(self, nz: np.ndarray) -> None:
        x = self.x
        r = self.harness.step(
            self._cycles,
            (float(x[K.ACCX]) / G, 0.0, float(x[K.ACCZ]) / G),  # chip X forward, Y left, Z up
            (0.0, float(x[K.GYRO_MEAS]), math.degrees(float(x[K.PSID]))),
            (math.floor(x[K.PHI_L] * self._quad), math.floor(x[K.PHI_R] * self._quad)),
            bytes(self._rx),
        )
        self._rx.clear()
        # the duty the sketch set during this step drives the next one
        step(x, self.p, self.path.gamma, self.path.kappa, nz)
        x[K.PWM_L] = 255.0 * r.duty_left
        x[K.PWM_R] = 255.0 * r.duty_right
        s = self.stats
        s.steps += 1
        s.twi_reads, s.mpu_awake, s.mpu_config = r.twi_reads, r.mpu_awake, r.mpu_config
        if r.tx:
            self._frames(r.tx)

    def _frames(self, data: bytes) -> None:
        """UART bytes into lines, each emitted when its last byte has left."""
        for b in data:
            self._line.append(b)
            if b == 0x0A:
                self._out.append(Emitted(self.t_s, bytes(self._line)))
                self._line.clear()
        if len(self._line) > 512:  # no line ending: pass the bytes on as they are
            self._out.append(Emitted(self.t_s, bytes(self._line)))
            self._line.clear()

    def _block(self) -> None:
        while self._script and self._script[0][0] <= self.t_s + 1e-9:
            self.command(self._script.popleft()[1])
        noise = self._rng.standard_normal((BLOCK_STEPS, K.NOISE_COLS))
        for k in range(BLOCK_STEPS):
            self._lockstep(noise[k])
        self._check_events()
        self._record_truth()

    def _check_events(self) -> None:
        """The physics' own facts: a fall is the world's; the firmware reports what it sees."""
        x = self.x
        if x[K.EV_CONTACT] >= 0 and not self._contact_told:
            self._contact_told = True
            self._world.append(
                (float(x[K.EV_CONTACT]), "disturbance", "first contact with the obstacle")
            )
        if x[K.EV_TIP] >= 0:
            self.tipped = True
        if x[K.EV_LIFTOFF] >= 0 and not self.tipped:
            self.tipped = True
            x[K.CUT] = 1.0  # on its side: the wheels leave the ground

    def pop_world_events(self) -> list[tuple[float, str, str]]:
        """(sim t, trial event kind, text) the world saw and the firmware cannot report.

        The Python model sends the obstacle's first contact as a robot event
        (`DISTURBANCE`); the sketch does not know it, so `twip-record --port sim`
        records it as the simulator's `/trial/event` instead.
        """
        out, self._world = self._world, []
        return out

    def close(self) -> None:
        self.harness.close()


class FilFactory:
    """A `LiveSim` robot factory: each robot boots a fresh harness (an Arduino's reset).

    The sketch's baud is read once, off UART0's registers of a separate run from
    reset (`probe_baud`), so `baud` is known before the first robot exists.
    """

    def __init__(self, fw: FirmwareInfo) -> None:
        self.fw = fw
        self.baud = probe_baud(fw)

    def __call__(self, setup: TrialSetup) -> SimRobot:
        if self.baud is not None:
            setup = dataclasses.replace(setup, baud=self.baud)
        return FilRobot(setup, self.fw, baud=self.baud)


def make_robot(fw: FirmwareInfo) -> FilFactory:
    return FilFactory(fw)
