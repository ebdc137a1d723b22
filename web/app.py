"""The lab's dashboard: trials, conditions, one trial's plots; a JSON API under /api/.

Only files inside the trials folder are ever read or served: every path goes
through `web.cache.inside`, which resolves it (following symlinks) and answers
404 for anything outside, for anything that is not an `.mcap` file, and for
nothing at all. All user text (notes, names, file names) is escaped.
"""

from __future__ import annotations

import html
import io
import math
from pathlib import Path
from typing import Any
from urllib.parse import quote, urlencode

import numpy as np
from fastapi import FastAPI, HTTPException, Query
from fastapi.responses import FileResponse, HTMLResponse, Response

from analysis.html import comparison_table, condition_table
from analysis.html import fmt as _f
from analysis.loader import TrialLoadError, load_trial
from analysis.metrics import MetricParams
from analysis.report import METRIC_FIELDS, analyse, build_report
from recorder import contract
from web.cache import Row, TrialCache, inside

SORTABLE = {
    "file": lambda r: r.rel,
    "scenario": lambda r: _e(r, "scenario") or "",
    "payload_g": lambda r: _e(r, "payload_g") or 0,
    "controller": lambda r: _e(r, "controller") or "",
    "success": lambda r: bool(_e(r, "success")),
    "peak": lambda r: _e(r, "peak_pitch_deg") or -1,
    "recovery": lambda r: _e(r, "recovery_s") or 1e9,
    "status": lambda r: r.status,
}

CSS = """
body{font-family:system-ui,sans-serif;margin:0;color:#222}
header{background:#1f3b57;color:#fff;padding:.6em 1.5em}header a{color:#fff;margin-right:1.2em}
main{padding:1em 1.5em;max-width:1300px}table{border-collapse:collapse;margin:.5em 0 1.5em}
th,td{border:1px solid #ccc;padding:.25em .55em;text-align:right;font-size:.92em}
th{background:#f3f3f3}td.l,th.l{text-align:left}tr.broken td{color:#a00}
tr.unfinished td{color:#8a5a00}.ok{color:#070}.bad{color:#b00}form.filters{margin:.5em 0}
form.filters label{margin-right:1em}.warn{color:#8a5a00}code{background:#f6f6f6}
"""


def _e(r: Row, k: str) -> Any:
    return r.entry.get(k) if r.entry else None


def page(title: str, body: str) -> HTMLResponse:
    return HTMLResponse(
        f"<!doctype html><html><head><meta charset=utf-8><title>{html.escape(title)} · twip"
        f"</title><style>{CSS}</style></head><body><header><b>twip</b> &nbsp; "
        f"<a href='/'>Trials</a><a href='/conditions'>Conditions</a>"
        f"<a href='/docs'>API</a></header><main>{body}</main></body></html>"
    )


def _filter(
    rows: list[Row],
    scenario: str | None,
    payload_g: str | None,
    controller: str | None,
    success: str | None,
    status: str | None,
) -> list[Row]:
    out = rows
    if scenario:
        out = [r for r in out if _e(r, "scenario") == scenario]
    if payload_g:
        try:
            pg = float(payload_g)
        except ValueError:
            return []
        out = [r for r in out if _e(r, "payload_g") is not None and float(_e(r, "payload_g")) == pg]
    if controller:
        out = [r for r in out if _e(r, "controller") == controller]
    if success in ("yes", "no"):
        out = [
            r for r in out if r.entry is not None and bool(_e(r, "success")) == (success == "yes")
        ]
    if status:
        out = [r for r in out if r.status == status]
    return out


def _sort(rows: list[Row], sort: str | None, order: str | None) -> list[Row]:
    key = SORTABLE.get(sort or "file", SORTABLE["file"])
    return sorted(rows, key=key, reverse=(order == "desc"))


def _row_json(r: Row) -> dict[str, Any]:
    return {"file": r.rel, "status": r.status, "error": r.error, "size": r.size, "trial": r.entry}


def create_app(trials_dir: str | Path, params: MetricParams | None = None) -> FastAPI:
    root = Path(trials_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"trials folder {root} does not exist")
    cache = TrialCache(root, params)
    app = FastAPI(
        title="twip dashboard",
        version="1",
        description="Trial summaries, conditions and plots of a folder of trial files.",
    )
    app.state.cache = cache

    def resolve(rel: str) -> Path:
        p = inside(root, rel)
        if p is None:
            raise HTTPException(404, "no such trial file")
        return p

    # ------------------------------------------------------------------ API
    @app.get("/api/trials", summary="Every trial file with its metadata and headline metrics")
    def api_trials(
        scenario: str | None = None,
        payload_g: str | None = None,
        controller: str | None = None,
        success: str | None = None,
        status: str | None = None,
        sort: str | None = None,
        order: str | None = None,
    ) -> dict[str, Any]:
        rows = _sort(
            _filter(cache.rows(), scenario, payload_g, controller, success, status), sort, order
        )
        return {"trials": [_row_json(r) for r in rows], "count": len(rows)}

    @app.get("/api/conditions", summary="Per-condition statistics and LQR-vs-PID comparisons")
    def api_conditions() -> dict[str, Any]:
        rows = cache.rows()
        entries = [r.entry for r in rows if r.entry is not None]
        errors = [{"file": r.rel, "error": r.error} for r in rows if r.error]
        return build_report(entries, errors, cache.params)

    @app.get(
        "/api/trials/{rel:path}/frame",
        summary="The camera frame nearest a robot time",
        responses={200: {"content": {"image/jpeg": {}}}},
    )
    def api_frame(rel: str, t: float = Query(..., description="robot time, s")) -> Response:
        jpeg = nearest_frame(resolve(rel), t)
        if jpeg is None:
            raise HTTPException(404, "no camera frames in this trial")
        return Response(jpeg, media_type="image/jpeg")

    @app.get("/api/trials/{rel:path}/telemetry.csv", summary="The trial's telemetry as CSV")
    def api_csv(rel: str) -> Response:
        p = resolve(rel)
        try:
            tel = load_trial(p, {contract.TELEMETRY.name}).telemetry
        except TrialLoadError as e:
            raise HTTPException(422, str(e)) from e
        buf = io.StringIO()
        cols = [
            c
            for c in (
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
            if c in tel.columns
        ]
        tel[cols].to_csv(buf, index=False)
        name = Path(rel).stem + "_telemetry.csv"
        return Response(
            buf.getvalue(),
            media_type="text/csv",
            headers={"Content-Disposition": f'attachment; filename="{name}"'},
        )

    @app.get("/api/trials/{rel:path}", summary="One trial: metrics, events, link health")
    def api_trial(rel: str) -> dict[str, Any]:
        return trial_detail(resolve(rel), rel, cache)[0]

    @app.get("/files/{rel:path}", summary="Download a trial file")
    def download(rel: str) -> FileResponse:
        p = resolve(rel)
        return FileResponse(p, media_type="application/octet-stream", filename=p.name)

    # ------------------------------------------------------------------ pages
    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    def trials_page(
        scenario: str | None = None,
        payload_g: str | None = None,
        controller: str | None = None,
        success: str | None = None,
        status: str | None = None,
        sort: str | None = None,
        order: str | None = None,
    ) -> HTMLResponse:
        all_rows = cache.rows()
        rows = _sort(
            _filter(all_rows, scenario, payload_g, controller, success, status), sort, order
        )
        q = {
            "scenario": scenario,
            "payload_g": payload_g,
            "controller": controller,
            "success": success,
            "status": status,
        }
        return page("Trials", trials_html(all_rows, rows, q, sort, order))

    @app.get("/conditions", response_class=HTMLResponse, include_in_schema=False)
    def conditions_page() -> HTMLResponse:
        rep = api_conditions()
        body = (
            f"<h1>Conditions</h1><p>{len(rep['trials'])} analysed trials, "
            f"{len(rep['errors'])} broken.</p>{condition_table(rep)}"
            f"<h2>LQR vs PID: recovery time from onset</h2>{comparison_table(rep)}"
        )
        return page("Conditions", body)

    @app.get("/trial/{rel:path}", response_class=HTMLResponse, include_in_schema=False)
    def trial_page(rel: str) -> HTMLResponse:
        p = resolve(rel)
        detail, extra = trial_detail(p, rel, cache, plots=True)
        return page(Path(rel).name, trial_html(rel, detail, extra))

    return app


# ----------------------------------------------------------------------------- views


def trials_html(
    all_rows: list[Row],
    rows: list[Row],
    q: dict[str, str | None],
    sort: str | None,
    order: str | None,
) -> str:
    def options(key: str) -> list[str]:
        return sorted({str(_e(r, key)) for r in all_rows if _e(r, key) is not None})

    def select(name: str, values: list[str]) -> str:
        opts = "".join(
            f"<option value='{html.escape(v, quote=True)}'"
            f"{' selected' if q.get(name) == v else ''}>{html.escape(v)}</option>"
            for v in values
        )
        return (
            f"<label>{name.replace('_', ' ')} <select name={name} id=f-{name}>"
            f"<option value=''>all</option>{opts}</select></label>"
        )

    form = (
        "<form class=filters method=get action='/'>"
        + select("scenario", options("scenario"))
        + select("payload_g", options("payload_g"))
        + select("controller", options("controller"))
        + select("success", ["yes", "no"])
        + select("status", ["finished", "unfinished", "broken"])
        + "<button type=submit id=apply>filter</button></form>"
    )

    def head(key: str, label: str) -> str:
        nxt = "desc" if sort == key and order != "desc" else "asc"
        qs = urlencode({**{k: v for k, v in q.items() if v}, "sort": key, "order": nxt})
        arrow = (" ▲" if order != "desc" else " ▼") if sort == key else ""
        return f"<th class=l><a href='/?{html.escape(qs, quote=True)}'>{label}{arrow}</a></th>"

    body = []
    for r in rows:
        link = f"/trial/{quote(r.rel)}"
        name = html.escape(r.rel)
        if r.entry is None:
            body.append(
                f"<tr class=broken><td class=l><a href='{link}'>{name}</a></td>"
                f"<td class=l colspan=4>{html.escape(r.error or '')}</td>"
                f"<td class=l>broken</td><td colspan=6></td></tr>"
            )
            continue
        e = r.entry
        ok = e.get("success")
        body.append(
            f"<tr class={r.status}><td class=l><a href='{link}'>{name}</a></td>"
            f"<td class=l>{_f(e.get('scenario'))}</td><td>{_f(e.get('payload_g'))}</td>"
            f"<td class=l>{_f(e.get('controller'))}</td><td>{_f(e.get('trial_index'))}</td>"
            f"<td class=l>{r.status}</td><td class={'ok' if ok else 'bad'}>{_f(ok)}</td>"
            f"<td>{_f(e.get('peak_pitch_deg'), 1)}</td><td>{_f(e.get('recovery_s'))}</td>"
            f"<td>{_f(e.get('pwm_loaded_increase_pct'), 1)}</td>"
            f"<td>{_f(e.get('path_error_mean_cm'))}</td><td>{_f(e.get('notes'))}</td></tr>"
        )
    table = (
        "<table id=trials><tr>"
        + head("file", "trial")
        + head("scenario", "scenario")
        + head("payload_g", "payload g")
        + head("controller", "controller")
        + "<th>#</th>"
        + head("status", "status")
        + head("success", "success")
        + head("peak", "peak °")
        + head("recovery", "recovery s")
        + "<th>PWM inc %</th><th>path err cm</th><th class=l>notes</th></tr>"
        + "".join(body)
        + "</table>"
    )
    return (
        f"<h1>Trials</h1><p id=count>{len(rows)} of {len(all_rows)} trial files</p>" + form + table
    )


def trial_detail(
    p: Path, rel: str, cache: TrialCache, plots: bool = False
) -> tuple[dict[str, Any], dict[str, Any]]:
    row = next((r for r in cache.rows() if r.rel == rel), None)
    out: dict[str, Any] = {
        "file": rel,
        "status": row.status if row else "broken",
        "error": row.error if row else None,
        "trial": row.entry if row else None,
    }
    extra: dict[str, Any] = {}
    try:
        trial = load_trial(p)
    except TrialLoadError as e:
        out["status"], out["error"] = "broken", str(e)
        return out, extra
    out["metadata"] = trial.metadata
    out["camera_frames"] = trial.camera_frames
    tel = trial.telemetry
    out["duration_s"] = float(tel["t_s"].iloc[-1]) if not tel.empty else None
    events = []
    for topic, kind_col in (
        (contract.TRIAL_EVENT.name, "kind"),
        (contract.ROBOT_EVENT.name, "code"),
    ):
        df = trial.df(topic)
        for _, r in df.iterrows():
            events.append(
                {
                    "t_s": float(r["t_s"]) if "t_s" in r else None,
                    "source": "trial" if topic == contract.TRIAL_EVENT.name else "robot",
                    "kind": str(r.get(kind_col, "")),
                    "text": str(r.get("text", "") or ""),
                    "status": r.get("status") if isinstance(r.get("status"), str) else None,
                }
            )
    events.sort(key=lambda e: e["t_s"] if e["t_s"] is not None else -1e9)
    out["events"] = events
    ls = trial.df(contract.LINK_STATS.name)
    if not ls.empty:
        last = ls.iloc[-1]
        out["link"] = {
            k: (bool(last[k]) if k == "connected" else int(last[k]))
            for k in (*contract.LINK_STATS_FIELDS, "connected", "reconnects")
            if k in ls.columns
        }
    cs = trial.df(contract.CLOCK_SYNC.name)
    if not cs.empty:
        last = cs.iloc[-1]
        out["clock"] = {
            k: float(last[k])
            for k in ("drift_ppm", "residual_ms", "robot_reboots")
            if k in cs.columns
        }
    if plots and not tel.empty:
        from analysis.plots import trial_plots

        try:
            a = analyse(trial, cache.params)
            extra["plots"] = trial_plots(trial, a, cache.params)
        except TrialLoadError:
            pass
    return out, extra


def trial_html(rel: str, d: dict[str, Any], extra: dict[str, Any]) -> str:
    name = html.escape(rel)
    q = quote(rel)
    parts = [
        f"<h1>{name}</h1>",
        f"<p>Status: <b>{html.escape(d['status'])}</b>"
        f"{' — ' + html.escape(d['error']) if d.get('error') else ''}. "
        f"<a href='/files/{q}' id=download-mcap>download MCAP</a> · "
        f"<a href='/api/trials/{q}/telemetry.csv' id=download-csv>telemetry CSV</a> · "
        f"<a href='/api/trials/{q}'>JSON</a></p>",
    ]
    e = d.get("trial")
    if e:
        meta = "".join(
            f"<tr><td class=l>{html.escape(k)}</td><td class=l>{_f(e.get(k))}</td></tr>"
            for k in contract.TRIAL_KEYS
        )
        metrics = "".join(
            f"<tr><td class=l>{html.escape(k)}</td><td>{_f(e.get(k))}</td></tr>"
            for k in ("success", "tip_over", "recovered", *METRIC_FIELDS)
        )
        warns = "".join(f"<li>{html.escape(w)}</li>" for w in e.get("warnings", []))
        parts.append(
            f"<div style='display:flex;gap:2em'><table>{meta}</table>"
            f"<table id=metrics>{metrics}</table></div>"
        )
        if warns:
            parts.append(f"<ul class=warn>{warns}</ul>")
    for key, title in (("pitch", "Pitch"), ("pwm", "PWM per wheel"), ("path", "Path")):
        svg = extra.get("plots", {}).get(key)
        if svg:
            parts.append(f"<h2>{title}</h2><div class=plot id=plot-{key}>{svg}</div>")
    if d.get("camera_frames"):
        dur = d.get("duration_s") or 0.0
        parts.append(
            f"<h2>Camera</h2><p>{d['camera_frames']} frames. Time: <input type=range id=frame-t "
            f"min=0 max={dur:.2f} step=0.1 value=0> <span id=frame-label>0.0 s</span></p>"
            f"<img id=frame src='/api/trials/{q}/frame?t=0' width=640>"
            "<script>const s=document.getElementById('frame-t');s.addEventListener('change',()=>{"
            "document.getElementById('frame-label').textContent=s.value+' s';"
            f"document.getElementById('frame').src='/api/trials/{q}/frame?t='+s.value;}});</script>"
        )
    link = d.get("link")
    if link:
        cells = "".join(
            f"<tr><td class=l>{html.escape(k)}</td><td>{_f(v)}</td></tr>"
            for k, v in {**link, **d.get("clock", {})}.items()
        )
        parts.append(f"<h2>Link health</h2><table id=link>{cells}</table>")
    ev = d.get("events") or []
    if ev:
        rows = "".join(
            f"<tr><td>{_f(x['t_s'])}</td><td class=l>{html.escape(x['source'])}</td>"
            f"<td class=l>{html.escape(x['kind'])}</td><td class=l>{html.escape(x['text'])}</td>"
            f"<td class=l>{_f(x['status'])}</td></tr>"
            for x in ev
        )
        parts.append(
            "<h2>Events</h2><table id=events><tr><th>t (s)</th><th class=l>source</th>"
            f"<th class=l>event</th><th class=l>text</th><th class=l>status</th></tr>"
            f"{rows}</table>"
        )
    return "".join(parts)


def nearest_frame(p: Path, t_s: float) -> bytes | None:
    """The JPEG of the camera frame nearest robot time `t_s` (one pass, O(1) memory)."""
    from recorder.mcapscan import scan_file

    try:
        tel = load_trial(p, {contract.TELEMETRY.name}).telemetry
    except TrialLoadError:
        return None
    if tel.empty:
        return None
    t = tel["t_s"].to_numpy(dtype=float)
    pub = tel["publish_time_ns"].to_numpy(dtype=float)
    target = float(np.interp(t_s, t, pub)) if len(t) > 1 else pub[0] + (t_s - t[0]) * 1e9
    best: list[Any] = [math.inf, None]

    def sink(_cid: int, _log: int, pub_ns: int, data: memoryview) -> None:
        d = abs(pub_ns - target)
        if d < best[0]:
            best[0], best[1] = d, bytes(data)

    scan_file(str(p), want=lambda topic: topic == contract.CAMERA_IMAGE_TOPIC, sink=sink)
    if best[1] is None:
        return None
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    msg = CompressedImage()
    msg.ParseFromString(best[1])
    return bytes(msg.data)
