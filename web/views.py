"""The data behind the dashboard's pages and JSON API: pure functions, no I/O, no HTML.

They build, from the cache's rows, a loaded trial and the analysis results, the
dicts the JSON API returns and the templates (web/templates/) render. Values
stay raw: the templates format and escape them.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass, fields
from typing import Any
from urllib.parse import quote, urlencode

from analysis.labels import label, outcome
from analysis.loader import Trial
from analysis.metrics import MetricParams
from analysis.report import build_report, remarks
from recorder import contract
from web.cache import Row, finite, one_line
from web.events import trial_events
from web.numbers import number

log = logging.getLogger("twip.web")


def value(r: Row, k: str) -> Any:
    """A field of the row's report entry; None for a file that could not be analysed.

    A row not analysed yet has its `trial` metadata's fields (scenario,
    payload_g, controller, ...), so it is filtered and sorted by them already.
    """
    if r.entry is not None:
        return r.entry.get(k)
    return r.meta.get(k) if r.meta is not None else None


def _text(r: Row, k: str) -> str:
    v = value(r, k)
    return "" if v is None else str(v)


def _num(k: str, missing: float) -> Callable[[Row], float]:
    def key(r: Row) -> float:
        n = number(value(r, k))
        return missing if n is None else n

    return key


SORTABLE: dict[str, Callable[[Row], Any]] = {
    "file": lambda r: r.rel,
    "scenario": lambda r: _text(r, "scenario"),
    "payload_g": _num("payload_g", 0.0),
    "controller": lambda r: _text(r, "controller"),
    "success": lambda r: value(r, "success") is True,
    "peak": _num("peak_pitch_deg", -1.0),
    "recovery": _num("recovery_s", 1e9),
    "status": lambda r: r.status,
}

SORT_ALIASES = {"peak_pitch_deg": "peak", "recovery_s": "recovery"}  # JSON names: the columns

# the trials table's columns: (sort key or None, field whose label heads it, left-aligned)
COLUMNS: tuple[tuple[str | None, str, bool], ...] = (
    ("file", "file", True),
    ("scenario", "scenario", True),
    ("payload_g", "payload_g", False),
    ("controller", "controller", True),
    (None, "trial_index", False),
    ("status", "status", True),
    ("success", "outcome", True),
    ("peak", "peak_pitch_deg", False),
    ("recovery", "recovery_s", False),
    (None, "pwm_loaded_increase_pct", False),
    (None, "path_error_mean_cm", False),
    (None, "notes", True),
)
# the report entry's fields the table shows
ROW_FIELDS = ("success", *(f for _, f, _ in COLUMNS[1:] if f not in ("status", "outcome")))
SUCCESS = ("yes", "no")
STATUSES = ("finished", "unfinished", "starting", "broken")
SORT_PARAMS = ("sort", "order")


@dataclass(frozen=True)
class TrialQuery:
    """The trials list's filters and sort: the query parameters of `/` and `/api/trials`."""

    scenario: str | None = None
    payload_g: str | None = None
    controller: str | None = None
    success: str | None = None
    status: str | None = None
    sort: str | None = None
    order: str | None = None

    def filters(self) -> dict[str, str | None]:
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name not in SORT_PARAMS}


# ----------------------------------------------------------------------------- trials list


def _payload_is(r: Row, pg: float) -> bool:
    return number(value(r, "payload_g")) == pg


def filter_rows(rows: list[Row], q: TrialQuery) -> list[Row]:
    out = rows
    if q.scenario:
        out = [r for r in out if value(r, "scenario") == q.scenario]
    if q.payload_g:
        try:
            pg = float(q.payload_g)
        except (ValueError, OverflowError):
            return []
        out = [r for r in out if _payload_is(r, pg)]
    if q.controller:
        out = [r for r in out if value(r, "controller") == q.controller]
    if q.success in SUCCESS:
        want = q.success == "yes"
        out = [r for r in out if r.entry is not None and bool(value(r, "success")) == want]
    if q.status:
        out = [r for r in out if r.status == q.status]
    return out


def sort_rows(rows: list[Row], sort: str | None, order: str | None) -> list[Row]:
    """The rows in the asked order; by default by file, the live ones (recording now) first."""
    if sort is None or sort not in SORTABLE:
        out = sorted(rows, key=SORTABLE["file"], reverse=(order == "desc"))
        if any(r.live for r in out):
            out.sort(key=lambda r: not r.live)  # stable: by file within each
        return out
    return sorted(rows, key=SORTABLE[sort], reverse=(order == "desc"))


def select_rows(rows: list[Row], q: TrialQuery) -> list[Row]:
    """The rows the filters keep, in the asked order."""
    return sort_rows(filter_rows(rows, q), q.sort, q.order)


def duplicate_note(r: Row) -> str | None:
    """The short note of a trial recorded in several files: which one counts."""
    if not r.duplicates:
        return None
    return f"one trial in {len(r.duplicates) + 1} files: used {r.rel}; duplicates: " + ", ".join(
        r.duplicates
    )


def conditions_report(rows: list[Row], params: MetricParams) -> dict[str, Any]:
    """The report (docs/report.md) over every analysed file; the others as errors."""
    entries = [r.entry for r in rows if r.entry is not None]
    errors = [{"file": r.rel, "error": r.error} for r in rows if r.error]
    try:
        return finite(build_report(entries, errors, params))
    except Exception:  # find the entries the statistics cannot take
        log.exception("twip-web: the conditions report failed; retrying file by file")
    kept = []
    for r in rows:
        if r.entry is None:
            continue
        try:
            build_report([r.entry], [], params)
            kept.append(r.entry)
        except Exception as e:  # that file is reported as an error instead
            errors.append({"file": r.rel, "error": one_line(e)})
    return finite(build_report(kept, errors, params))


def trial_url(rel: str) -> str:
    return f"/trial/{quote(rel)}"


def live_url(rel: str) -> str:
    return f"/live/{quote(rel)}"


def _options(rows: list[Row], key: str) -> list[str]:
    return sorted({str(value(r, key)) for r in rows if value(r, key) is not None})


def _select(name: str, values: Iterable[str], q: TrialQuery) -> dict[str, Any]:
    chosen = q.filters().get(name)
    return {
        "name": name,
        "label": label(name),
        "options": [{"value": v, "selected": chosen == v} for v in values],
    }


def selects(all_rows: list[Row], q: TrialQuery) -> list[dict[str, Any]]:
    """The filter form's drop-downs: the values present in the folder, the chosen one marked."""
    return [
        _select("scenario", _options(all_rows, "scenario"), q),
        _select("payload_g", _options(all_rows, "payload_g"), q),
        _select("controller", _options(all_rows, "controller"), q),
        _select("success", SUCCESS, q),
        _select("status", STATUSES, q),
    ]


def _column(key: str | None, name: str, left: bool, q: TrialQuery) -> dict[str, Any]:
    col: dict[str, Any] = {"label": label(name), "left": left, "href": None, "arrow": ""}
    if key is not None:
        nxt = "desc" if q.sort == key and q.order != "desc" else "asc"
        kept = {k: v for k, v in q.filters().items() if v}
        col["href"] = "/?" + urlencode({**kept, "sort": key, "order": nxt})
        if q.sort == key:
            col["arrow"] = " ▲" if q.order != "desc" else " ▼"
    return col


def columns(q: TrialQuery) -> list[dict[str, Any]]:
    """The table's headers; a sortable one links to its sort, keeping the filters."""
    return [_column(key, name, left, q) for key, name, left in COLUMNS]


def damaged(e: dict[str, Any] | None) -> str | None:
    """ "damaged data" (or the like) when the reader lost or refused some of the file, as
    twip-report's notes say it; None for an intact file."""
    if e is None:
        return None
    found = [n for n in remarks(e) if "damaged" in n or "refused" in n or "duplicated" in n]
    return "; ".join(dict.fromkeys(found)) or None


def shown_name(rel: str, width: int = 44) -> str:
    """`rel` cut in the middle to `width` characters: the start and the distinguishing end
    (trial names differ at their ends: condition, controller, trial number)."""
    if len(rel) <= width:
        return rel
    tail = (width - 1) * 3 // 5
    return rel[: width - 1 - tail] + "…" + rel[-tail:]


def table_row(r: Row) -> dict[str, Any]:
    """A row of the trials table: the file, its link and status, the entry's shown fields.

    A trial being recorded (`live`) links to its live page; a trial that is not
    a success says why in words (`outcome`: "tipped over at 0.45 s").
    """
    e = r.entry
    live = r.live
    return {
        "rel": r.rel,
        "name": shown_name(r.rel),
        "link": live_url(r.rel) if live else trial_url(r.rel),
        "live": live,
        "status": r.status,
        "damaged": damaged(e),  # data lost or refused on reading: said beside the status
        "error": r.error,
        "note": duplicate_note(r),
        "outcome": outcome(e) if e is not None else None,
        "entry": {k: e.get(k) for k in ROW_FIELDS} if e is not None else None,
        "analysed": r.analysed,  # False: "analysing…", with the metadata's fields in "meta"
        "meta": {k: (r.meta or {}).get(k) for k in ROW_FIELDS},
    }


def trials_page(all_rows: list[Row], q: TrialQuery) -> dict[str, Any]:
    rows = select_rows(all_rows, q)
    return {
        "rows": [table_row(r) for r in rows],
        "count": len(rows),
        "total": len(all_rows),
        "files": sum(1 + len(r.duplicates) for r in all_rows),  # copies are one trial
        "selects": selects(all_rows, q),
        "columns": columns(q),
    }


# ----------------------------------------------------------------------------- one trial


def find_row(rows: list[Row], rel: str) -> Row | None:
    return next((r for r in rows if r.rel == rel), None)


def detail_head(rel: str, row: Row | None, used: Row | None = None) -> dict[str, Any]:
    """What the cache knows of a file; a file it does not list is broken.

    `used` is the row that counts for this file's trial (`web.cache.collapse`):
    the file itself, or the copy that won over it.
    """
    out: dict[str, Any] = {
        "file": rel,
        "status": row.status if row else "broken",
        "error": row.error if row else None,
        "trial": row.entry if row else None,
        "trial_id": row.trial_id if row else None,
    }
    if used is not None and used.rel != rel:
        out["duplicate_of"] = used.rel
        out["note"] = f"a duplicate of {used.rel}, which is the file counted for this trial"
    elif used is not None:
        out["note"] = duplicate_note(used)
    return out


def link_health(trial: Trial) -> dict[str, Any] | None:
    """The link's last counters."""
    ls = trial.df(contract.LINK_STATS.name)
    if ls.empty:
        return None
    last = ls.iloc[-1]
    out: dict[str, Any] = {}
    for k in (*contract.LINK_STATS_FIELDS, "connected", "reconnects"):
        if k in ls.columns:
            n = number(last[k])
            out[k] = bool(last[k]) if k == "connected" else None if n is None else int(n)
    return out


def clock_estimate(trial: Trial) -> dict[str, float | None] | None:
    """The clock synchroniser's last estimate."""
    cs = trial.df(contract.CLOCK_SYNC.name)
    if cs.empty:
        return None
    last = cs.iloc[-1]
    return {
        k: number(last[k]) for k in ("drift_ppm", "residual_ms", "robot_reboots") if k in cs.columns
    }


def trial_facts(trial: Trial) -> dict[str, Any]:
    """A loaded trial's metadata, camera frames, duration, events, link health and clock."""
    tel = trial.telemetry
    out: dict[str, Any] = {
        "metadata": trial.metadata,
        "camera_frames": trial.camera_frames,
        "duration_s": number(tel["t_s"].iloc[-1]) if not tel.empty else None,
        "events": trial_events(trial),
    }
    link, clock = link_health(trial), clock_estimate(trial)
    if link is not None:
        out["link"] = link
    if clock is not None:
        out["clock"] = clock
    return out
