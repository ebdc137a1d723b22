"""Reading one trial file for the dashboard: its detail and plots, a camera frame, its CSV.

Every function takes a path that `web.cache.inside` has already confined to the
trials folder (web/deps.py). Whatever a file holds, these answer: a file that
cannot be read is reported broken with its reason, a plot that cannot be drawn
is left out with its reason, and the traceback goes to the server's log.
"""

from __future__ import annotations

import io
import logging
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np
import pandas as pd
from markupsafe import Markup

from analysis.loader import Trial, load_trial
from analysis.metrics import MetricParams
from analysis.plots import path_figure, pitch_figure, pwm_figure, svg
from analysis.report import analyse
from recorder import contract
from recorder.errors import TrialFileError
from web import frames, views
from web.cache import TrialCache, collapse, finite, one_line

log = logging.getLogger("twip.web")

CSV_COLUMNS = (
    "t_s",
    "t_robot_ms",
    "seq",
    "pitch_deg",
    "pwm_left",
    "pwm_right",
    "pitch_rate_dps",
    "enc_left",
    "enc_right",
    "log_time_ns",
    "publish_time_ns",
)


def detail(
    p: Path, rel: str, cache: TrialCache, plots: bool = False
) -> tuple[dict[str, Any], dict[str, Markup]]:
    """The trial's detail (the JSON of `/api/trials/<file>`) and, if asked, its SVG plots.

    Plots that could not be drawn are named in the detail's `plot_errors`.
    """
    every = cache.all_rows(need=rel)  # this file's analysis, now (the indexer's first)
    row = views.find_row(every, rel)
    used = next((r for r in collapse(every) if r.rel == rel or rel in r.duplicates), None)
    out = views.detail_head(rel, row, used)
    try:
        trial = load_trial(p)
        out.update(views.trial_facts(trial))
    except Exception as e:  # whatever the file holds, it is shown as broken
        log_unexpected(e, p)
        out["status"], out["error"] = "broken", one_line(e)
        return finite(out), {}
    if not plots or trial.telemetry.empty:
        return finite(out), {}
    svgs, errors = plot_svgs(trial, cache.params)
    if errors:
        out["plot_errors"] = errors
    return finite(out), svgs


def log_unexpected(e: Exception, p: Path) -> None:
    if not isinstance(e, TrialFileError | OSError):
        log.exception("twip-web: %s: reading the trial failed", p)


def plot_svgs(trial: Trial, params: MetricParams) -> tuple[dict[str, Markup], dict[str, str]]:
    """The trial's plots as SVG ready to inline, and the reason of each that failed."""
    try:
        a = analyse(trial, params)
    except Exception as e:  # no plots, with the reason
        log_unexpected(e, trial.path)
        return {}, {"all": one_line(e)}
    figures = {
        "pitch": lambda: pitch_figure(trial, a, params),
        "pwm": lambda: pwm_figure(trial, a, params),
        "path": lambda: path_figure(a),
    }
    out: dict[str, Markup] = {}
    errors: dict[str, str] = {}
    for key, make in figures.items():
        try:
            fig = make()
            if fig is not None:
                # Drawn by matplotlib from our numbers; the few labels in them are
                # escaped by matplotlib's SVG writer. Safe to inline as they are.
                out[key] = Markup(svg(fig))
        except Exception as e:  # e.g. LinAlgError on extreme values
            log_unexpected(e, trial.path)
            errors[key] = one_line(e, "could not draw")
    return out, errors


def open_trial(p: Path) -> tuple[int, int]:
    """An open descriptor of the trial file and its size; OSError if it is gone."""
    fd = os.open(p, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0))
    try:
        size = os.fstat(fd).st_size
    except OSError:
        os.close(fd)
        raise
    return fd, size


def attachment(name: str) -> str:
    """A Content-Disposition header for downloading as `name`, whatever characters it has."""
    plain = "".join(c if c.isascii() and c.isprintable() and c not in '"\\' else "_" for c in name)
    return f"attachment; filename=\"{plain}\"; filename*=utf-8''{quote(name, safe='')}"


def stream_fd(fd: int, chunk: int = 1 << 16) -> Iterator[bytes]:
    """The file's bytes, read from the open descriptor, which it closes at the end."""
    with os.fdopen(fd, "rb") as f:
        while block := f.read(chunk):
            yield block


def telemetry_csv(p: Path, rel: str) -> tuple[str, str]:
    """The trial's telemetry as CSV text, and the file name to download it as.

    Raises TrialFileError or OSError when the file cannot be read.
    """
    tel = load_trial(p, {contract.TELEMETRY.name}).telemetry
    buf = io.StringIO()
    tel[[c for c in CSV_COLUMNS if c in tel.columns]].to_csv(buf, index=False)
    return buf.getvalue(), Path(rel).stem + "_telemetry.csv"


def _publish_ns_at(tel: pd.DataFrame, t_s: float) -> float:
    """The publish time (ns) of robot time `t_s`, interpolated along the telemetry."""
    t = tel["t_s"].to_numpy(dtype=float)
    pub = tel["publish_time_ns"].to_numpy(dtype=float)
    if len(t) > 1:
        return float(np.interp(t_s, t, pub))
    return float(pub[0] + (t_s - t[0]) * 1e9)


def nearest_frame(p: Path, t_s: float) -> bytes | None:
    """The camera frame nearest robot time `t_s` as a JPEG, either codec (web/frames.py)."""
    try:
        tel = load_trial(p, {contract.TELEMETRY.name}).telemetry
        if tel.empty or not math.isfinite(t_s):
            return None
        target = _publish_ns_at(tel, t_s)
    except Exception as e:  # no time axis: no frame
        log_unexpected(e, p)
        return None
    try:
        return frames.frame_near(p, int(target))
    except Exception as e:  # an unreadable frame is no frame
        log_unexpected(e, p)
        return None
