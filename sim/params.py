"""Parameters of the simulated robot (values from docs/simulator.md, "Model facts", SI units).

Everything the model uses is here, so a trial file's `sim` metadata can carry
all of it (`as_dict`), and a researcher can change one value and re-run.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

G = 9.81


@dataclass(frozen=True)
class RobotParams:
    # geometry and mass
    r: float = 0.021  # wheel radius, m
    m_w: float = 0.019  # mass of one wheel, kg
    m_body: float = 0.372  # body (pendulum) mass, kg
    l: float = 0.035  # axle to body CoM, m
    i_body: float = 3e-4  # body pitch inertia about its CoM, kg m^2
    i_body_yaw: float = 8e-4  # body yaw inertia about the vertical axis, kg m^2
    track_w: float = 0.130  # wheelbase (track width) W, m
    h_imu: float = 0.05  # IMU height above the axle, m
    h_marker: float = 0.25  # top-plate marker height above the ground, m
    # motor (N20, 300 rpm at 6 V, 100:1), at the output shaft
    v_max: float = 6.0
    k_e: float = 0.19  # V s/rad (= N m/A)
    r_a: float = 10.0  # ohm
    eta: float = 0.6
    j_r: float = 1e-4  # rotor inertia through the gearbox, kg m^2
    b_v: float = 2e-4  # viscous friction, N m s/rad
    tau_c: float = 4e-3  # Coulomb friction, N m
    omega_eps: float = 0.05  # rad/s, tanh smoothing of Coulomb friction
    c_rr: float = 0.02  # rolling resistance coefficient
    v_eps: float = 0.005  # m/s, smoothing of rolling resistance
    b_yaw: float = 2e-3  # yaw damping, N m s/rad
    # sensors
    acc_noise: float = 0.03  # m/s^2 rms per axis at rest
    acc_vib: float = 0.6  # extra m/s^2 rms per unit motor duty (vibration)
    acc_lp_hz: float = 44.0  # MPU6050 DLPF
    gyro_noise_dps: float = 0.05  # deg/s rms per sample
    gyro_bias_sigma_dps: float = 0.3  # per-trial gyro bias (after calibration)
    enc_cpr: float = 1400.0  # counts per wheel revolution
    # Kalman (TKJ-style, degrees)
    kf_q_angle: float = 1e-4
    kf_q_bias: float = 1e-5
    kf_r: float = 0.03
    # firmware
    dt: float = 0.001  # control period, s (1 kHz)
    tip_deg: float = 45.0
    v_drive: float = 0.10  # F/B speed reference, m/s
    a_drive: float = 0.4  # reference acceleration limit, m/s^2
    pos_err_max: float = 0.30  # clamp on |x - x_ref| in the LQR, m
    yaw_rate_turn_dps: float = 60.0
    k_yaw: float = 2.0  # duty per rad of heading error
    k_yaw_rate: float = 0.15  # duty per rad/s
    # payload (mass ramps in over lift_ramp_s when lifted); d_y > 0 = right side
    payload_g: float = 0.0
    payload_dx: float = 0.02
    payload_dy: float = 0.182
    payload_dz: float = 0.03
    lift_ramp_s: float = 0.1

    @property
    def payload_kg(self) -> float:
        return self.payload_g / 1000.0

    @property
    def m_total(self) -> float:
        return 2 * self.m_w + self.m_body

    def with_(self, **kw: Any) -> RobotParams:
        return replace(self, **kw)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def static_payload_limit_g(self) -> float:
        """Moment balance about the loaded wheel's contact line."""
        half = self.track_w / 2
        return 1000 * half * self.m_total / (self.payload_dy - half)

    def far_wheel_load_n(self, payload_g: float) -> float:
        m = payload_g / 1000
        return ((self.m_total + m) * G) / 2 - m * G * self.payload_dy / self.track_w


@dataclass(frozen=True)
class LqrWeights:
    """Q over [x, x_dot, theta, theta_dot] and R on duty (docs/simulator.md)."""

    q: tuple[float, float, float, float] = (1000.0, 300.0, 300.0, 3.0)
    r: float = 1.0


# The paper's gains, applied as u = -K x on duty (sign as published).
PUBLISHED_K = (11.4, 45.0, 100.0, 2.5)


@dataclass(frozen=True)
class PidGains:
    kp: float
    ki: float
    kd: float
    rate_hz: float
    fused: bool  # Kalman pitch (True) or raw accelerometer pitch (False)
    gyro_d: bool  # D term from the gyro (True) or from differencing the pitch
    kv_p: float = 0.0  # outer velocity loop: deg of lean per m/s of speed error
    kv_i: float = 0.0  # deg per m
    lean_max_deg: float = 10.0


# As published: PWM counts per degree, 100 Hz, raw accelerometer pitch.
PID_PUBLISHED = PidGains(15.0, 0.1, 10.0, 100.0, fused=False, gyro_d=False)
# A working baseline: fused pitch, gyro D term, outer velocity loop, 100 Hz.
PID_TUNED = PidGains(
    22.0, 1.0, 0.9, 100.0, fused=True, gyro_d=True, kv_p=45.0, kv_i=25.0, lean_max_deg=12.0
)

CONTROLLERS = ("lqr", "lqr_published", "pid", "pid_published")
