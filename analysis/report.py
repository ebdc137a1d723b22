"""Per-trial analysis, per-condition statistics, controller comparisons (docs/metrics.md)."""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import stats

from analysis import metrics as M
from analysis.loader import Trial, TrialLoadError, clock_drift_ppm
from recorder import contract

# The trial fields that carry a number and get statistics per condition.
METRIC_FIELDS = (
    "onset_s",
    "peak_pitch_deg",
    "peak_pitch_signed_deg",
    "peak_time_s",
    "recovery_s",
    "recovery_from_peak_s",
    "pwm_loaded_increase_pct",
    "pwm_asymmetry_pct",
    "path_error_mean_cm",
    "path_error_rms_cm",
    "path_error_max_cm",
    "telemetry_rate_hz",
    "lost_frames",
)
TRIAL_META_FIELDS = contract.TRIAL_KEYS


@dataclass
class TrialAnalysis:
    """A trial's report entry plus what the plots need."""

    entry: dict[str, Any]
    onset: M.Onset | None = None
    peak: M.Peak | None = None
    recovery: M.Recovery | None = None
    pwm: M.PwmAsymmetry | None = None
    extras: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """The trial's row of the JSON report."""
        return self.entry


def _num(v: str | None) -> float | int | None:
    if v is None or v == "":
        return None
    try:
        f = float(v)
    except ValueError:
        return None
    return int(f) if f.is_integer() else f


def _events(trial: Trial, kind: str) -> list[float]:
    df = trial.df(contract.TRIAL_EVENT.name)
    if df.empty or "kind" not in df.columns:
        return []
    return [float(t) for t in df.loc[df["kind"] == kind, "t_s"]]


def _robot_events(trial: Trial, code: str) -> list[float]:
    df = trial.df(contract.ROBOT_EVENT.name)
    if df.empty or "code" not in df.columns:
        return []
    return [float(t) for t in df.loc[df["code"] == code, "t_s"]]


def _end_status(trial: Trial) -> str | None:
    df = trial.df(contract.TRIAL_EVENT.name)
    if df.empty or "kind" not in df.columns:
        return None
    end = df.loc[df["kind"] == "end"]
    if end.empty or "status" not in end.columns:
        return None
    v = end["status"].iloc[-1]
    return str(v) if isinstance(v, str) else None


def analyse(trial: Trial, p: M.MetricParams) -> TrialAnalysis:
    """Every metric of docs/metrics.md for one loaded trial."""
    meta = trial.trial_meta
    entry: dict[str, Any] = {"file": str(trial.path)}
    for k in TRIAL_META_FIELDS:
        entry[k] = meta.get(k)
    entry["payload_g"] = _num(meta.get("payload_g"))
    entry["trial_index"] = _num(meta.get("trial_index"))
    for k in ("success", "tip_over", "recovered"):
        entry[k] = None
    for k in METRIC_FIELDS:
        entry[k] = None
    warnings = list(trial.warnings)
    entry["warnings"] = warnings
    out = TrialAnalysis(entry)
    tel = trial.telemetry
    if tel.empty:
        raise TrialLoadError("no telemetry in the file", trial.path)
    t = tel["t_s"].to_numpy(dtype=float)
    th = tel["pitch_deg"].to_numpy(dtype=float)
    rate = M.telemetry_rate_hz(t)
    entry["telemetry_rate_hz"] = rate
    # lost frames: the recorder's own count (it saw every seq), else seq gaps here
    ls = trial.df(contract.LINK_STATS.name)
    if not ls.empty and "lost_frames" in ls.columns:
        entry["lost_frames"] = int(ls["lost_frames"].iloc[-1])
    else:
        seq = tel["seq"].to_numpy(dtype=np.int64)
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
    # tip-over and success
    tip = M.tipped(th, p) or bool(_robot_events(trial, "TIP")) or bool(_events(trial, "tip_over"))
    entry["tip_over"] = tip
    status = _end_status(trial)
    completed = status == "ok"
    if meta.get("scenario") == "navigation":
        plan = trial.metadata.get(contract.META_PLAN, {})
        try:
            n_wp = len(json.loads(plan.get("waypoints_cm", "[]")))
        except ValueError:
            n_wp = 0
        completed = n_wp > 0 and len(_events(trial, "waypoint_reached")) >= n_wp
    if status is None:
        warnings.append("no end event: the trial did not finish normally")
    entry["success"] = (not tip) and completed
    # disturbance response
    _disturbance(out, t, th, trial, p)
    _pwm(out, tel, t, trial, p)
    _path(out, trial)
    return out


def _disturbance(
    out: TrialAnalysis, t: np.ndarray, th: np.ndarray, trial: Trial, p: M.MetricParams
) -> None:
    entry, warnings = out.entry, out.entry["warnings"]
    ev = _events(trial, "disturbance")
    if ev:
        onset = M.Onset(ev[0], "event")
    else:
        d = M.detect_onset(t, th, p)
        if d is None:
            warnings.append(
                "no disturbance event and none detected: peak and recovery not computed"
            )
            return
        onset = M.Onset(d, "detected")
        warnings.append(f"disturbance onset detected from pitch at t = {d:.2f} s (no event)")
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


def _pwm(out: TrialAnalysis, tel: Any, t: np.ndarray, trial: Trial, p: M.MetricParams) -> None:
    lifts = _events(trial, "payload_lift") or _robot_events(trial, "LIFT")
    if not lifts:
        return
    side = trial.trial_meta.get("payload_side") or "right"
    res = M.pwm_asymmetry(
        t,
        tel["pwm_left"].to_numpy(dtype=float),
        tel["pwm_right"].to_numpy(dtype=float),
        lifts[0],
        side,
        p,
    )
    out.pwm = res
    out.entry["pwm_loaded_increase_pct"] = res.loaded_increase_pct
    out.entry["pwm_asymmetry_pct"] = res.asymmetry_pct
    out.entry["warnings"].extend(res.reasons)


def _arena_to_cm(trial: Trial, pose: Any) -> np.ndarray | None:
    if {"x_cm", "y_cm"} <= set(pose.columns) and pose["x_cm"].notna().all():
        return pose[["x_cm", "y_cm"]].to_numpy(dtype=float)
    arena = trial.metadata.get(contract.META_ARENA, {})
    xs = pose["x_px"].to_numpy(dtype=float)
    ys = pose["y_px"].to_numpy(dtype=float)
    if arena.get("homography"):
        return M.px_to_cm(xs, ys, homography=np.array(json.loads(arena["homography"])))
    if arena.get("px_per_cm"):
        return M.px_to_cm(xs, ys, px_per_cm=float(arena["px_per_cm"]))
    mk = trial.df(contract.MARKERS.name)
    size = _num(arena.get("marker_size_cm"))
    if mk.empty or not size:
        return None
    rid = int(_num(arena.get("robot_marker_id")) or 0)
    sides = []
    for ms in mk["markers"]:
        for m in ms:
            if m.get("id") == rid:
                c = np.asarray(m["corners_px"], dtype=float)
                sides.append(np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1).mean())
    if not sides:
        return None
    return M.px_to_cm(xs, ys, px_per_cm=float(np.median(sides)) / float(size))


def _path(out: TrialAnalysis, trial: Trial) -> None:
    plan = trial.metadata.get(contract.META_PLAN)
    pose = trial.df(contract.POSE.name)
    if not plan or pose.empty:
        return
    warnings = out.entry["warnings"]
    try:
        wps = json.loads(plan.get("waypoints_cm", "[]"))
        start = json.loads(plan.get("start_cm", "null"))
    except ValueError:
        warnings.append("plan metadata is not valid JSON: path error not computed")
        return
    poly = np.array(([start] if start else []) + list(wps), dtype=float)
    if len(poly) == 0:
        return
    pts = _arena_to_cm(trial, pose)
    if pts is None:
        warnings.append("no arena calibration for the pose: path error not computed")
        return
    t = pose["t_s"].to_numpy(dtype=float)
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


# ----------------------------------------------------------------------------- statistics


def summary_stats(values: Iterable[Any]) -> dict[str, float | int | None]:
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    n = len(v)
    out: dict[str, float | int | None] = {
        "n": n,
        "mean": None,
        "std": None,
        "ci95_low": None,
        "ci95_high": None,
        "min": None,
        "max": None,
    }
    if n == 0:
        return out
    mean = float(v.mean())
    out.update(mean=mean, min=float(v.min()), max=float(v.max()))
    if n >= 2:
        sd = float(v.std(ddof=1))
        half = float(stats.t.ppf(0.975, n - 1)) * sd / math.sqrt(n)
        out.update(std=sd, ci95_low=mean - half, ci95_high=mean + half)
    return out


def _key(e: dict[str, Any]) -> tuple[str, float, str]:
    return (str(e.get("scenario")), float(e.get("payload_g") or 0.0), str(e.get("controller")))


def conditions(entries: list[dict[str, Any]]) -> list[dict[str, Any]]:
    groups: dict[tuple[str, float, str], list[dict[str, Any]]] = {}
    for e in entries:
        groups.setdefault(_key(e), []).append(e)
    out = []
    for (sc, pg, ctrl), es in sorted(groups.items()):
        out.append(
            {
                "scenario": sc,
                "payload_g": _num(f"{pg:g}"),
                "controller": ctrl,
                "n": len(es),
                "successes": sum(bool(e.get("success")) for e in es),
                "metrics": {m: summary_stats(e.get(m) for e in es) for m in METRIC_FIELDS},
            }
        )
    return out


def welch_p(a: list[float], b: list[float]) -> float | None:
    if len(a) < 2 or len(b) < 2:
        return None
    if np.var(a, ddof=1) == 0 and np.var(b, ddof=1) == 0:
        return None
    with warnings.catch_warnings():
        # nearly identical samples: scipy warns about precision, the p-value stands
        warnings.simplefilter("ignore", RuntimeWarning)
        r = stats.ttest_ind(a, b, equal_var=False)
    p = float(r.pvalue)
    return p if math.isfinite(p) else None


def comparisons(entries: list[dict[str, Any]], metric: str = "recovery_s") -> list[dict[str, Any]]:
    by: dict[tuple[str, float], dict[str, list[dict[str, Any]]]] = {}
    for e in entries:
        sc, pg, ctrl = _key(e)
        by.setdefault((sc, pg), {}).setdefault(ctrl, []).append(e)
    out = []
    for (sc, pg), ctrls in sorted(by.items()):
        if "lqr" not in ctrls or "pid" not in ctrls:
            continue
        lq = [e[metric] for e in ctrls["lqr"] if e.get(metric) is not None]
        pd_ = [e[metric] for e in ctrls["pid"] if e.get(metric) is not None]
        lm = float(np.mean(lq)) if lq else None
        pm = float(np.mean(pd_)) if pd_ else None
        out.append(
            {
                "scenario": sc,
                "payload_g": _num(f"{pg:g}"),
                "metric": metric,
                "lqr_mean": lm,
                "pid_mean": pm,
                "ratio_pid_over_lqr": (pm / lm) if (lm and pm is not None) else None,
                "welch_p": welch_p(lq, pd_),
                "lqr_n": len(lq),
                "pid_n": len(pd_),
                "lqr_successes": sum(bool(e.get("success")) for e in ctrls["lqr"]),
                "pid_successes": sum(bool(e.get("success")) for e in ctrls["pid"]),
            }
        )
    return out


def build_report(
    entries: list[dict[str, Any]], errors: list[dict[str, str]], p: M.MetricParams
) -> dict[str, Any]:
    return {
        "parameters": p.as_dict(),
        "trials": entries,
        "conditions": conditions(entries),
        "comparisons": comparisons(entries),
        "errors": errors,
    }
