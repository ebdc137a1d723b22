"""Ground profiles as wheel-centre paths.

A rigid wheel of radius r rolling over a ground g(X) keeps its centre on the
offset curve Zc(X) = max_u [g(u) + sqrt(r^2 - (X-u)^2)] - r (a morphological
dilation). It is smoothed over ~1 mm (tyre compliance) and tabulated against
arc length s, with slope gamma(s) and curvature kappa(s) = d gamma / d s,
which is all the dynamics need. Rolling without slip makes the wheel angle
times r equal to the arc length of the centre path, on any profile.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d


@dataclass(frozen=True)
class PathTable:
    s0: float
    ds: float
    gamma: np.ndarray
    kappa: np.ndarray
    contact_s: float  # arc length at first contact (inf if none)
    description: str

    @staticmethod
    def flat() -> PathTable:
        return PathTable(0.0, 1.0, np.zeros(1), np.zeros(1), math.inf, "flat floor")


def circular_segment_bump(
    x_start: float, height: float = 0.005, width: float = 0.035
) -> tuple[float, float, float]:
    """Centre x, radius and centre height of a circular-segment bump (chord `width`)."""
    radius = (width**2 / 4 + height**2) / (2 * height)
    return x_start + width / 2, radius, height - radius


def bump_path(
    x_bump: float,
    wheel_r: float,
    height: float = 0.005,
    width: float = 0.035,
    smooth: float = 0.001,
    dx: float = 5e-5,
) -> PathTable:
    """Wheel-centre path over a circular-segment bump starting at `x_bump` (its near edge)."""
    xc, radius, zc = circular_segment_bump(x_bump, height, width)
    lo = x_bump - 2 * wheel_r - 0.01
    hi = x_bump + width + 2 * wheel_r + 0.01
    xs = np.arange(lo, hi, dx)
    # ground under the bump
    u = xs
    gnd = np.where(
        np.abs(u - xc) <= width / 2,
        zc + np.sqrt(np.maximum(radius**2 - (u - xc) ** 2, 0.0)),
        0.0,
    )
    gnd = np.maximum(gnd, 0.0)
    k = round(wheel_r / dx)
    offs = np.arange(-k, k + 1) * dx
    lift = np.sqrt(np.maximum(wheel_r**2 - offs**2, 0.0)) - wheel_r
    zc_path = np.full_like(xs, -np.inf)
    for j in range(len(offs)):
        shifted = np.roll(gnd, -(j - k))  # g(X + offs[j])
        zc_path = np.maximum(zc_path, shifted + lift[j])
    zc_path = np.maximum(zc_path, 0.0)
    zc_path = gaussian_filter1d(zc_path, smooth / dx)
    dz = np.gradient(zc_path, dx)
    ds_dx = np.sqrt(1 + dz**2)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (ds_dx[1:] + ds_dx[:-1]) * dx)]) + lo
    gam_x = np.arctan(dz)
    s_grid = np.arange(s[0], s[-1], dx)
    gam = np.interp(s_grid, s, gam_x)
    kap = np.gradient(gam, dx)
    first = xs[np.argmax(zc_path > 1e-6)]
    contact_s = float(np.interp(first, xs, s))
    return PathTable(
        float(s_grid[0]),
        dx,
        gam,
        kap,
        contact_s,
        f"circular-segment bump {height * 1000:g} mm x {width * 1000:g} mm at x = {x_bump:.3f} m"
        f" (radius {radius * 1000:.1f} mm)",
    )


def first_contact_slope_deg(wheel_r: float, height: float = 0.005, width: float = 0.035) -> float:
    """Slope of the bump surface where a wheel of radius `wheel_r` first touches it.

    The wheel touches the bump's arc (not its edge) when the two circles are
    tangent: 24.8 deg for the paper's 5 mm x 35 mm bump and a 21 mm wheel.
    """
    _, radius, zc = circular_segment_bump(0.0, height, width)
    horiz = math.sqrt((radius + wheel_r) ** 2 - (wheel_r - zc) ** 2)
    return math.degrees(math.asin(horiz / (radius + wheel_r)))
