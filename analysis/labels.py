"""What people read for each field: one table of field → label, unit, format.

The JSON and CSV reports keep the field names (other tools read them); the
terminal report (analysis/terminal.py), the HTML report (analysis/html.py) and
the dashboard's pages (web/) show these labels and format values with them:
a count is an integer (`robot_reboots` 0, not 0.00), a flag is yes/no, a
number has its field's decimals, and a missing value is "-".

    >>> label("pwm_loaded_increase_pct")
    'PWM increase with load (%)'
    >>> heading("peak_pitch_deg")
    'peak °'
    >>> show("robot_reboots", 0.0)
    '0'
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Final, Literal

Kind = Literal["num", "count", "flag", "text"]


@dataclass(frozen=True)
class Field:
    """How one field reads: `name` in a sentence or a page, `short` in a narrow table column."""

    name: str
    unit: str = ""
    kind: Kind = "num"
    digits: int = 2  # decimals; -1: as few as the value needs (a payload of 20 or 12.5 g)
    short: str = ""

    def label(self) -> str:
        """`name (unit)`, e.g. "Peak pitch (°)"."""
        return f"{self.name} ({self.unit})" if self.unit else self.name

    def heading(self) -> str:
        """The short column heading with its unit, e.g. "peak °"."""
        s = self.short or self.name.lower()
        return f"{s} {self.unit}" if self.unit else s


def _n(name: str, unit: str = "", digits: int = 2, short: str = "") -> Field:
    return Field(name, unit, "num", digits, short)


def _c(name: str, short: str = "") -> Field:
    return Field(name, "", "count", 0, short)


def _f(name: str, short: str = "") -> Field:
    return Field(name, "", "flag", 0, short)


def _t(name: str, short: str = "") -> Field:
    return Field(name, "", "text", 0, short)


FIELDS: Final[dict[str, Field]] = {
    # a trial's identity and metadata (the `trial` metadata record)
    "file": _t("File", "trial"),
    "scenario": _t("Scenario", "scenario"),
    "payload_g": _n("Payload", "g", -1, "payload"),
    "payload_side": _t("Payload side", "side"),
    "controller": _t("Controller", "controller"),
    "trial_index": _c("Trial number", "#"),
    "robot_id": _t("Robot"),
    "source": _t("Source"),
    "operator": _t("Operator"),
    "notes": _t("Notes", "notes"),
    "software": _t("Recorded by"),
    "trial_id": _t("Trial ID"),
    "campaign": _t("Campaign"),
    # the outcome
    "success": _f("Success", "ok"),
    "tip_over": _f("Tipped over", "tipped"),
    "recovered": _f("Recovered", "recovered"),
    "finished": _f("File finished", "finished"),
    "failure": _t("Why not a success", "why"),
    "outcome": _t("Result", "result"),  # success, or why not (`outcome()`)
    # the metrics (docs/metrics.md)
    "onset_s": _n("Disturbance onset", "s", 2, "onset"),
    "peak_pitch_deg": _n("Peak pitch", "°", 2, "peak"),
    "peak_pitch_signed_deg": _n("Peak pitch, signed", "°", 2, "peak ±"),
    "peak_time_s": _n("Time of the peak", "s", 2, "peak at"),
    "recovery_s": _n("Recovery from onset", "s", 2, "recovery"),
    "recovery_from_peak_s": _n("Recovery from the peak", "s", 2, "from peak"),
    "pwm_loaded_increase_pct": _n("PWM increase with load", "%", 1, "PWM inc"),
    "pwm_asymmetry_pct": _n("PWM asymmetry left/right", "%", 1, "asym"),
    "path_error_mean_cm": _n("Path error, mean", "cm", 2, "path err"),
    "path_error_rms_cm": _n("Path error, RMS", "cm", 2, "path RMS"),
    "path_error_max_cm": _n("Path error, max", "cm", 2, "path max"),
    "waypoints_reached": _c("Waypoints reached", "waypoints"),
    "telemetry_rate_hz": _n("Telemetry rate", "Hz", 1, "rate"),
    "lost_frames": _c("Lost frames", "lost"),
    "warnings": _t("Warnings"),
    # the link's counters (/link/stats) and the clock estimate (/clock/sync)
    "bytes": _c("Bytes received"),
    "frames_ok": _c("Frames received"),
    "unchecked": _c("Frames without checksum"),
    "bad_checksum": _c("Frames with a bad checksum"),
    "malformed": _c("Malformed frames"),
    "overlong": _c("Overlong lines"),
    "duplicate": _c("Duplicate frames"),
    "reordered": _c("Reordered frames"),
    "text_lines": _c("Text lines from the robot"),
    "connected": _f("Connected at the end"),
    "reconnects": _c("Reconnects"),
    "drift_ppm": _n("Clock drift", "ppm", 1),
    "residual_ms": _n("Clock fit residual", "ms", 2),
    "robot_reboots": _c("Robot reboots"),
    # a trial page's facts and events
    "duration_s": _n("Duration", "s", 1),
    "camera_frames": _c("Camera frames"),
    "t_s": _n("Time", "s", 2, "t"),
    "kind": _t("Event", "event"),
    "text": _t("Text", "text"),
    "status": _t("Status", "status"),
    # a condition's row and a comparison (docs/report.md)
    "n": _c("Trials", "n"),
    "planned": _c("Planned trials", "planned"),
    "successes": _c("Successes", "success"),
    "excluded": _c("Excluded trials", "excl"),
    "lqr_mean": _n("LQR recovery, mean", "s", 2, "LQR"),
    "pid_mean": _n("PID recovery, mean", "s", 2, "PID"),
    "ratio_pid_over_lqr": _n("PID / LQR", "", 2, "PID/LQR"),
    "welch_p": _n("Welch p", "", 4, "Welch p"),
    "n_per_group_for_80pct_power": _c("Trials per group for 80 % power", "n/group 80% power"),
    "power_reason": _t("Why no power figure", "why no power figure"),
}


def field(key: str) -> Field:
    """The field's entry; a field the table does not know reads as its name in words."""
    f = FIELDS.get(key)
    return f if f is not None else Field(key.replace("_", " ").capitalize(), kind="text")


def label(key: str) -> str:
    """The field's label with its unit, e.g. "Recovery from onset (s)"."""
    return field(key).label()


def heading(key: str) -> str:
    """The field's short column heading with its unit, e.g. "recovery s"."""
    return field(key).heading()


def _finite(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, int | float):
        return None
    return float(v) if math.isfinite(v) else None


def show(key: str, v: Any, digits: int | None = None) -> str:
    """The value as people read it: "-" when missing, a count whole, a flag yes/no."""
    f = field(key)
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    x = _finite(v)
    if x is None:
        return str(v)
    if f.kind == "count" or (f.kind == "text" and isinstance(v, int)):
        return str(round(x))
    nd = f.digits if digits is None else digits
    return f"{x:g}" if nd < 0 else f"{x:.{nd}f}"


def show_with_unit(key: str, v: Any) -> str:
    """The value and its unit, e.g. "12.3 °" ("-" alone when missing)."""
    s = show(key, v)
    unit = field(key).unit
    return f"{s} {unit}" if unit and s != "-" else s


def outcome(e: dict[str, Any]) -> str:
    """A trial's outcome in words: "success", "tipped over at 3.20 s", "unfinished file"."""
    if e.get("success"):
        return "success"
    why = e.get("failure")
    if why:
        return str(why)
    if e.get("tip_over"):
        return "tipped over"
    return "not a success"


# trial-event kinds (recorder.contract.EVENT_KINDS) in words
EVENT_WORDS: Final[dict[str, str]] = {
    "start": "start",
    "end": "end",
    "disturbance": "disturbance",
    "payload_lift": "payload lifted",
    "tip_over": "tipped over",
    "waypoint_reached": "waypoint reached",
    "note": "note",
}


def event_words(kind: str) -> str:
    """A trial event's kind as people read it ("payload_lift" → "payload lifted")."""
    return EVENT_WORDS.get(kind, kind.replace("_", " "))


PAGE_ONLY: Final = ("outcome",)  # shown on the pages, not a key of the JSON


def glossary(keys: tuple[str, ...] | None = None) -> str:
    """A Markdown table of the fields (all, or `keys`): name, label, unit, format.

    The dashboard's API description (/docs) carries it, so a reader of the JSON
    knows what `pwm_loaded_increase_pct` is and in which unit.
    """
    kinds = {"num": "number", "count": "whole number", "flag": "true/false", "text": "text"}
    rows = ["| field | label | unit | type |", "|---|---|---|---|"]
    for k in keys or tuple(k for k in FIELDS if k not in PAGE_ONLY):
        f = field(k)
        rows.append(f"| `{k}` | {f.name} | {f.unit or ''} | {kinds[f.kind]} |")
    return "\n".join(rows)


# the statistics of a condition, in the order every report shows them
CONDITION_METRICS = (
    "peak_pitch_deg",
    "recovery_s",
    "recovery_from_peak_s",
    "pwm_loaded_increase_pct",
    "pwm_asymmetry_pct",
    "path_error_mean_cm",
)
