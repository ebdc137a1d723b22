"""The simulated robot as its serial link sees it: firmware behaviour around the kernel.

`SimRobot` advances the 1 kHz kernel, obeys one-byte commands, and produces
TWIP/1 bytes exactly as the firmware would: telemetry at the configured rate
(skipped when the UART buffer is full, as `Serial.availableForWrite()` would
tell the firmware), events and acks, each with the time its last byte leaves a
UART at the configured baud rate. It never sleeps or touches a clock: the
caller decides whether time is real (`sim.live`) or batch (`sim.matrix`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from recorder import contract, protocol
from recorder.errors import ConfigError
from sim import kernel as K
from sim.ground import PathTable, bump_path
from sim.lqr import design_lqr
from sim.params import (
    PID_PUBLISHED,
    PID_TUNED,
    PUBLISHED_K,
    LqrWeights,
    PidGains,
    RobotParams,
)
from sim.scenarios import SEESAW_SLOPE_DEG, Scenario
from sim.scenarios import get as get_scenario

BLOCK_STEPS = 10  # kernel call = 10 ms; truth is sampled per block (100 Hz)
UART_BUFFER = 64  # bytes, the ATmega328P core's TX buffer


@dataclass(frozen=True)
class TrialSetup:
    """Everything that defines a simulated trial (and goes into `sim` metadata)."""

    scenario: str = "flat"
    controller: str = "lqr"
    payload_g: float = 0.0
    payload_side: str = "right"
    seed: int = 0
    baud: int = 9600
    telemetry_hz: float = 25.0
    t0_ms: int = 0
    clock_drift_ppm: float = 0.0
    script: bool = True
    vary: bool = True  # trial-to-trial variation drawn from the seed


@dataclass(frozen=True)
class Emitted:
    t_s: float  # sim time the last byte left the UART
    data: bytes


class SimRobot:
    def __init__(
        self, setup: TrialSetup, params: RobotParams | None = None, fine_log: bool = False
    ) -> None:
        self.setup = setup
        # fine_log: keep (t, true pitch, estimated pitch) at every 1 ms step (accuracy studies)
        self.fine: list[tuple[float, float, float]] | None = [] if fine_log else None
        self.scenario: Scenario = get_scenario(setup.scenario)
        rng = np.random.default_rng(setup.seed)
        self._rng = rng
        base = params or RobotParams()
        side = 1.0 if setup.payload_side == "right" else -1.0
        self.variation: dict[str, float] = {}
        v_drive = base.v_drive
        l_body = base.l
        x_offset = 0.0
        if setup.vary:
            v_drive *= 1.0 + 0.08 * float(rng.standard_normal())
            l_body += 0.0005 * float(rng.standard_normal())
            x_offset = 0.01 * float(rng.standard_normal())
        self.variation = {"v_drive": v_drive, "l": l_body, "start_offset_m": x_offset}
        self.params = base.with_(
            payload_g=setup.payload_g,
            payload_dy=side * abs(base.payload_dy),
            v_drive=v_drive,
            l=l_body,
        )
        self.gyro_bias_dps = float(rng.normal(0.0, self.params.gyro_bias_sigma_dps))
        self.variation["gyro_bias_dps"] = self.gyro_bias_dps
        self.path = self._path(x_offset)
        self.x = np.zeros(K.N_STATE)
        self.p = self._pack()
        self.x[K.GYRO_BIAS] = self.gyro_bias_dps
        self.x[K.TH] = math.radians(0.3 * float(rng.standard_normal()))
        self.x[K.P00] = self.x[K.P11] = 1.0
        for i in (K.EV_CONTACT, K.EV_TIP, K.EV_LIFTOFF, K.SEESAW_FLIP):
            self.x[i] = -1.0
        if self.scenario.payload_from_start:
            self.x[K.MP] = self.x[K.MP_TGT] = self.params.payload_kg
        self.gripped = self.scenario.payload_from_start
        self.arm_up = self.scenario.payload_from_start
        self._seq = 0
        self._uart_free_s = 0.0
        self._out: deque[Emitted] = deque()
        self.truth: deque[dict[str, float]] = deque()  # t_robot_ms is an int
        self._script = deque(self.scenario.script if setup.script else ())
        self._next_telemetry_s = 0.0
        self._period_s = 1.0 / setup.telemetry_hz
        self._full_telemetry = setup.baud >= 38400
        self._reported: set[str] = set()
        self.telemetry_sent = 0
        self.telemetry_skipped = 0
        self.tipped = False
        self.lift_time_s: float | None = None
        self._event("BOOT", f"twip-sim {setup.controller} {setup.scenario}")

    # ------------------------------------------------------------------ setup
    def _path(self, x_offset: float) -> PathTable:
        if self.scenario.bump_x is not None:
            return bump_path(self.scenario.bump_x + x_offset, self.params.r)
        return PathTable.flat()

    def _pack(self) -> np.ndarray:
        pr = self.params
        p = np.zeros(K.N_PARAMS)
        vals = {
            K.P_R: pr.r,
            K.P_MW: pr.m_w,
            K.P_MBODY: pr.m_body,
            K.P_L: pr.l,
            K.P_IBODY: pr.i_body,
            K.P_IYAW: pr.i_body_yaw,
            K.P_W: pr.track_w,
            K.P_HIMU: pr.h_imu,
            K.P_VMAX: pr.v_max,
            K.P_KE: pr.k_e,
            K.P_RA: pr.r_a,
            K.P_ETA: pr.eta,
            K.P_JR: pr.j_r,
            K.P_BV: pr.b_v,
            K.P_TAUC: pr.tau_c,
            K.P_WEPS: pr.omega_eps,
            K.P_CRR: pr.c_rr,
            K.P_VEPS: pr.v_eps,
            K.P_BYAW: pr.b_yaw,
            K.P_ACC_N: pr.acc_noise,
            K.P_ACC_VIB: pr.acc_vib,
            K.P_ACC_LP: pr.acc_lp_hz,
            K.P_GYRO_N: pr.gyro_noise_dps,
            K.P_CPR: pr.enc_cpr,
            K.P_QA: pr.kf_q_angle,
            K.P_QB: pr.kf_q_bias,
            K.P_KR: pr.kf_r,
            K.P_DT: pr.dt,
            K.P_TIP: pr.tip_deg,
            K.P_A_DRIVE: pr.a_drive,
            K.P_POS_MAX: pr.pos_err_max,
            K.P_KYAW: pr.k_yaw,
            K.P_KYAWR: pr.k_yaw_rate,
            K.P_PDX: pr.payload_dx,
            K.P_PDY: pr.payload_dy,
            K.P_PDZ: pr.payload_dz,
            K.P_RAMP: pr.lift_ramp_s,
            K.P_G_S0: self.path.s0,
            K.P_G_DS: self.path.ds,
            K.P_CONTACT_S: self.path.contact_s if math.isfinite(self.path.contact_s) else 1e9,
            K.P_MOTORS_ON: 1.0,
        }
        for i, v in vals.items():
            p[i] = v
        sc = self.scenario
        if sc.seesaw_x0 is not None:
            x0 = sc.seesaw_x0 + self.variation.get("start_offset_m", 0.0)
            p[K.P_SS_ON] = 1.0
            p[K.P_SS_X0] = x0
            p[K.P_SS_LEN] = sc.seesaw_len
            p[K.P_SS_SLOPE] = math.radians(SEESAW_SLOPE_DEG)
            p[K.P_SS_FLIP_S] = sc.seesaw_flip_s
            p[K.P_SS_EDGE] = 0.002
            # first contact: the wheel reaches the plank's near end
            p[K.P_CONTACT_S] = x0 - pr.r * math.sin(math.radians(SEESAW_SLOPE_DEG)) - 0.002
        self._configure_controller(p)
        return p

    def _configure_controller(self, p: np.ndarray) -> None:
        ctrl = self.setup.controller
        self.lqr_k: tuple[float, ...] | None = None
        self.pid: PidGains | None = None
        if ctrl in ("lqr", "lqr_published"):
            if ctrl == "lqr":
                # designed on the nominal model (the firmware does not know the payload)
                k = design_lqr(RobotParams(), LqrWeights()).k[0]
                self.lqr_k = tuple(float(v) for v in k)
            else:
                self.lqr_k = PUBLISHED_K
            p[K.P_MODE] = 0.0
            p[K.P_K0], p[K.P_K1], p[K.P_K2], p[K.P_K3] = self.lqr_k
        elif ctrl in ("pid", "pid_published"):
            g = PID_TUNED if ctrl == "pid" else PID_PUBLISHED
            self.pid = g
            p[K.P_MODE] = 1.0
            p[K.P_KP], p[K.P_KI], p[K.P_KD] = g.kp, g.ki, g.kd
            p[K.P_PID_DT] = 1.0 / g.rate_hz
            p[K.P_FUSED] = 1.0 if g.fused else 0.0
            p[K.P_GYRO_D] = 1.0 if g.gyro_d else 0.0
            p[K.P_KVP], p[K.P_KVI], p[K.P_LEAN_MAX] = g.kv_p, g.kv_i, g.lean_max_deg
        else:
            raise ConfigError(
                f"unknown controller {ctrl!r} (lqr, lqr_published, pid, pid_published)"
            )

    def metadata(self) -> dict[str, str]:
        import json

        model: dict[str, Any] = {
            "params": self.params.as_dict(),
            "setup": self.setup.__dict__,
            "variation": self.variation,
            "ground": self.path.description,
            "scenario": self.scenario.__dict__,
        }
        if self.lqr_k is not None:
            model["lqr_k"] = list(self.lqr_k)
        if self.pid is not None:
            model["pid"] = self.pid.__dict__
        return {"seed": str(self.setup.seed), "model": json.dumps(model, sort_keys=True)}

    # ------------------------------------------------------------------ time
    @property
    def t_s(self) -> float:
        return float(self.x[K.T])

    def millis(self, t_s: float | None = None) -> int:
        t = self.t_s if t_s is None else t_s
        ms = self.setup.t0_ms + math.floor(t * (1 + self.setup.clock_drift_ppm * 1e-6) * 1000)
        return ms % protocol.WRAP_MS

    # ------------------------------------------------------------------ output
    def _send(self, frame: bytes, t_s: float) -> None:
        start = max(t_s, self._uart_free_s)
        self._uart_free_s = start + len(frame) * 10 / self.setup.baud
        self._out.append(Emitted(self._uart_free_s, frame))
        self._seq = (self._seq + 1) % 256

    def _event(self, code: str, text: str = "", t_s: float | None = None) -> None:
        t = self.t_s if t_s is None else t_s
        self._send(protocol.encode_event(self.millis(t), self._seq, code, text), t)

    def _telemetry(self) -> None:
        t = self.t_s
        backlog_bytes = (self._uart_free_s - t) * self.setup.baud / 10
        if backlog_bytes > UART_BUFFER - 40:
            self.telemetry_skipped += 1
            return
        x = self.x
        if self._full_telemetry:
            frame = protocol.encode_telemetry(
                self.millis(t),
                self._seq,
                float(x[K.KF_ANG]),
                int(x[K.PWM_L]),
                int(x[K.PWM_R]),
                float(x[K.GYRO_MEAS] - x[K.KF_BIAS]),
                int(x[K.CNT_L]),
                int(x[K.CNT_R]),
            )
        else:
            frame = protocol.encode_telemetry(
                self.millis(t), self._seq, float(x[K.KF_ANG]), int(x[K.PWM_L]), int(x[K.PWM_R])
            )
        self._send(frame, t)
        self.telemetry_sent += 1

    def pop_output(self, until_s: float) -> list[Emitted]:
        """Frames whose last byte has left the UART by `until_s`."""
        out = []
        while self._out and self._out[0].t_s <= until_s:
            out.append(self._out.popleft())
        return out

    # ------------------------------------------------------------------ commands
    def command(self, c: str) -> None:
        """A command byte received from the link (or the operator's script)."""
        x = self.x
        pr = self.params
        if c not in contract.COMMANDS:
            return
        if c in "FBLRS":
            x[K.V_TGT] = {"F": pr.v_drive, "B": -pr.v_drive}.get(c, 0.0)
            turn = math.radians(pr.yaw_rate_turn_dps)
            x[K.PSI_RATE_TGT] = {"L": turn, "R": -turn}.get(c, 0.0)
            if c in "LR":
                x[K.V_TGT] = 0.0
        self._send(protocol.encode_ack(self.millis(), self._seq, c), self.t_s)
        if c == "G" and not self.gripped:
            self.gripped = True
            self._event("GRIP", "gripper closed")
        elif c == "O" and self.gripped:
            self.gripped = False
            x[K.MP_TGT] = 0.0
            self._event("RELEASE", "gripper opened")
        elif c == "U" and not self.arm_up:
            self.arm_up = True
            if self.gripped and pr.payload_g > 0:
                x[K.MP_TGT] = pr.payload_kg
                self.lift_time_s = self.t_s
                self._event("LIFT", f"payload {pr.payload_g:g} g raised")
        elif c == "D" and self.arm_up:
            self.arm_up = False
            x[K.MP_TGT] = 0.0

    # ------------------------------------------------------------------ stepping
    def advance_to(self, t_end_s: float) -> None:
        """Run the firmware and physics until sim time `t_end_s` (in 10 ms blocks)."""
        while self.t_s + 1e-9 < t_end_s:
            self._block()

    def _block(self) -> None:
        while self._script and self._script[0][0] <= self.t_s + 1e-9:
            self.command(self._script.popleft()[1])
        noise = self._rng.standard_normal((BLOCK_STEPS, K.NOISE_COLS))
        # telemetry falls on 1 ms ticks inside the block: split the block there
        done = 0
        while done < BLOCK_STEPS:
            n_to_tel = math.ceil((self._next_telemetry_s - self.t_s) * 1000 - 1e-6)
            n = max(0, min(BLOCK_STEPS - done, n_to_tel))
            if n > 0 and self.fine is not None:
                for k in range(n):
                    K.run(self.x, self.p, self.path.gamma, self.path.kappa, noise[done + k :], 1)
                    self.fine.append(
                        (float(self.x[K.T]), math.degrees(self.x[K.TH]), float(self.x[K.KF_ANG]))
                    )
                done += n
            elif n > 0:
                K.run(self.x, self.p, self.path.gamma, self.path.kappa, noise[done:], n)
                done += n
            if self.t_s + 1e-9 >= self._next_telemetry_s:
                self._telemetry()
                self._next_telemetry_s += self._period_s
        self._check_events()
        self._record_truth()

    def _check_events(self) -> None:
        x = self.x
        ev = (
            ("DISTURBANCE", K.EV_CONTACT, "first contact with the obstacle"),
            ("TIP", K.EV_TIP, "pitch past 45 deg, motors cut"),
        )
        for code, idx, text in ev:
            if x[idx] >= 0 and code not in self._reported:
                self._reported.add(code)
                if code == "TIP":
                    self.tipped = True
                    x[K.CUT] = 1.0
                self._event(code, text, float(x[idx]))
        if x[K.EV_LIFTOFF] >= 0 and "LIFTOFF" not in self._reported:
            self._reported.add("LIFTOFF")
            self._reported.add("TIP")
            self.tipped = True
            x[K.CUT] = 1.0
            x[K.EV_TIP] = x[K.EV_LIFTOFF]
            self._event("TIP", "far wheel lifted off: lateral tip-over", float(x[K.EV_LIFTOFF]))

    def _record_truth(self) -> None:
        x = self.x
        self.truth.append(
            {
                "t_s": round(float(x[K.T]), 6),
                "t_robot_ms": self.millis(),
                "x_m": float(x[K.X_M]),
                "y_m": float(x[K.Y_M]),
                "yaw_deg": math.degrees(float(x[K.PSI])),
                "pitch_deg": math.degrees(float(x[K.TH])),
                "pitch_rate_dps": math.degrees(float(x[K.THD])),
                "roll_deg": 0.0 if x[K.EV_LIFTOFF] < 0 else 90.0,
                "wheel_load_left_n": float(x[K.NL]),
                "wheel_load_right_n": float(x[K.NR]),
            }
        )

    def close(self) -> None:
        """Release what the robot holds (the firmware harness, for `sim.fil_robot`)."""

    def pop_truth(self) -> list[dict[str, float]]:
        out = list(self.truth)
        self.truth.clear()
        return out
