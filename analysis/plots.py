"""Per-trial plots as inline SVG: pitch (baseline, band, onset, peak, recovery marked),
PWM per wheel (lift and both windows shaded), path against the ideal trajectory.

Shared by the HTML report and the web dashboard. Each function takes a loaded
trial and its analysis and returns an SVG string (no files, no global state).
"""

from __future__ import annotations

import io
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from analysis.loader import Trial
from analysis.metrics import MetricParams
from analysis.report import TrialAnalysis
from recorder import contract

plt.rcParams.update({"svg.fonttype": "none", "font.size": 9, "axes.grid": True, "grid.alpha": 0.3})


def _svg(fig: Figure) -> str:
    buf = io.StringIO()
    fig.savefig(buf, format="svg", bbox_inches="tight")
    plt.close(fig)
    s = buf.getvalue()
    return s[s.find("<svg") :]


def pitch_svg(trial: Trial, a: TrialAnalysis, p: MetricParams) -> str:
    tel = trial.telemetry
    fig, ax = plt.subplots(figsize=(7.5, 2.8))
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
    ax.set_xlabel("robot time (s)")
    ax.set_ylabel("pitch (°)")
    ax.legend(loc="upper right", fontsize=7, ncol=2)
    return _svg(fig)


def pwm_svg(trial: Trial, a: TrialAnalysis, p: MetricParams) -> str:
    tel = trial.telemetry
    fig, ax = plt.subplots(figsize=(7.5, 2.4))
    ax.plot(tel["t_s"], tel["pwm_left"], lw=0.9, color="#1f77b4", label="PWM left")
    ax.plot(tel["t_s"], tel["pwm_right"], lw=0.9, color="#ff7f0e", label="PWM right")
    if a.pwm is not None:
        tl = a.pwm.t_lift_s
        ax.axvline(tl, color="k", lw=1, label="payload lift")
        ax.axvspan(
            tl - p.pwm_before_from_s,
            tl - p.pwm_before_to_s,
            color="#1f77b4",
            alpha=0.12,
            label="before window",
        )
        ax.axvspan(
            tl + p.pwm_after_from_s,
            tl + p.pwm_after_to_s,
            color="#ff7f0e",
            alpha=0.12,
            label="after window",
        )
    ax.set_xlabel("robot time (s)")
    ax.set_ylabel("PWM (counts)")
    ax.legend(loc="upper right", fontsize=7, ncol=3)
    return _svg(fig)


def path_svg(a: TrialAnalysis) -> str | None:
    path = a.extras.get("path_cm")
    ideal = a.extras.get("ideal_cm")
    if path is None or ideal is None:
        return None
    fig, ax = plt.subplots(figsize=(4.2, 4.2))
    ideal = np.asarray(ideal)
    path = np.asarray(path)
    ax.plot(ideal[:, 0], ideal[:, 1], "o--", color="#555", lw=1, ms=4, label="ideal")
    ax.plot(path[:, 0], path[:, 1], color="#d62728", lw=1.2, label="robot (camera)")
    ax.set_aspect("equal")
    ax.invert_yaxis()  # arena cm as the camera sees it
    ax.set_xlabel("x (cm)")
    ax.set_ylabel("y (cm)")
    ax.legend(fontsize=7)
    return _svg(fig)


def trial_plots(trial: Trial, a: TrialAnalysis, p: MetricParams) -> dict[str, Any]:
    out: dict[str, Any] = {"pitch": pitch_svg(trial, a, p), "pwm": pwm_svg(trial, a, p)}
    ps = path_svg(a)
    if ps is not None:
        out["path"] = ps
    return out
