"""Per-trial plots as inline SVG: pitch (baseline, band, onset, peak, recovery marked),
PWM per wheel (lift and both windows shaded), path against the ideal trajectory.

Shared by the HTML report and the web dashboard. The SVG scales to the width of
the page (`width="100%"` with its viewBox). Legends sit outside the axes, to
the right, so they never cover data; left and right PWM differ in colour and
line style; a trial that is not a success says why above its pitch plot
("not a success: tipped over at 0.45 s"). `pitch_figure`, `pwm_figure`
and `path_figure` return `matplotlib.figure.Figure` objects (for a notebook:
`fig.savefig(...)`, or display it); `trial_plots` renders them to SVG strings.
No pyplot, no backend switch, and the user's `matplotlib.rcParams` are never
changed: the style is set on each figure, and the one setting that is read at
save time (`svg.fonttype`) is applied under a lock for the save alone.
"""

from __future__ import annotations

import io
import re
import threading
from typing import Any

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from analysis.loader import Trial
from analysis.metrics import MetricParams
from analysis.trial_metrics import TrialResult
from recorder import contract

FONT_PT = 9.0
LEGEND_PT = 8.0
WIDE_IN = 11.0  # the time plots' width in inches; the page scales the SVG to its width
_save_lock = threading.Lock()
_SIZE = re.compile(r'<svg([^>]*?) width="[^"]*" height="[^"]*"')
# PWM per wheel: (column, label, colour, line style, width, opacity). Left is a broad pale
# solid line under right's thin dashed one: where the two wheels agree, both stay visible.
PWM_LINES = (
    ("pwm_left", "PWM left", "#1f5fa8", "-", 2.4, 0.55),
    ("pwm_right", "PWM right", "#e07b00", "--", 1.1, 1.0),
)


def _axes(figsize: tuple[float, float]) -> tuple[Figure, Axes]:
    fig = Figure(figsize=figsize)
    ax = fig.add_subplot()
    ax.grid(True, alpha=0.3)
    ax.tick_params(labelsize=FONT_PT)
    return fig, ax


def _labels(ax: Axes, x: str, y: str) -> None:
    ax.set_xlabel(x, fontsize=FONT_PT)
    ax.set_ylabel(y, fontsize=FONT_PT)


def _legend(ax: Axes) -> None:
    """The legend outside the axes, on their right: it never covers the data."""
    ax.legend(
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        borderaxespad=0.0,
        fontsize=LEGEND_PT,
        frameon=False,
    )


def svg(fig: Figure) -> str:
    """The figure as an inline SVG element (text kept as text) as wide as its container."""
    buf = io.StringIO()
    with _save_lock, matplotlib.rc_context({"svg.fonttype": "none"}):
        fig.savefig(buf, format="svg", bbox_inches="tight")
    s = buf.getvalue()
    s = s[s.find("<svg") :]
    # the viewBox keeps the aspect; the width follows the page
    return _SIZE.sub(r'<svg\1 width="100%"', s, count=1)


def pitch_figure(trial: Trial, a: TrialResult, p: MetricParams) -> Figure:
    """Pitch over robot time, with the onset, baseline, peak, band and recovery marked."""
    tel = trial.telemetry
    fig, ax = _axes((WIDE_IN, 3.0))
    t = tel["t_s"].to_numpy()
    ax.plot(t, tel["pitch_deg"], lw=1.0, color="#1f5fa8", label="pitch (telemetry)")
    truth = trial.df(contract.SIM_TRUTH.name)
    if not truth.empty:
        ax.plot(
            truth["t_s"],
            truth["pitch_deg"],
            lw=0.7,
            color="#999",
            alpha=0.8,
            label="pitch (sim truth)",
        )
    if a.onset is not None:
        t0 = a.onset.t_s
        ax.axvline(t0, color="#d62728", ls="--", lw=1, label=f"onset ({a.onset.source})")
        ax.axvspan(t0, t0 + p.window_s, color="#d62728", alpha=0.04)
    if a.peak is not None:
        ax.axhline(a.peak.baseline_deg, color="#555", ls=":", lw=1, label="baseline")
        ax.plot(
            [a.peak.t_s],
            [a.peak.baseline_deg + a.peak.signed_deg],
            "v",
            color="#d62728",
            ms=7,
            label=f"peak {a.peak.magnitude_deg:.1f}°",
        )
    r = a.recovery
    if r is not None and r.steady_deg is not None and a.onset is not None and a.peak is not None:
        ax.fill_between(
            [a.peak.t_s, a.onset.t_s + p.window_s],
            r.steady_deg - r.band_deg,
            r.steady_deg + r.band_deg,
            color="#2ca02c",
            alpha=0.15,
            label=f"band ±{r.band_deg:.1f}°",
        )
        if r.t_recovered_s is not None:
            ax.axvline(
                r.t_recovered_s, color="#2ca02c", lw=1.2, label=f"recovered {r.recovery_s:.2f} s"
            )
    _labels(ax, "robot time (s)", "pitch (°)")
    if a.failure and not a.success:
        ax.set_title(f"not a success: {a.failure}", loc="left", color="#b00", fontsize=FONT_PT)
    _legend(ax)
    return fig


def pwm_figure(trial: Trial, a: TrialResult, p: MetricParams) -> Figure:
    """PWM per wheel over robot time, with the lift and both windows shaded."""
    tel = trial.telemetry
    fig, ax = _axes((WIDE_IN, 2.6))
    for col, name, colour, style, width, alpha in PWM_LINES:
        ax.plot(tel["t_s"], tel[col], lw=width, color=colour, ls=style, alpha=alpha, label=name)
    if a.pwm is not None:
        tl = a.pwm.t_lift_s
        ax.axvline(tl, color="k", lw=1, label="payload lift")
        ax.axvspan(
            tl - p.pwm_before_from_s,
            tl - p.pwm_before_to_s,
            color="#1f5fa8",
            alpha=0.10,
            label="before window",
        )
        ax.axvspan(
            tl + p.pwm_after_from_s,
            tl + p.pwm_after_to_s,
            color="#e07b00",
            alpha=0.10,
            label="after window",
        )
    _labels(ax, "robot time (s)", "PWM (counts)")
    _legend(ax)
    return fig


def path_figure(a: TrialResult) -> Figure | None:
    """The robot's path against the ideal trajectory, in arena cm (None: no path)."""
    path = a.path_cm
    ideal = a.ideal_cm
    if path is None or ideal is None:
        return None
    fig, ax = _axes((5.5, 4.2))
    ideal = np.asarray(ideal)
    path = np.asarray(path)
    ax.plot(ideal[:, 0], ideal[:, 1], "o--", color="#555", lw=1, ms=4, label="ideal")
    ax.plot(path[:, 0], path[:, 1], color="#d62728", lw=1.2, label="robot (camera)")
    ax.set_aspect("equal")
    ax.invert_yaxis()  # arena cm as the camera sees it
    _labels(ax, "x (cm)", "y (cm)")
    _legend(ax)
    return fig


def trial_plots(trial: Trial, a: TrialResult, p: MetricParams) -> dict[str, Any]:
    """Every plot of one trial as SVG strings: `pitch`, `pwm`, and `path` when there is one."""
    out: dict[str, Any] = {
        "pitch": svg(pitch_figure(trial, a, p)),
        "pwm": svg(pwm_figure(trial, a, p)),
    }
    pf = path_figure(a)
    if pf is not None:
        out["path"] = svg(pf)
    return out
