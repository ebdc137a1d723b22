"""Linear model and LQR design for the simulated robot.

The linearisation is of the same equations `sim.kernel` integrates (flat
ground, upright, no payload, Coulomb friction and rolling resistance left out),
with the input u = PWM duty (-1..1) on both wheels. The gain is the discrete
LQR at the control period, as the firmware runs it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are
from scipy.signal import cont2discrete

from sim.params import G, LqrWeights, RobotParams


@dataclass(frozen=True)
class LinearModel:
    a: np.ndarray  # 4x4 over [x, x_dot, theta, theta_dot]
    b: np.ndarray  # 4x1, per unit duty

    def open_loop_poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.a)


def linear_model(p: RobotParams) -> LinearModel:
    r = p.r
    m_b = p.m_body
    iw = 0.5 * p.m_w * r * r
    m11 = p.m_total + 2 * (iw + p.j_r) / r**2
    m12 = m_b * p.l - 2 * p.j_r / r
    m22 = m_b * p.l**2 + p.i_body + 2 * p.j_r
    c = p.eta * p.k_e / p.r_a
    b_emf = 2 * (c * p.k_e + p.b_v)  # total torque per rad/s of wheel-vs-body rate
    k_u = 2 * c * p.v_max  # total torque per unit duty
    minv = np.linalg.inv(np.array([[m11, m12], [m12, m22]]))
    # generalised forces as linear maps of [x, xd, th, thd] and u:
    # tau = k_u u - b_emf (xd/r - thd); Q_s = tau/r; Q_th = -tau + m_b g l th
    tau_x = np.array([0.0, -b_emf / r, 0.0, b_emf])
    q = np.vstack([tau_x / r, -tau_x + np.array([0.0, 0.0, m_b * G * p.l, 0.0])])
    qu = np.array([k_u / r, -k_u])
    acc = minv @ q
    accu = minv @ qu
    a = np.zeros((4, 4))
    a[0, 1] = 1.0
    a[2, 3] = 1.0
    a[1] = acc[0]
    a[3] = acc[1]
    b = np.array([[0.0], [accu[0]], [0.0], [accu[1]]])
    return LinearModel(a, b)


@dataclass(frozen=True)
class LqrDesign:
    k: np.ndarray  # 1x4, u = -k x (duty per SI unit)
    closed_loop_poles: np.ndarray  # continuous-equivalent, rad/s
    model: LinearModel


def design_lqr(p: RobotParams, w: LqrWeights | None = None, dt: float | None = None) -> LqrDesign:
    w = w or LqrWeights()
    dt = dt or p.dt
    m = linear_model(p)
    ad, bd, *_ = cont2discrete((m.a, m.b, np.eye(4), np.zeros((4, 1))), dt, method="zoh")
    q = np.diag(w.q)
    r = np.array([[w.r]])
    sol = solve_discrete_are(ad, bd, q, r)
    k = np.linalg.solve(r + bd.T @ sol @ bd, bd.T @ sol @ ad)
    z = np.linalg.eigvals(ad - bd @ k)
    return LqrDesign(k, np.log(z.astype(complex)) / dt, m)


def closed_loop_poles(p: RobotParams, k: np.ndarray | tuple[float, ...]) -> np.ndarray:
    """Continuous closed-loop poles of u = -k x on the linear model."""
    m = linear_model(p)
    return np.linalg.eigvals(m.a - m.b @ np.atleast_2d(np.asarray(k, dtype=float)))
