"""Statistics over many trials (docs/metrics.md): per condition, and LQR against PID.

`build_report` assembles the JSON report of docs/report.md from the trials'
rows (`TrialResult.as_dict()`).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable
from typing import Any

import numpy as np
from scipy import stats

from analysis import metrics as M
from analysis.trial_metrics import METRIC_FIELDS, TrialResult, analyse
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
                "payload_g": number(f"{pg:g}"),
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
