"""The 1 kHz inner loop of the simulated robot: firmware step + physics, JIT-compiled.

State and parameters are flat float64 arrays indexed by the constants below,
so the loop compiles with numba (`nopython`) and runs ~10^3x real time; the
same code runs as plain Python when numba is absent (slowly). Everything with
I/O, scheduling and text lives in `sim.robot`; this module is pure arithmetic.

Model (derived in docs/simulator.md):
pitch plane in generalised coordinates (s, theta): s is the arc length of the
wheel-centre path over the ground profile (rolling without slip: s = r * wheel
angle), theta the body pitch from true vertical (+ forward). With gamma the
path slope and kappa = d gamma / d s,

    m11 s'' + m12 th'' = Q_s + mB L sin(phi) th'^2 - M g sin(gamma)
    m12 s'' + m22 th'' = Q_th + mB L sin(phi) kappa s'^2 + mB g L sin(th + beta)

with phi = th + beta + gamma, m11 = M + 2 (I_w + J_r)/r^2, m12 = mB L cos(phi)
- 2 J_r / r, m22 = mB L^2 + I_B + 2 J_r; (L, beta) locate the CoM of body +
payload in the body frame. Q_s = tau/r - rolling resistance, Q_th = -tau.
Yaw is a separate rigid-body equation driven by the wheel-torque difference,
per-wheel rolling resistance under per-wheel normal load, and the payload's
inertial moment.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

try:  # pragma: no cover - exercised by which environment runs the tests
    from numba import njit
except ImportError:  # pragma: no cover

    def njit(*_a: Any, **_k: Any) -> Any:  # type: ignore[no-redef]
        def wrap(f: Any) -> Any:
            return f

        return wrap


# ----------------------------------------------------------------------------- state
S, SD, TH, THD, PSI, PSID, XG, T = 0, 1, 2, 3, 4, 5, 6, 7
ACCX, ACCZ = 8, 9
KF_ANG, KF_BIAS, P00, P01, P10, P11 = 10, 11, 12, 13, 14, 15
PHI_L, PHI_R = 16, 17  # wheel angle relative to the body, rad
V_EST, X_REF, V_REF, V_TGT, PSI_REF, PSI_RATE_TGT = 18, 19, 20, 21, 22, 23
PWM_L, PWM_R = 24, 25
PID_I, PID_PREV, PID_T, PID_VI, PID_U = 26, 27, 28, 29, 30
MP, MP_TGT, CUT = 31, 32, 33
EV_CONTACT, EV_TIP, EV_LIFTOFF, SEESAW_FLIP = 34, 35, 36, 37
NL, NR, CNT_PREV, GYRO_BIAS, ACC_PITCH, GYRO_MEAS = 38, 39, 40, 41, 42, 43
X_M, Y_M, SDD, THDD, YAW_RATE_EST, PSI_CNT_PREV = 44, 45, 46, 47, 48, 49
CNT_L, CNT_R, POS_EST = 50, 51, 52
N_STATE = 56

# ----------------------------------------------------------------------------- params
(
    P_R,
    P_MW,
    P_MBODY,
    P_L,
    P_IBODY,
    P_IYAW,
    P_W,
    P_HIMU,
    P_VMAX,
    P_KE,
    P_RA,
    P_ETA,
    P_JR,
    P_BV,
    P_TAUC,
    P_WEPS,
    P_CRR,
    P_VEPS,
    P_BYAW,
    P_ACC_N,
    P_ACC_VIB,
    P_ACC_LP,
    P_GYRO_N,
    P_CPR,
    P_QA,
    P_QB,
    P_KR,
    P_DT,
    P_TIP,
    P_A_DRIVE,
    P_POS_MAX,
    P_KYAW,
    P_KYAWR,
    P_PDX,
    P_PDY,
    P_PDZ,
    P_RAMP,
    P_MODE,  # 0 = state feedback (LQR), 1 = PID
    P_K0,
    P_K1,
    P_K2,
    P_K3,
    P_KP,
    P_KI,
    P_KD,
    P_PID_DT,
    P_FUSED,
    P_GYRO_D,
    P_KVP,
    P_KVI,
    P_LEAN_MAX,
    P_G_S0,
    P_G_DS,
    P_CONTACT_S,
    P_SS_ON,
    P_SS_X0,
    P_SS_LEN,
    P_SS_SLOPE,
    P_SS_FLIP_S,
    P_SS_EDGE,
    P_MOTORS_ON,
) = range(61)
N_PARAMS = 64

G = 9.81
NOISE_COLS = 4


@njit(cache=True)
def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else (hi if v > hi else v)


@njit(cache=True)
def ground(x: np.ndarray, p: np.ndarray, gam: np.ndarray, kap: np.ndarray) -> tuple[float, float]:
    """Slope gamma and curvature kappa of the wheel-centre path under the robot."""
    g = 0.0
    k = 0.0
    n = gam.shape[0]
    if n > 1:
        u = (x[S] - p[P_G_S0]) / p[P_G_DS]
        if 0.0 <= u < n - 1:
            i = int(u)
            f = u - i
            g = gam[i] * (1 - f) + gam[i + 1] * f
            k = kap[i] * (1 - f) + kap[i + 1] * f
    if p[P_SS_ON] > 0.5:
        e = p[P_SS_EDGE]
        x0 = p[P_SS_X0]
        x1 = x0 + p[P_SS_LEN]
        xg = x[XG]
        if x0 - e < xg < x1 + e:
            a0 = p[P_SS_SLOPE]
            a = a0
            if x[SEESAW_FLIP] >= 0.0:
                a = a0 - 2.0 * a0 * _clip((x[T] - x[SEESAW_FLIP]) / p[P_SS_FLIP_S], 0.0, 1.0)
            up = _clip((xg - x0 + e) / (2 * e), 0.0, 1.0)
            down = _clip((x1 + e - xg) / (2 * e), 0.0, 1.0)
            g += a * up * down
            dup = 1.0 / (2 * e) if 0.0 < up < 1.0 else 0.0
            ddown = -1.0 / (2 * e) if 0.0 < down < 1.0 else 0.0
            k += a * (dup * down + up * ddown)
    return g, k


@njit(cache=True)
def _motor(p: np.ndarray, pwm: float, w_rel: float) -> float:
    v = p[P_VMAX] * pwm / 255.0
    tau = p[P_ETA] * p[P_KE] * (v - p[P_KE] * w_rel) / p[P_RA]
    return tau - p[P_BV] * w_rel - p[P_TAUC] * math.tanh(w_rel / p[P_WEPS])


@njit(cache=True)
def physics(x: np.ndarray, p: np.ndarray, gam: np.ndarray, kap: np.ndarray, h: float) -> None:
    r = p[P_R]
    w = p[P_W]
    mb0 = p[P_MBODY]
    # payload mass ramps toward its target (lift / release)
    rate = max(x[MP_TGT], x[MP]) / p[P_RAMP] if p[P_RAMP] > 0 else 1e9
    if x[MP] < x[MP_TGT]:
        x[MP] = min(x[MP_TGT], x[MP] + rate * h)
    elif x[MP] > x[MP_TGT]:
        x[MP] = max(x[MP_TGT], x[MP] - rate * h)
    mp = x[MP]
    dx, dy, dz = p[P_PDX], p[P_PDY], p[P_PDZ]
    mB = mb0 + mp
    lx = mp * dx / mB
    lz = (mb0 * p[P_L] + mp * dz) / mB
    L = math.sqrt(lx * lx + lz * lz)
    beta = math.atan2(lx, lz)
    ib = p[P_IBODY] + mb0 * (lx * lx + (p[P_L] - lz) ** 2) + mp * ((dx - lx) ** 2 + (dz - lz) ** 2)
    m_tot = 2 * p[P_MW] + mB
    iw = 0.5 * p[P_MW] * r * r
    jr = p[P_JR]
    gamma, kappa = ground(x, p, gam, kap)
    th, thd, sd, psid = x[TH], x[THD], x[SD], x[PSID]
    phi = th + beta + gamma
    m11 = m_tot + 2 * (iw + jr) / (r * r)
    m12 = mB * L * math.cos(phi) - 2 * jr / r
    m22 = mB * L * L + ib + 2 * jr
    v_l = sd - psid * w / 2
    v_r = sd + psid * w / 2
    wr_l = v_l / r - thd
    wr_r = v_r / r - thd
    on = p[P_MOTORS_ON] > 0.5 and x[CUT] < 0.5
    tau_l = _motor(p, x[PWM_L] if on else 0.0, wr_l)
    tau_r = _motor(p, x[PWM_R] if on else 0.0, wr_r)
    # normal loads: payload moment (right side for dy > 0) and turning load transfer
    n_tot = max(0.0, m_tot * (G * math.cos(gamma) + kappa * sd * sd))
    h_cm = lz * math.cos(th) + r
    d_n = (mp * G * dy + m_tot * sd * psid * h_cm) / w
    n_r = n_tot / 2 + d_n
    n_l = n_tot / 2 - d_n
    x[NL] = n_l
    x[NR] = n_r
    f_l = p[P_CRR] * max(n_l, 0.0) * math.tanh(v_l / p[P_VEPS])
    f_r = p[P_CRR] * max(n_r, 0.0) * math.tanh(v_r / p[P_VEPS])
    q_s = (tau_l + tau_r) / r - f_l - f_r
    q_th = -(tau_l + tau_r)
    sphi = math.sin(phi)
    rhs1 = q_s + mB * L * sphi * thd * thd - m_tot * G * math.sin(gamma)
    rhs2 = q_th + mB * L * sphi * kappa * sd * sd + mB * G * L * math.sin(th + beta)
    det = m11 * m22 - m12 * m12
    sdd = (m22 * rhs1 - m12 * rhs2) / det
    thdd = (m11 * rhs2 - m12 * rhs1) / det
    # yaw (psi > 0 = turning left, seen from above)
    i_psi = (
        p[P_IYAW]
        + mp * (dx * dx + dy * dy)
        + 2 * p[P_MW] * (w / 2) ** 2
        + 2 * (iw + jr) * (w / (2 * r)) ** 2
    )
    m_psi = (w / (2 * r)) * (tau_r - tau_l) + (w / 2) * (f_l - f_r) - mp * dy * sdd
    psidd = (m_psi - p[P_BYAW] * psid) / i_psi
    # body lying on the ground: no more pitch motion
    if abs(th) > 1.4 and th * thd > 0:
        thd = 0.0
        thdd = 0.0
        sd *= 0.9
    x[SDD] = sdd
    x[THDD] = thdd
    sd += sdd * h
    thd += thdd * h
    psid += psidd * h
    x[SD], x[THD], x[PSID] = sd, thd, psid
    x[S] += sd * h
    x[TH] += thd * h
    x[PSI] += psid * h
    cg = math.cos(gamma)
    x[XG] += sd * cg * h
    x[X_M] += sd * cg * math.cos(x[PSI]) * h
    x[Y_M] += sd * cg * math.sin(x[PSI]) * h
    x[PHI_L] += (v_l / r - thd) * h
    x[PHI_R] += (v_r / r - thd) * h


@njit(cache=True)
def _imu(x: np.ndarray, p: np.ndarray, gam: np.ndarray, kap: np.ndarray, nz: np.ndarray) -> None:
    """Accelerometer (rigid-body kinematics at the IMU point) and gyro, with noise."""
    gamma, kappa = ground(x, p, gam, kap)
    th, thd, sd = x[TH], x[THD], x[SD]
    h = p[P_HIMU]
    ax = x[SDD] * math.cos(gamma) - kappa * sd * sd * math.sin(gamma)
    az = x[SDD] * math.sin(gamma) + kappa * sd * sd * math.cos(gamma)
    ax += h * (x[THDD] * math.cos(th) - thd * thd * math.sin(th))
    az += h * (-x[THDD] * math.sin(th) - thd * thd * math.cos(th))
    az += G  # specific force = a - g, g pointing down
    fx = ax * math.cos(th) - az * math.sin(th)
    fz = ax * math.sin(th) + az * math.cos(th)
    duty = 0.5 * (abs(x[PWM_L]) + abs(x[PWM_R])) / 255.0
    sig = p[P_ACC_N] + p[P_ACC_VIB] * duty
    fx += sig * nz[0]
    fz += sig * nz[1]
    a = p[P_DT] / (p[P_DT] + 1.0 / (2 * math.pi * p[P_ACC_LP]))
    x[ACCX] += a * (fx - x[ACCX])
    x[ACCZ] += a * (fz - x[ACCZ])
    x[ACC_PITCH] = math.degrees(math.atan2(-x[ACCX], x[ACCZ]))
    x[GYRO_MEAS] = math.degrees(thd) + x[GYRO_BIAS] + p[P_GYRO_N] * (1 + 4 * duty) * nz[2]


@njit(cache=True)
def _kalman(x: np.ndarray, p: np.ndarray) -> None:
    """2-state (angle, gyro bias) Kalman filter in degrees, as in the common Arduino code."""
    dt = p[P_DT]
    rate = x[GYRO_MEAS] - x[KF_BIAS]
    x[KF_ANG] += dt * rate
    x[P00] += dt * (dt * x[P11] - x[P01] - x[P10] + p[P_QA])
    x[P01] -= dt * x[P11]
    x[P10] -= dt * x[P11]
    x[P11] += p[P_QB] * dt
    s = x[P00] + p[P_KR]
    k0 = x[P00] / s
    k1 = x[P10] / s
    y = x[ACC_PITCH] - x[KF_ANG]
    x[KF_ANG] += k0 * y
    x[KF_BIAS] += k1 * y
    p00, p01 = x[P00], x[P01]
    x[P00] -= k0 * p00
    x[P01] -= k0 * p01
    x[P10] -= k1 * p00
    x[P11] -= k1 * p01


@njit(cache=True)
def firmware(x: np.ndarray, p: np.ndarray) -> None:
    """One 1 kHz firmware cycle: encoders, references, controller, heading loop, cut-off."""
    dt = p[P_DT]
    r = p[P_R]
    _kalman(x, p)
    k_cnt = p[P_CPR] / (2 * math.pi)
    c_l = math.floor(x[PHI_L] * k_cnt)
    c_r = math.floor(x[PHI_R] * k_cnt)
    x[CNT_L] = c_l
    x[CNT_R] = c_r
    th_deg = x[KF_ANG]
    th = math.radians(th_deg)
    rate = math.radians(x[GYRO_MEAS] - x[KF_BIAS])
    avg = 0.5 * (c_l + c_r)
    d_avg = avg - x[CNT_PREV]
    x[CNT_PREV] = avg
    pos = r * (avg / k_cnt + th)
    x[POS_EST] = pos
    v_raw = r * (d_avg / k_cnt / dt + rate)
    x[V_EST] += (dt / 0.02) * (v_raw - x[V_EST])
    psi_cnt = r * (c_r - c_l) / k_cnt / p[P_W]
    x[YAW_RATE_EST] += (dt / 0.02) * ((psi_cnt - x[PSI_CNT_PREV]) / dt - x[YAW_RATE_EST])
    x[PSI_CNT_PREV] = psi_cnt
    # references
    dv = _clip(x[V_TGT] - x[V_REF], -p[P_A_DRIVE] * dt, p[P_A_DRIVE] * dt)
    x[V_REF] += dv
    x[X_REF] += x[V_REF] * dt
    x[PSI_REF] += x[PSI_RATE_TGT] * dt
    if abs(th_deg) > p[P_TIP]:
        x[CUT] = 1.0
    if x[CUT] > 0.5:
        x[PWM_L] = 0.0
        x[PWM_R] = 0.0
        return
    if p[P_MODE] < 0.5:
        e_x = _clip(pos - x[X_REF], -p[P_POS_MAX], p[P_POS_MAX])
        if abs(pos - x[X_REF]) > p[P_POS_MAX]:  # anti-windup: drag the reference along
            x[X_REF] = pos - e_x
        u = -(p[P_K0] * e_x + p[P_K1] * (x[V_EST] - x[V_REF]) + p[P_K2] * th + p[P_K3] * rate)
    else:
        x[PID_T] += dt
        if x[PID_T] >= p[P_PID_DT] - 1e-9:
            pdt = x[PID_T]
            x[PID_T] = 0.0
            meas = th_deg if p[P_FUSED] > 0.5 else x[ACC_PITCH]
            e_v = x[V_EST] - x[V_REF]
            x[PID_VI] = _clip(x[PID_VI] + e_v * pdt, -0.3, 0.3)
            sp = -_clip(p[P_KVP] * e_v + p[P_KVI] * x[PID_VI], -p[P_LEAN_MAX], p[P_LEAN_MAX])
            e = meas - sp
            x[PID_I] = _clip(x[PID_I] + e * pdt, -500.0, 500.0)
            if p[P_GYRO_D] > 0.5:
                d = x[GYRO_MEAS] - x[KF_BIAS]
            else:
                d = (e - x[PID_PREV]) / pdt
            x[PID_PREV] = e
            x[PID_U] = (p[P_KP] * e + p[P_KI] * x[PID_I] + p[P_KD] * d) / 255.0
        u = x[PID_U]
    yaw = p[P_KYAW] * (x[PSI_REF] - psi_cnt) - p[P_KYAWR] * x[YAW_RATE_EST]
    x[PWM_L] = float(round(_clip(255.0 * (u - yaw), -255.0, 255.0)))
    x[PWM_R] = float(round(_clip(255.0 * (u + yaw), -255.0, 255.0)))


@njit(cache=True)
def run(
    x: np.ndarray, p: np.ndarray, gam: np.ndarray, kap: np.ndarray, noise: np.ndarray, n: int
) -> None:
    """Advance `n` control periods: sense, filter, control, then two physics substeps."""
    dt = p[P_DT]
    tip = math.radians(p[P_TIP])
    for i in range(n):
        _imu(x, p, gam, kap, noise[i])
        firmware(x, p)
        physics(x, p, gam, kap, dt / 2)
        physics(x, p, gam, kap, dt / 2)
        x[T] += dt
        if x[EV_CONTACT] < 0 and x[S] >= p[P_CONTACT_S]:
            x[EV_CONTACT] = x[T]
        if x[EV_TIP] < 0 and (abs(x[TH]) > tip or x[CUT] > 0.5):
            x[EV_TIP] = x[T]
        if x[EV_LIFTOFF] < 0 and min(x[NL], x[NR]) < 0.0:
            x[EV_LIFTOFF] = x[T]
        # the plank flips when the CoM passes the pivot
        pivot = p[P_SS_X0] + 0.5 * p[P_SS_LEN]
        if p[P_SS_ON] > 0.5 and x[SEESAW_FLIP] < 0 and x[XG] + p[P_L] * math.sin(x[TH]) >= pivot:
            x[SEESAW_FLIP] = x[T]
