"""Reading one trial file for the dashboard: its detail and plots, a camera frame, its CSV.

Every function takes a path that `web.cache.inside` has already confined to the
trials folder (web/deps.py).
"""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from markupsafe import Markup

from analysis.loader import Trial, TrialLoadError, load_trial
from analysis.metrics import MetricParams
from analysis.plots import trial_plots
from analysis.report import analyse
from recorder import contract
from recorder.mcapscan import scan_file
from web import views
from web.cache import TrialCache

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
    """The trial's detail (the JSON of `/api/trials/<file>`) and, if asked, its SVG plots."""
    out = views.detail_head(rel, views.find_row(cache.rows(), rel))
    try:
        trial = load_trial(p)
    except TrialLoadError as e:
        out["status"], out["error"] = "broken", str(e)
        return out, {}
    out.update(views.trial_facts(trial))
    if not plots or trial.telemetry.empty:
        return out, {}
    return out, plot_svgs(trial, cache.params)


def plot_svgs(trial: Trial, params: MetricParams) -> dict[str, Markup]:
    """The trial's plots, as SVG ready to inline; none if it cannot be analysed."""
    try:
        svgs = trial_plots(trial, analyse(trial, params), params)
    except TrialLoadError:
        return {}
    # Drawn by matplotlib from our numbers; the few labels in them are escaped by
    # matplotlib's SVG writer. Safe to inline as they are.
    return {k: Markup(v) for k, v in svgs.items() if v}


def telemetry_csv(p: Path, rel: str) -> tuple[str, str]:
    """The trial's telemetry as CSV text, and the file name to download it as."""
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
    """The JPEG of the camera frame nearest robot time `t_s` (one pass, O(1) memory)."""
    try:
        tel = load_trial(p, {contract.TELEMETRY.name}).telemetry
    except TrialLoadError:
        return None
    if tel.empty:
        return None
    target = _publish_ns_at(tel, t_s)
    best: list[Any] = [math.inf, None]

    def sink(_cid: int, _log: int, pub_ns: int, data: memoryview) -> None:
        d = abs(pub_ns - target)
        if d < best[0]:
            best[0], best[1] = d, bytes(data)

    scan_file(str(p), want=lambda topic: topic == contract.CAMERA_IMAGE_TOPIC, sink=sink)
    if best[1] is None:
        return None
    msg = CompressedImage()
    msg.ParseFromString(best[1])
    return bytes(msg.data)
