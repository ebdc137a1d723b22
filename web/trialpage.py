"""The trial page's data (web/templates/trial.html): pure, no I/O, no HTML.

Built from a trial's detail (the JSON of `/api/trials/<file>`, web/trialfiles.py)
and its SVG plots. Each table row is (field, label, value): the label comes
from analysis/labels.py, the template formats the value by its field (a count
whole, a flag yes/no); event kinds and the outcome read as words.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any
from urllib.parse import quote

from analysis.labels import event_words, label, outcome
from analysis.report import METRIC_FIELDS
from recorder import contract

METRIC_ROWS = ("success", "tip_over", "recovered", *METRIC_FIELDS)
PLOTS = (("pitch", "Pitch"), ("pwm", "PWM per wheel"), ("path", "Path in the arena"))


def trial_urls(rel: str) -> dict[str, str]:
    q = quote(rel)
    return {
        "mcap": f"/files/{q}",
        "csv": f"/api/trials/{q}/telemetry.csv",
        "json": f"/api/trials/{q}",
        "frame": f"/api/trials/{q}/frame",
    }


def _rows(e: Mapping[str, Any] | None, keys: Iterable[str]) -> list[tuple[str, str, Any]]:
    """(field, label, value) for a two-column table; the template formats by field."""
    return [(k, label(k), e.get(k)) for k in keys] if e else []


def trial_page(rel: str, d: dict[str, Any], plots: Mapping[str, str]) -> dict[str, Any]:
    """The trial page's data from its detail (as `/api/trials/<file>`) and its plots."""
    e = d.get("trial")
    frames = d.get("camera_frames")
    link, clock = d.get("link"), d.get("clock") or {}
    return {
        "name": rel,
        "status": d["status"],
        "error": d.get("error"),
        "urls": trial_urls(rel),
        "entry": e or None,
        "success": bool(e.get("success")) if e else None,
        "outcome": outcome(e) if e else None,
        "meta": _rows(e, contract.TRIAL_KEYS),
        "metrics": _rows(e, METRIC_ROWS),
        "warnings": e.get("warnings", []) if e else [],
        "plots": [(key, title, plots[key]) for key, title in PLOTS if plots.get(key)],
        "camera": {"frames": frames, "duration_s": d.get("duration_s") or 0.0} if frames else None,
        "link": _rows({**link, **clock}, (*link, *clock)) if link else None,
        "events": [{**x, "kind": event_words(x["kind"])} for x in d.get("events") or []],
        "note": d.get("note"),
        "plot_errors": sorted((d.get("plot_errors") or {}).items()),
    }
