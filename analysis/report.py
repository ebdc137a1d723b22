"""Statistics over many trials (docs/metrics.md): per condition, and LQR against PID.

`build_report` assembles the JSON report of docs/report.md from the trials'
rows (`TrialResult.as_dict()`).
"""

from __future__ import annotations

import csv
import math
import warnings
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from analysis import metrics as M
from analysis.trial_metrics import METRIC_FIELDS, PITCH_FIELDS, TrialResult, analyse
from recorder.metadata import number

__all__ = [
    "METRIC_FIELDS",
    "TrialResult",
    "analyse",
    "build_report",
    "comparisons",
    "conditions",
    "summary_stats",
    "welch_p",
]


# ----------------------------------------------------------------------------- statistics


def summary_stats(values: Iterable[Any]) -> dict[str, float | int | None]:
    v = np.array(
        [x for x in values if isinstance(x, int | float) and math.isfinite(x)], dtype=float
    )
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
        half = _t_ppf(0.975, n - 1) * sd / math.sqrt(n)
        out.update(std=sd, ci95_low=mean - half, ci95_high=mean + half)
    return out


def _key(e: dict[str, Any]) -> tuple[str, float, str]:
    pg = e.get("payload_g")
    pg = float(pg) if isinstance(pg, int | float) and math.isfinite(pg) else 0.0
    return (str(e.get("scenario")), pg, str(e.get("controller")))


def excluded_reason(e: dict[str, Any]) -> str | None:
    """Why a trial is left out of its condition's pitch and recovery statistics."""
    if e.get("success"):
        return None
    return str(e.get("failure") or "not a success")


def conditions(
    entries: list[dict[str, Any]], planned: dict[tuple[str, float, str], int] | None = None
) -> list[dict[str, Any]]:
    groups: dict[tuple[str, float, str], list[dict[str, Any]]] = {}
    for e in entries:
        groups.setdefault(_key(e), []).append(e)
    out = []
    for k, es in sorted(groups.items()):
        sc, pg, ctrl = k
        kept = [e for e in es if excluded_reason(e) is None]
        out.append(
            {
                "scenario": sc,
                "payload_g": number(f"{pg:g}"),
                "controller": ctrl,
                "n": len(es),
                "planned": (planned or {}).get(k),
                "successes": sum(bool(e.get("success")) for e in es),
                "excluded": [
                    {"file": e.get("file"), "reason": excluded_reason(e)}
                    for e in es
                    if excluded_reason(e) is not None
                ],
                "metrics": {
                    m: summary_stats(e.get(m) for e in (kept if m in PITCH_FIELDS else es))
                    for m in METRIC_FIELDS
                },
            }
        )
    return out


def welch_p(a: list[float], b: list[float]) -> float | None:
    if len(a) < 2 or len(b) < 2:
        return None
    if np.var(a, ddof=1) == 0 and np.var(b, ddof=1) == 0:
        return None
    from scipy import special  # here: scipy.stats alone takes ~1 s to import

    with warnings.catch_warnings():
        # nearly identical samples: the p-value stands
        warnings.simplefilter("ignore", RuntimeWarning)
        va, vb = float(np.var(a, ddof=1)) / len(a), float(np.var(b, ddof=1)) / len(b)
        t = (float(np.mean(a)) - float(np.mean(b))) / math.sqrt(va + vb)
        df = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))  # Welch's
        p = float(2 * special.stdtr(df, -abs(t)))  # as scipy.stats.ttest_ind(equal_var=False)
    return p if math.isfinite(p) else None


def _t_ppf(q: float, df: float) -> float:
    """Student's t quantile (scipy.stats.t.ppf), through scipy.special (light to import)."""
    from scipy import special

    return float(special.stdtrit(df, q))


def _power(n: int, d: float, alpha: float) -> float:
    from scipy import special

    df = 2 * n - 2
    tc = _t_ppf(1 - alpha / 2, df)
    ncp = d * math.sqrt(n / 2)  # the noncentral t: sf(tc) + cdf(-tc)
    return float((1 - special.nctdtr(df, ncp, tc)) + special.nctdtr(df, ncp, -tc))


def power_n(
    a: list[float], b: list[float], power: float = 0.8, alpha: float = 0.05
) -> tuple[int | None, float | None, str | None]:
    """(trials per group for `power` at `alpha`, two-sided two-sample t-test, Cohen's d,
    why None): the smallest n with that power for the observed d (pooled SD)."""
    if len(a) < 2 or len(b) < 2:
        return None, None, "fewer than 2 trials with a value in a group"
    na, nb = len(a), len(b)
    pooled = ((na - 1) * np.var(a, ddof=1) + (nb - 1) * np.var(b, ddof=1)) / (na + nb - 2)
    if not pooled > 0:
        return None, None, "zero variance in both groups"
    d = abs(float(np.mean(a)) - float(np.mean(b))) / math.sqrt(float(pooled))
    if d == 0:
        return None, 0.0, "zero effect: the means are equal"
    lo, hi = 2, 2
    while _power(hi, d, alpha) < power:
        lo, hi = hi, hi * 2
        if hi > 10**7:
            return None, d, "effect too small: more than 10^7 trials per group"
    while lo < hi:  # the smallest n in [lo, hi] with the power
        mid = (lo + hi) // 2
        lo, hi = (mid + 1, hi) if _power(mid, d, alpha) < power else (lo, mid)
    return hi, d, None


def comparisons(entries: list[dict[str, Any]], metric: str = "recovery_s") -> list[dict[str, Any]]:
    by: dict[tuple[str, float], dict[str, list[dict[str, Any]]]] = {}
    for e in entries:
        sc, pg, ctrl = _key(e)
        by.setdefault((sc, pg), {}).setdefault(ctrl, []).append(e)
    out = []
    for (sc, pg), ctrls in sorted(by.items()):
        if "lqr" not in ctrls or "pid" not in ctrls:
            continue
        lq, pd_ = ([_num(e[metric]) for e in ctrls[c] if _ok(e, metric)] for c in ("lqr", "pid"))
        lm = float(np.mean(lq)) if lq else None
        pm = float(np.mean(pd_)) if pd_ else None
        n80, d, why = power_n(lq, pd_)
        out.append(
            {
                "scenario": sc,
                "payload_g": number(f"{pg:g}"),
                "metric": metric,
                "lqr_mean": lm,
                "pid_mean": pm,
                "ratio_pid_over_lqr": (pm / lm) if (lm and pm is not None) else None,
                "welch_p": welch_p(lq, pd_),
                "lqr_n": len(lq),
                "pid_n": len(pd_),
                "lqr_successes": sum(bool(e.get("success")) for e in ctrls["lqr"]),
                "pid_successes": sum(bool(e.get("success")) for e in ctrls["pid"]),
                "cohens_d": d,
                "n_per_group_for_80pct_power": n80,
                "power_reason": why,
            }
        )
    return out


def _num(v: Any) -> float:
    return float(v)


def _ok(e: dict[str, Any], metric: str) -> bool:
    v = e.get(metric)
    finite_num = isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
    return finite_num and excluded_reason(e) is None


def finite(x: Any) -> Any:
    """`x` with every non-finite float (NaN, ±inf) as None, numpy scalars as Python ones."""
    if isinstance(x, dict):
        return {k: finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [finite(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def build_report(
    entries: list[dict[str, Any]],
    errors: list[dict[str, str]],
    p: M.MetricParams,
    planned: dict[tuple[str, float, str], int] | None = None,
) -> dict[str, Any]:
    """The JSON report of docs/report.md; only finite numbers (null for the rest)."""
    entries = finite(entries)
    return {
        "parameters": finite(p.as_dict()),
        "trials": entries,
        "conditions": conditions(entries, planned),
        "comparisons": comparisons(entries),
        "errors": errors,
    }


# ----------------------------------------------------------------------------- explaining

LEGEND = (
    "legend: angles in °, times in s of robot time from the first telemetry sample "
    "(recovery from the onset; 'from peak' from the peak), PWM in % (+% = loaded wheel "
    "after the lift against before; asym % = loaded against unloaded wheel after it), "
    "path error in cm; mean ± SD (sample standard deviation) over n trials; '-' = "
    "undefined (the reason in notes) or not applicable (no lift, no plan, no camera). "
    "Tipped or failed trials are left out of the pitch and recovery statistics (onset, "
    "peak, recovery) and counted in 'excl'."
)


# (a phrase of a trial warning, its short form in the reports' notes)
_SHORT = (
    ("unfinished file", "unfinished file"),
    ("duplicated chunk", "duplicated data, counted once"),
    ("refused", "oversized data refused"),
    ("damaged", "damaged data"),
    ("CRC mismatch", "damaged data"),
    ("messages lost", "damaged data"),
    ("undecodable", "damaged data"),
    ("recovery censored: never held", "recovery censored: never settled"),
    ("recovery censored: telemetry ends", "recovery censored: data ends early"),
    ("recovery censored", "recovery censored"),
    ("none recorded: peak and recovery do not apply", "no disturbance in this scenario"),
    ("none detected", "no disturbance found"),
    ("no payload lift recorded", "no lift recorded"),
    ("detected from pitch", "onset detected from pitch"),
    ("no metric profile", "free-text scenario"),
    ("window cut", "window cut at driving start"),
    ("not at rest", "PWM null: robot not at rest"),
    ("increase undefined", "PWM increase null: little effort before"),
    ("asymmetry undefined", "PWM asymmetry null: little effort after"),
    ("baseline window", "no baseline before onset"),
    ("no arena calibration", "path null: no calibration"),
    ("lost on the link", "frames lost"),
    ("clock drifts", "clock drift"),
    ("not counted twice", "copies not counted twice"),
)


def remarks(e: dict[str, Any]) -> list[str]:
    """Short reasons behind a trial's failure and every null metric (the notes column)."""
    out: list[str] = []
    if e.get("failure"):
        out.append(str(e["failure"]))
    for w in e.get("warnings") or []:
        if w.startswith("tipped over") or w.startswith("no end event"):
            continue
        for phrase, short in _SHORT:
            if phrase in w:
                if short == "frames lost":
                    short = f"{e.get('lost_frames')} frames lost"
                if short not in out:
                    out.append(short)
                break
    rate = e.get("telemetry_rate_hz")
    if any("telemetry rate" in w for w in e.get("warnings") or []) and rate is not None:
        out.append(f"low rate {rate:.1f} Hz")
    return out


CSV_COLUMNS = (
    "file",
    "scenario",
    "payload_g",
    "payload_side",
    "controller",
    "trial_index",
    "trial_id",
    "campaign",
    "success",
    "tip_over",
    "recovered",
    "finished",
    "failure",
    *METRIC_FIELDS,
    "excluded",
    "remarks",
    "warnings",
)


def write_csv(rep: dict[str, Any], path: Path) -> None:
    """One row per trial (docs/report.md, "CSV"); an undefined value is an empty cell."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CSV_COLUMNS)
        for e in rep["trials"]:
            extra = {
                "excluded": excluded_reason(e) or "",
                "remarks": "; ".join(remarks(e)),
                "warnings": "; ".join(e["warnings"]),
            }
            w.writerow([extra[c] if c in extra else _cell(e.get(c)) for c in CSV_COLUMNS])


def _cell(v: Any) -> Any:
    return "" if v is None or (isinstance(v, float) and not math.isfinite(v)) else v
