"""The metrics of docs/metrics.md as pure functions over arrays (seconds, degrees, PWM counts).

Usable from a notebook: no files, no pandas required by the caller. `None`
means "does not apply"; where a metric cannot be computed the function says
why in a `reason`. Choices the contract leaves open are documented in
docs/metrics.md and marked "choice" below.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class MetricParams:
    onset_window_s: float = 1.0  # median window for detected onset
    onset_threshold_deg: float = 3.0
    baseline_from_s: float = 1.0  # baseline = mean over [t0 - from, t0 - to]
    baseline_to_s: float = 0.1
    window_s: float = 5.0  # peak / recovery window after t0
    steady_s: float = 1.0  # steady level = mean over the last steady_s of the window
    band_deg: float = 2.0  # recovery band: max(band_deg, band_frac * peak)
    band_frac: float = 0.02
    hold_s: float = 0.5
    pwm_before_from_s: float = 2.0  # before = [tL - from, tL - to]
    pwm_before_to_s: float = 0.2
    pwm_after_from_s: float = 1.0  # after = [tL + from, tL + to]
    pwm_after_to_s: float = 3.0
    pwm_min_counts: float = 5.0
    tip_deg: float = 45.0
    low_rate_hz: float = 20.0  # warn below this telemetry rate

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


@dataclass(frozen=True)
class Onset:
    t_s: float
    source: str  # "event" or "detected"


@dataclass(frozen=True)
class Peak:
    magnitude_deg: float
    signed_deg: float
    t_s: float
    baseline_deg: float


@dataclass(frozen=True)
class Recovery:
    recovered: bool
    recovery_s: float | None  # from onset
    from_peak_s: float | None
    steady_deg: float | None
    band_deg: float
    t_recovered_s: float | None
    reason: str | None = None


@dataclass(frozen=True)
class PwmAsymmetry:
    t_lift_s: float
    loaded_before: float | None
    loaded_after: float | None
    unloaded_after: float | None
    loaded_increase_pct: float | None
    asymmetry_pct: float | None
    reasons: tuple[str, ...] = ()


@dataclass(frozen=True)
class PathError:
    mean_cm: float
    rms_cm: float
    max_cm: float
    n: int


def _window(t: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Boolean mask of samples with lo <= t <= hi."""
    return (t >= lo - 1e-9) & (t <= hi + 1e-9)


def detect_onset(t: np.ndarray, theta: np.ndarray, p: MetricParams) -> float | None:
    """First sample where |theta - median(theta over the preceding window)| >= threshold.

    Choice: only samples with a full preceding window (t - t[0] >= window) are
    candidates, and the median is over samples in [t - window, t).
    """
    if len(t) < 3:
        return None
    import pandas as pd  # only here: the report path never imports pandas otherwise

    idx = pd.to_timedelta(t - t[0], unit="s")
    med = (
        pd.Series(theta, index=idx)
        .rolling(pd.Timedelta(seconds=p.onset_window_s), closed="left")
        .median()
        .to_numpy()
    )
    ok = (t - t[0] >= p.onset_window_s - 1e-9) & np.isfinite(med)
    hit = ok & (np.abs(theta - med) >= p.onset_threshold_deg)
    i = np.flatnonzero(hit)
    return float(t[i[0]]) if len(i) else None


def baseline(t: np.ndarray, theta: np.ndarray, t0: float, p: MetricParams) -> float | None:
    m = _window(t, t0 - p.baseline_from_s, t0 - p.baseline_to_s)
    return float(theta[m].mean()) if m.any() else None


def peak_deviation(
    t: np.ndarray, theta: np.ndarray, t0: float, theta_ref: float, p: MetricParams
) -> Peak | None:
    m = _window(t, t0, t0 + p.window_s)
    if not m.any():
        return None
    dev = theta[m] - theta_ref
    i = int(np.argmax(np.abs(dev)))
    return Peak(float(abs(dev[i])), float(dev[i]), float(t[m][i]), theta_ref)


def recovery(t: np.ndarray, theta: np.ndarray, t0: float, peak: Peak, p: MetricParams) -> Recovery:
    """Recovery time per docs/metrics.md, censored when the band is never held inside the window.

    Choice: T is a sample time in [t_pk, t0 + window - hold] and the data must
    reach T + hold (within half a sample period) for the hold to count.
    """
    t_end = t0 + p.window_s
    band = max(p.band_deg, p.band_frac * peak.magnitude_deg)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    if len(t) == 0 or t[-1] < t_end - dt:
        reason = "telemetry ends before the recovery window does"
        return Recovery(False, None, None, None, band, None, reason)
    ms = _window(t, t_end - p.steady_s, t_end)
    if not ms.any():
        return Recovery(False, None, None, None, band, None, "no samples in the steady window")
    ss = float(theta[ms].mean())
    ok = np.abs(theta - ss) <= band
    n = len(t)
    # index of the next out-of-band sample at or after i (n if none)
    bad_idx = np.where(~ok, np.arange(n), n)
    next_bad = np.minimum.accumulate(bad_idx[::-1])[::-1]
    cand = np.flatnonzero((t >= peak.t_s - 1e-9) & (t <= t_end - p.hold_s + 1e-9) & ok)
    for i in cand:
        j = next_bad[i]
        held_to = t[j] if j < n else math.inf
        if held_to > t[i] + p.hold_s + 1e-9 and t[-1] >= t[i] + p.hold_s - dt / 2:
            tr = float(t[i])
            return Recovery(True, tr - t0, tr - peak.t_s, ss, band, tr)
    return Recovery(False, None, None, ss, band, None, "never held the band within the window")


def pwm_asymmetry(
    t: np.ndarray,
    pwm_left: np.ndarray,
    pwm_right: np.ndarray,
    t_lift: float,
    loaded_side: str,
    p: MetricParams,
) -> PwmAsymmetry:
    loaded, unloaded = (pwm_right, pwm_left) if loaded_side == "right" else (pwm_left, pwm_right)
    mb = _window(t, t_lift - p.pwm_before_from_s, t_lift - p.pwm_before_to_s)
    ma = _window(t, t_lift + p.pwm_after_from_s, t_lift + p.pwm_after_to_s)
    reasons = []

    def effort(x: np.ndarray, m: np.ndarray) -> float | None:
        return float(np.abs(x[m]).mean()) if m.any() else None

    lb, la, ua = effort(loaded, mb), effort(loaded, ma), effort(unloaded, ma)
    inc = asym = None
    if lb is None or la is None:
        reasons.append("no telemetry in the before or after window of the lift")
    elif lb < p.pwm_min_counts:
        reasons.append(
            f"loaded-wheel effort before the lift is {lb:.1f} PWM counts "
            f"(< {p.pwm_min_counts:g}): increase undefined"
        )
    else:
        inc = 100.0 * (la / lb - 1.0)
    if ua is None or la is None:
        if not reasons:
            reasons.append("no telemetry in the after window of the lift")
    elif ua < p.pwm_min_counts:
        reasons.append(
            f"unloaded-wheel effort after the lift is {ua:.1f} PWM counts "
            f"(< {p.pwm_min_counts:g}): asymmetry undefined"
        )
    else:
        asym = 100.0 * (la / ua - 1.0)
    return PwmAsymmetry(t_lift, lb, la, ua, inc, asym, tuple(reasons))


def polyline_distance(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Distance from each point (N x 2) to a polyline (M x 2), same units."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    poly = np.asarray(polyline, dtype=float).reshape(-1, 2)
    if len(poly) == 1:
        return np.asarray(np.linalg.norm(pts - poly[0], axis=1), dtype=float)
    a = poly[:-1][None, :, :]
    b = poly[1:][None, :, :]
    ab = b - a
    ap = pts[:, None, :] - a
    denom = np.maximum((ab * ab).sum(-1), 1e-12)
    u = np.clip((ap * ab).sum(-1) / denom, 0.0, 1.0)
    proj = a + u[..., None] * ab
    d = np.linalg.norm(pts[:, None, :] - proj, axis=-1)
    return np.asarray(d.min(axis=1), dtype=float)


def path_error(points_cm: np.ndarray, polyline_cm: np.ndarray) -> PathError | None:
    if len(points_cm) == 0:
        return None
    d = polyline_distance(points_cm, polyline_cm)
    return PathError(float(d.mean()), float(np.sqrt((d * d).mean())), float(d.max()), len(d))


def px_to_cm(
    x_px: np.ndarray,
    y_px: np.ndarray,
    homography: np.ndarray | None = None,
    px_per_cm: float | None = None,
) -> np.ndarray:
    """Image px to arena cm: the homography, else a scale (docs/metrics.md, "Path error")."""
    if homography is not None:
        h = np.asarray(homography, dtype=float).reshape(3, 3)
        pts = np.stack([x_px, y_px, np.ones_like(x_px)], axis=1) @ h.T
        return np.asarray(pts[:, :2] / pts[:, 2:3], dtype=float)
    if px_per_cm is None or px_per_cm <= 0:
        raise ValueError("no homography and no px_per_cm")
    return np.stack([x_px, y_px], axis=1) / px_per_cm


def telemetry_rate_hz(t: np.ndarray) -> float | None:
    if len(t) < 2 or t[-1] <= t[0]:
        return None
    return float((len(t) - 1) / (t[-1] - t[0]))


def tipped(theta: np.ndarray, p: MetricParams) -> bool:
    return bool(len(theta) and np.nanmax(np.abs(theta)) > p.tip_deg)


# ----------------------------------------------------------------------------- scenario profiles


@dataclass(frozen=True)
class Profile:
    """Which metrics fit a scenario (docs/metrics.md, "Metric profiles").

    `disturbance`: where the peak and recovery are measured from:
    "obstacle" (a disturbance event, else an onset detected from the pitch),
    "event" (only a recorded disturbance event), "lift" (the payload lift, or
    a recorded disturbance event), "detected" (free-text scenarios: as
    "obstacle", and a warning says so).
    """

    disturbance: str
    known: bool = True


PROFILES: dict[str, Profile] = {
    "speed_bump": Profile("obstacle"),
    "seesaw": Profile("obstacle"),
    "payload_pickup": Profile("lift"),
    "navigation": Profile("event"),
    "flat": Profile("event"),
}

DRIVE_COMMANDS = frozenset("FBLR")


def profile(scenario: str | None) -> Profile:
    """The scenario's metric profile; unknown (free-text) scenarios detect their onset."""
    return PROFILES.get(scenario or "", Profile("detected", known=False))


def drive_intervals(cmds: list[tuple[float, str]], t_end: float) -> list[tuple[float, float]]:
    """[start, stop] of each drive: from a drive command (F/B/L/R) to the next other command."""
    out: list[tuple[float, float]] = []
    start: float | None = None
    for t, c in sorted(cmds):
        if c in DRIVE_COMMANDS:
            start = t if start is None else start
        elif start is not None:
            out.append((start, t))
            start = None
    if start is not None:
        out.append((start, t_end))
    return out


def settle_time(
    t: np.ndarray, theta: np.ndarray, t_stop: float, t_until: float, rest_deg: float, band: float
) -> float | None:
    """The end of a stop transient: the first sample at or after `t_stop` from which the
    pitch stays within `band` of its rest level `rest_deg` up to `t_until`; None if never."""
    m = (t >= t_stop - 1e-9) & (t <= t_until + 1e-9)
    idx = np.flatnonzero(m)
    if not len(idx):
        return None
    bad = np.flatnonzero(np.abs(theta[idx] - rest_deg) > band)
    if not len(bad):
        return float(t[idx[0]])
    if bad[-1] + 1 >= len(idx):
        return None
    return float(t[idx[bad[-1] + 1]])


def rest_problems(
    t: np.ndarray,
    theta: np.ndarray,
    t_lift: float,
    drives: list[tuple[float, float]],
    t_release: float | None,
    p: MetricParams,
) -> list[str]:
    """Why the PWM windows around a lift are not "at rest with the load on"; [] when they are.

    A window overlapping a drive (drive command to stop), a stop transient (from
    the stop until the pitch holds within `band_deg` of its median in the
    window) or, for the after window, a release of the load.
    """
    wins = {
        "before": (t_lift - p.pwm_before_from_s, t_lift - p.pwm_before_to_s),
        "after": (t_lift + p.pwm_after_from_s, t_lift + p.pwm_after_to_s),
    }
    out: list[str] = []
    for name, (lo, hi) in wins.items():
        over = [(d0, d1) for d0, d1 in drives if d0 <= hi and d1 >= lo]
        before = [d1 for _, d1 in drives if d1 < lo]
        m = _window(t, lo, hi)
        if over:
            d0, d1 = over[0]
            out.append(
                f"PWM {name} window {lo:.2f}-{hi:.2f} s overlaps driving ({d0:.2f}-{d1:.2f} s)"
            )
        elif before and m.any():
            stop = max(before)
            ts = settle_time(t, theta, stop, hi, float(np.median(theta[m])), p.band_deg)
            if ts is None or ts > lo + 1e-9:
                end = "never settles" if ts is None else f"settles at {ts:.2f} s"
                out.append(
                    f"PWM {name} window {lo:.2f}-{hi:.2f} s overlaps the stop transient "
                    f"(stop at {stop:.2f} s, pitch {end})"
                )
        if name == "after" and t_release is not None and t_lift < t_release <= hi:
            out.append(f"PWM after window {lo:.2f}-{hi:.2f} s: load released at {t_release:.2f} s")
    return out
