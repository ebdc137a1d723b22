"""One trial's metrics (docs/metrics.md): `analyse(trial) -> TrialResult`.

The per-condition statistics and the controller comparisons over many
trials are in `analysis.report`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np
import numpy.typing as npt

from analysis import metrics as M
from analysis.loader import Trial, clock_drift_ppm
from recorder import contract
from recorder.errors import TrialLoadError
from recorder.metadata import TrialMeta

# The disturbance response: left out of a condition's statistics for tipped or failed trials.
PITCH_FIELDS: tuple[str, ...] = ("onset_s", "peak_pitch_deg", "peak_pitch_signed_deg")
PITCH_FIELDS += ("peak_time_s", "recovery_s", "recovery_from_peak_s")
# The trial fields that carry a number and get statistics per condition.
METRIC_FIELDS = (
    *PITCH_FIELDS,
    "pwm_loaded_increase_pct",
    "pwm_asymmetry_pct",
    "path_error_mean_cm",
    "path_error_rms_cm",
    "path_error_max_cm",
    "waypoints_reached",
    "telemetry_rate_hz",
    "lost_frames",
)

# The trial fields before the metrics: outcome and why.
ROW_FLAGS = ("success", "tip_over", "recovered", "finished", "failure")
# The trial's identity beside the `trial` metadata keys (docs/file-format.md).
ID_KEYS = ("trial_id", "campaign")


@dataclass(frozen=True)
class TrialResult:
    """Every metric of one trial, and what its plots need. `None`: does not apply.

    Times are seconds of robot time from the trial's first telemetry sample.
    `as_dict()` is the trial's row of the JSON report (docs/report.md).
    """

    file: str
    meta: TrialMeta
    meta_fields: Mapping[str, Any]  # the report row's trial metadata, as recorded
    success: bool | None
    tip_over: bool | None
    recovered: bool | None
    finished: bool
    failure: str | None  # why the trial is not a success, short; None for a success
    onset_s: float | None
    peak_pitch_deg: float | None
    peak_pitch_signed_deg: float | None
    peak_time_s: float | None
    recovery_s: float | None
    recovery_from_peak_s: float | None
    pwm_loaded_increase_pct: float | None
    pwm_asymmetry_pct: float | None
    path_error_mean_cm: float | None
    path_error_rms_cm: float | None
    path_error_max_cm: float | None
    waypoints_reached: int | None
    telemetry_rate_hz: float | None
    lost_frames: int | None
    warnings: tuple[str, ...]
    onset: M.Onset | None = None
    peak: M.Peak | None = None
    recovery: M.Recovery | None = None
    pwm: M.PwmAsymmetry | None = None
    path_cm: npt.NDArray[np.float64] | None = None  # the robot's path, arena cm
    ideal_cm: npt.NDArray[np.float64] | None = None  # the plan's polyline, arena cm

    def as_dict(self) -> dict[str, Any]:
        """The trial's row of the JSON report, in the report's field order."""
        row: dict[str, Any] = {"file": self.file, **self.meta_fields}
        for k in ROW_FLAGS + METRIC_FIELDS:
            row[k] = getattr(self, k)
        row["warnings"] = list(self.warnings)
        return row


@dataclass
class _Work:
    """The result while it is being computed."""

    entry: dict[str, Any]
    onset: M.Onset | None = None
    peak: M.Peak | None = None
    recovery: M.Recovery | None = None
    pwm: M.PwmAsymmetry | None = None
    extras: dict[str, Any] = field(default_factory=dict)


def _times(trial: Trial, topic: str, col: str, value: str) -> list[float]:
    v = trial.column(topic, col)
    return [] if v is None else [float(x) for x in _need(trial, topic, "t_s")[v == value]]


def _need(trial: Trial, topic: str, col: str, dtype: Any = float) -> np.ndarray:
    """A column that must be there (a KeyError naming it, as the DataFrame would raise)."""
    if (v := trial.column(topic, col, dtype)) is None:
        raise KeyError(col)
    return v


def _events(trial: Trial, kind: str) -> list[float]:
    return _times(trial, contract.TRIAL_EVENT.name, "kind", kind)


def _robot_events(trial: Trial, code: str) -> list[float]:
    return _times(trial, contract.ROBOT_EVENT.name, "code", code)


def _end_status(trial: Trial) -> str | None:
    kind = trial.column(contract.TRIAL_EVENT.name, "kind")
    status = trial.column(contract.TRIAL_EVENT.name, "status")
    if kind is None or status is None:
        return None
    ends = np.flatnonzero(kind == "end")
    v = status[ends[-1]] if len(ends) else None
    return v if isinstance(v, str) else None


def analyse(trial: Trial, params: M.MetricParams | None = None) -> TrialResult:
    """Every metric of docs/metrics.md for one loaded trial.

    Raises `TrialLoadError` when the trial has no telemetry at all.
    """
    p = params or M.MetricParams()
    entry: dict[str, Any] = {k: None for k in ROW_FLAGS}
    entry.update({k: None for k in METRIC_FIELDS})
    entry["warnings"] = list(trial.warnings)
    entry["finished"] = bool(trial.finished)
    out = _Work(entry)
    _measure(out, trial, p)
    meta = trial.meta.trial
    fields = meta.report_fields(trial.trial_meta)
    for k in ID_KEYS:
        fields.setdefault(k, trial.trial_meta.get(k) or None)
    return TrialResult(
        file=str(trial.path),
        meta=meta,
        meta_fields=MappingProxyType(fields),
        warnings=tuple(entry.pop("warnings")),
        onset=out.onset,
        peak=out.peak,
        recovery=out.recovery,
        pwm=out.pwm,
        path_cm=out.extras.get("path_cm"),
        ideal_cm=out.extras.get("ideal_cm"),
        **entry,
    )


def _measure(out: _Work, trial: Trial, p: M.MetricParams) -> None:
    entry = out.entry
    warnings = entry["warnings"]
    tel = contract.TELEMETRY.name
    t = trial.column(tel, "t_s", float)
    if t is None or not len(t):
        raise TrialLoadError("no telemetry in the file", trial.path)
    th = _need(trial, tel, "pitch_deg")
    rate = M.telemetry_rate_hz(t)
    entry["telemetry_rate_hz"] = rate
    # lost frames: the recorder's own count (it saw every seq), else seq gaps here
    ls = trial.column(contract.LINK_STATS.name, "lost_frames")
    if ls is not None and len(ls):
        entry["lost_frames"] = int(ls[-1])
    else:
        seq = _need(trial, tel, "seq", np.int64)
        entry["lost_frames"] = int(((np.diff(seq) - 1) % 256).sum()) if len(seq) > 1 else 0
    if entry["lost_frames"]:
        warnings.append(f"{entry['lost_frames']} telemetry/robot frames lost on the link")
    if rate is not None and rate < p.low_rate_hz:
        warnings.append(
            f"telemetry rate {rate:.1f} Hz is below {p.low_rate_hz:g} Hz: sampling alone may "
            f"move the recovery time by more than 0.05 s (about ±{1 / rate:.2f} s here) and "
            "the peak pitch by more than 0.25° (docs/metrics.md)"
        )
    drift = clock_drift_ppm(trial)
    if drift is not None and abs(drift) > 1000:
        warnings.append(f"robot clock drifts {drift:+.0f} ppm against the host")
    _outcome(out, t, th, trial, p)
    # disturbance response: where the scenario's profile says there is one
    _disturbance(out, t, th, trial, p)
    _pwm(out, th, t, trial, p)
    _path(out, trial)


def _tip_time(t: np.ndarray, th: np.ndarray, trial: Trial, p: M.MetricParams) -> float | None:
    over = np.flatnonzero(np.abs(th) > p.tip_deg)
    times = [float(t[over[0]])] if len(over) else []
    times += _robot_events(trial, "TIP") + _events(trial, "tip_over")
    return min(times) if times else None


def _outcome(out: _Work, t: np.ndarray, th: np.ndarray, trial: Trial, p: M.MetricParams) -> None:
    """tip_over, success, waypoints_reached, and `failure`: why it is not a success."""
    entry, warnings = out.entry, out.entry["warnings"]
    t_tip = _tip_time(t, th, trial, p)
    entry["tip_over"] = t_tip is not None
    if t_tip is not None:
        warnings.append(f"tipped over at t = {t_tip:.2f} s")
    status = _end_status(trial)
    completed = status == "ok"
    plan = trial.meta.plan
    n_wp = len(plan.waypoints_cm) if plan is not None else 0
    reached = len(_events(trial, "waypoint_reached"))
    if plan is not None or trial.trial_meta.get("scenario") == "navigation":
        entry["waypoints_reached"] = reached
    failure = None
    if trial.trial_meta.get("scenario") == "navigation":
        completed = n_wp > 0 and reached >= n_wp
        failure = None if completed else f"reached {reached} of {n_wp} waypoints"
    if status is None:
        warnings.append("no end event: the trial did not finish normally")
        failure = failure or ("unfinished file" if not trial.finished else "no end event")
    elif not completed and failure is None:
        failure = f"ended with status {status}"
    if t_tip is not None:
        failure = f"tipped over at {t_tip:.2f} s"
    entry["success"] = t_tip is None and completed
    entry["failure"] = None if entry["success"] else failure


def _onset(
    out: _Work, t: np.ndarray, th: np.ndarray, trial: Trial, p: M.MetricParams
) -> tuple[M.Onset, M.MetricParams] | None:
    """The profile's reference time for peak and recovery, and the parameters to use."""
    warnings = out.entry["warnings"]
    scenario = trial.trial_meta.get("scenario")
    prof = M.profile(scenario)
    ev = _events(trial, "disturbance") or _robot_events(trial, "DISTURBANCE")
    if ev:
        return M.Onset(ev[0], "event"), p
    if prof.disturbance == "event":
        warnings.append(
            f"no disturbance in a {scenario} trial and none recorded: peak and recovery do "
            "not apply"
        )
        return None
    if prof.disturbance == "lift":
        lifts = _events(trial, "payload_lift") or _robot_events(trial, "LIFT")
        if not lifts:
            warnings.append("no payload lift recorded: peak and recovery not computed")
            return None
        t_l = lifts[0]
        drives = [d0 - t_l for d0, _ in _drives(trial, float(t[-1])) if d0 > t_l]
        if drives and drives[0] < p.window_s:
            w = drives[0]
            if w < p.steady_s + p.hold_s:
                warnings.append(f"driving starts {w:.2f} s after the lift: no peak, no recovery")
                return None
            warnings.append(f"peak and recovery window cut to {w:.2f} s: driving starts then")
            p = dataclasses.replace(p, window_s=w)
        return M.Onset(t_l, "lift"), p
    d = M.detect_onset(t, th, p)
    if d is None:
        warnings.append("no disturbance event and none detected: peak and recovery not computed")
        return None
    if not prof.known:
        warnings.append(
            f"scenario {scenario!r} has no metric profile: disturbance onset detected from pitch"
        )
    warnings.append(f"disturbance onset detected from pitch at t = {d:.2f} s (no event)")
    return M.Onset(d, "detected"), p


def _drives(trial: Trial, t_end: float) -> list[tuple[float, float]]:
    """The drives (drive command to the next other command) of /ccu/command and /robot/ack."""
    cmds: list[tuple[float, str]] = []
    for topic in (contract.COMMAND.name, contract.COMMAND_ACK.name):
        c, t = trial.column(topic, "command"), trial.column(topic, "t_s", float)
        if c is not None and t is not None:
            cmds += [(float(a), str(b)) for a, b in zip(t, c, strict=True)]
    return M.drive_intervals(cmds, t_end)


def _disturbance(
    out: _Work, t: np.ndarray, th: np.ndarray, trial: Trial, p: M.MetricParams
) -> None:
    entry, warnings = out.entry, out.entry["warnings"]
    found = _onset(out, t, th, trial, p)
    if found is None:
        return
    onset, p = found
    out.onset = onset
    entry["onset_s"] = onset.t_s
    ref = M.baseline(t, th, onset.t_s, p)
    if ref is None:
        warnings.append("no telemetry in the baseline window before the onset: peak not computed")
        return
    pk = M.peak_deviation(t, th, onset.t_s, ref, p)
    if pk is None:
        warnings.append("no telemetry after the onset: peak not computed")
        return
    out.peak = pk
    entry["peak_pitch_deg"] = pk.magnitude_deg
    entry["peak_pitch_signed_deg"] = pk.signed_deg
    entry["peak_time_s"] = pk.t_s
    rec = M.recovery(t, th, onset.t_s, pk, p)
    out.recovery = rec
    entry["recovered"] = rec.recovered
    entry["recovery_s"] = rec.recovery_s
    entry["recovery_from_peak_s"] = rec.from_peak_s
    if not rec.recovered:
        warnings.append(f"recovery censored: {rec.reason}")


def _pwm(out: _Work, th: np.ndarray, t: np.ndarray, trial: Trial, p: M.MetricParams) -> None:
    lifts = _events(trial, "payload_lift") or _robot_events(trial, "LIFT")
    if not lifts:
        return
    side = trial.trial_meta.get("payload_side") or "right"
    releases = [x for x in _robot_events(trial, "RELEASE") if x > lifts[0]]
    rel = releases[0] if releases else None
    problems = M.rest_problems(t, th, lifts[0], _drives(trial, float(t[-1])), rel, p)
    if problems:
        out.entry["warnings"].append(
            "PWM increase and asymmetry not computed (robot not at rest with the load on): "
            + "; ".join(problems)
        )
        return
    left, right = (_need(trial, contract.TELEMETRY.name, c) for c in ("pwm_left", "pwm_right"))
    res = M.pwm_asymmetry(t, left, right, lifts[0], side, p)
    out.pwm = res
    out.entry["pwm_loaded_increase_pct"] = res.loaded_increase_pct
    out.entry["pwm_asymmetry_pct"] = res.asymmetry_pct
    out.entry["warnings"].extend(res.reasons)


def _arena_to_cm(trial: Trial, pose: str) -> npt.NDArray[np.float64] | None:
    x_cm, y_cm = trial.column(pose, "x_cm", float), trial.column(pose, "y_cm", float)
    if x_cm is not None and y_cm is not None and not np.isnan(x_cm).any():
        return np.stack([x_cm, y_cm], axis=1)
    arena = trial.meta.arena
    if arena is None:
        return None
    xs, ys = _need(trial, pose, "x_px"), _need(trial, pose, "y_px")
    if arena.homography is not None:
        return M.px_to_cm(xs, ys, homography=np.array(arena.homography))
    if arena.px_per_cm:
        return M.px_to_cm(xs, ys, px_per_cm=float(arena.px_per_cm))
    if contract.MARKERS.name not in trial.topics or not arena.marker_size_cm:
        return None
    sides = []
    for ms in _need(trial, contract.MARKERS.name, "markers", None):
        for m in ms:
            if m.get("id") == arena.robot_marker_id:
                c = np.asarray(m["corners_px"], dtype=float)
                sides.append(np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1).mean())
    if not sides:
        return None
    return M.px_to_cm(xs, ys, px_per_cm=float(np.median(sides)) / float(arena.marker_size_cm))


def _path(out: _Work, trial: Trial) -> None:
    plan, pose = trial.meta.plan, contract.POSE.name
    if plan is None or pose not in trial.topics:
        return
    warnings = out.entry["warnings"]
    if plan.problems:
        warnings.append(f"plan metadata: {'; '.join(plan.problems)}: path error not computed")
        return
    poly = np.array(plan.polyline_cm, dtype=float)
    if len(poly) == 0:
        return
    pts = _arena_to_cm(trial, pose)
    if pts is None:
        warnings.append("no arena calibration for the pose: path error not computed")
        return
    t = _need(trial, pose, "t_s")
    reached = _events(trial, "waypoint_reached")
    t_end = reached[-1] if reached else math.inf
    start_t = (_events(trial, "start") or [-math.inf])[0]
    m = (t >= start_t) & (t <= t_end)
    pe = M.path_error(pts[m], poly)
    if pe is None:
        return
    out.entry["path_error_mean_cm"] = pe.mean_cm
    out.entry["path_error_rms_cm"] = pe.rms_cm
    out.entry["path_error_max_cm"] = pe.max_cm
    out.extras["path_cm"] = pts
    out.extras["ideal_cm"] = poly
