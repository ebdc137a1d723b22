"""`twip-report`'s tables for the terminal: per trial, per condition, LQR vs PID.

Column headings and number formats come from the one table of labels
(analysis/labels.py), shared with the HTML report and the dashboard: a count
prints whole, a flag yes/no, a missing number "-".
"""

from __future__ import annotations

import io
import math
import textwrap
from pathlib import Path
from typing import Any

from analysis.labels import CONDITION_METRICS, field, heading, show
from analysis.report import LEGEND, remarks

# the per-trial table's metric columns, in order (the notes follow)
TRIAL_COLUMNS = (
    "success",
    "peak_pitch_deg",
    "recovery_s",
    "recovery_from_peak_s",
    "pwm_loaded_increase_pct",
    "pwm_asymmetry_pct",
)
TRIAL_MORE = ("path_error_mean_cm", "telemetry_rate_hz", "lost_frames")
COMPARISON_COLUMNS = (
    "lqr_mean",
    "pid_mean",
    "ratio_pid_over_lqr",
    "welch_p",
)


def _fmt(v: Any, nd: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def _pm(m: dict[str, Any], nd: int = 2) -> str:
    if not m or m.get("mean") is None:
        return "-"
    s = f"{m['mean']:.{nd}f}"
    if m.get("std") is not None:
        s += f" ± {m['std']:.{nd}f}"
    return s


def table(rows: list[list[str]], header: list[str]) -> str:
    w = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(header)]
    lines = ["  ".join(h.ljust(w[i]) for i, h in enumerate(header))]
    lines.append("  ".join("-" * x for x in w))
    lines += ["  ".join(c.ljust(w[i]) for i, c in enumerate(r)) for r in rows]
    return "\n".join(lines)


def _trial_rows(rep: dict[str, Any]) -> list[list[str]]:
    return [
        [
            Path(e["file"]).name,
            *(show(k, e.get(k)) for k in (*TRIAL_COLUMNS, *TRIAL_MORE)),
            "; ".join(remarks(e)),
        ]
        for e in rep["trials"]
    ]


def _n(c: dict[str, Any]) -> str:
    return f"{c['n']}/{c['planned']}" if c.get("planned") is not None else str(c["n"])


def _condition_rows(rep: dict[str, Any]) -> list[list[str]]:
    rows = []
    for c in rep["conditions"]:
        m = c["metrics"]
        rows.append(
            [
                c["scenario"],
                show("payload_g", c["payload_g"]),
                c["controller"],
                _n(c),
                f"{c['successes']}/{c['n']}",
                str(len(c["excluded"])),
                *(_pm(m[k], max(field(k).digits, 1)) for k in CONDITION_METRICS),
            ]
        )
    return rows


def _comparison_rows(rep: dict[str, Any]) -> list[list[str]]:
    return [
        [
            c["scenario"],
            show("payload_g", c["payload_g"]),
            *(show(k, c[k]) for k in COMPARISON_COLUMNS),
            f"{c['lqr_n']} / {c['pid_n']}",
            f"{c['lqr_successes']} / {c['pid_successes']}",
            show("n_per_group_for_80pct_power", c["n_per_group_for_80pct_power"]),
            c["power_reason"] or "",
        ]
        for c in rep["comparisons"]
    ]


def render_terminal(rep: dict[str, Any], per_trial: bool) -> str:
    out = io.StringIO()
    head = ["trial", *(heading(k) for k in TRIAL_COLUMNS)]
    if per_trial and rep["trials"]:
        head += [*(heading(k) for k in TRIAL_MORE), "notes"]
        out.write(table(_trial_rows(rep), head) + "\n\n")
    rows = _condition_rows(rep)
    if rows:
        planned = any(c.get("planned") is not None for c in rep["conditions"])
        cols = [heading("scenario"), heading("payload_g"), heading("controller")]
        cols += ["n/planned" if planned else "n", heading("successes"), heading("excluded")]
        cols += [heading(k) for k in CONDITION_METRICS]
        out.write(table(rows, cols) + "\n")
        for c in rep["conditions"]:
            for x in c["excluded"]:
                out.write(f"excluded: {Path(x['file']).name}: {x['reason']}\n")
    if rep["comparisons"]:
        out.write("\nLQR vs PID, recovery time from onset (mean, s)\n")
        cols = [heading("scenario"), heading("payload_g")]
        cols += [heading(k) for k in COMPARISON_COLUMNS]
        cols += ["n LQR / PID", "successes LQR / PID"]
        cols += [heading("n_per_group_for_80pct_power"), heading("power_reason")]
        out.write(table(_comparison_rows(rep), cols) + "\n")
    if rep["trials"]:
        out.write("\n" + textwrap.fill(LEGEND, 100) + "\n")
    for e in rep["errors"]:
        out.write(f"error: {e['file']}: {e['error']}\n")
    return out.getvalue()
