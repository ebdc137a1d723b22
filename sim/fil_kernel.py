"""The physics step of firmware-in-the-loop: the kernel's physics and sensors, no firmware model.

`sim.kernel.run` interleaves the Python firmware model with the physics; with
the real firmware in the loop the duty comes from the harness instead, so one
step here is: integrate 1 ms with the duty already in the state, mark the
world's events, then compute the sensor values the harness's MPU6050 will
hold during the next step.
"""

from __future__ import annotations

import math

import numpy as np

from sim.kernel import (
    EV_CONTACT,
    EV_LIFTOFF,
    EV_TIP,
    NL,
    NR,
    P_CONTACT_S,
    P_DT,
    P_L,
    P_SS_LEN,
    P_SS_ON,
    P_SS_X0,
    P_TIP,
    SEESAW_FLIP,
    TH,
    XG,
    S,
    T,
    _imu,
    njit,
    physics,
)


@njit(cache=True)
def imu(x: np.ndarray, p: np.ndarray, gam: np.ndarray, kap: np.ndarray, nz: np.ndarray) -> None:
    _imu(x, p, gam, kap, nz)


@njit(cache=True)
def step(x: np.ndarray, p: np.ndarray, gam: np.ndarray, kap: np.ndarray, nz: np.ndarray) -> None:
    dt = p[P_DT]
    physics(x, p, gam, kap, dt / 2)
    physics(x, p, gam, kap, dt / 2)
    x[T] += dt
    if x[EV_CONTACT] < 0 and x[S] >= p[P_CONTACT_S]:
        x[EV_CONTACT] = x[T]
    if x[EV_TIP] < 0 and abs(x[TH]) > math.radians(p[P_TIP]):
        x[EV_TIP] = x[T]
    if x[EV_LIFTOFF] < 0 and min(x[NL], x[NR]) < 0.0:
        x[EV_LIFTOFF] = x[T]
    pivot = p[P_SS_X0] + 0.5 * p[P_SS_LEN]
    if p[P_SS_ON] > 0.5 and x[SEESAW_FLIP] < 0 and x[XG] + p[P_L] * math.sin(x[TH]) >= pivot:
        x[SEESAW_FLIP] = x[T]
    _imu(x, p, gam, kap, nz)


def warm_up() -> None:
    """Compile (or load from numba's cache) before the first step."""
    from sim import kernel as K

    x = np.zeros(K.N_STATE)
    p = np.zeros(K.N_PARAMS)
    p[K.P_DT] = 0.001
    p[K.P_RA] = p[K.P_KE] = p[K.P_WEPS] = p[K.P_VEPS] = p[K.P_RAMP] = 1.0
    p[K.P_IBODY] = p[K.P_IYAW] = p[K.P_MBODY] = p[K.P_R] = p[K.P_W] = p[K.P_ACC_LP] = 1.0
    z = np.zeros(1)
    nz = np.zeros(K.NOISE_COLS)
    imu(x, p, z, z.copy(), nz)
    step(x, p, z, z.copy(), nz)
