"""The self-contained HTML report page (`twip-report --html DIR`)."""

from __future__ import annotations

import html
import json
import math
from pathlib import Path
from typing import Any

from analysis.labels import CONDITION_METRICS, label, outcome, show
from analysis.report import LEGEND, finite, remarks

_CSS = """
body{font-family:system-ui,sans-serif;margin:2em;max-width:1300px;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.5em;font-size:.92em}th,td{border:1px solid #ccc;
padding:.25em .5em;text-align:right;vertical-align:bottom}td .warn{overflow-wrap:anywhere}
th{background:#f3f3f3}td.l,th.l{text-align:left}
.bad{color:#b00}.ok{color:#070}.warn{color:#8a5a00;font-size:.9em}svg{width:100%;height:auto}
section.trial{border-top:1px solid #ddd;margin-top:1.5em;padding-top:.5em}
details summary{cursor:pointer}code{background:#f6f6f6;padding:0 .2em}
"""


ONE_DECIMAL = ("peak_pitch_deg", "pwm_loaded_increase_pct", "pwm_asymmetry_pct")


def fmt(v: Any, nd: int = 2) -> str:
    """A value for an HTML cell: escaped, rounded, "-" when undefined or not applicable."""
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{nd}f}" if math.isfinite(v) else "-"
    return html.escape(str(v))


def _pm(m: dict[str, Any], nd: int = 2) -> str:
    if not m or m.get("mean") is None:
        return "-"
    s = f"{m['mean']:.{nd}f}"
    if m.get("std") is not None:
        s += f" ± {m['std']:.{nd}f}"
    return s


def embed_json(obj: Any) -> str:
    """JSON for a <script type="application/json">: strict (no NaN), with `<`, `>`, `&`
    as \\u escapes so the page cannot end the script early; JSON.parse reads it as is."""
    blob = json.dumps(finite(obj), allow_nan=False, default=str)
    return blob.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def _sv(key: str, e: dict[str, Any]) -> str:
    return html.escape(show(key, e.get(key)))


def condition_table(rep: dict[str, Any]) -> str:
    rows = []
    for c in rep["conditions"]:
        m = c["metrics"]
        n = f"{c['n']}/{c['planned']}" if c.get("planned") is not None else str(c["n"])
        excl = "".join(
            f"<br><span class=warn>{html.escape(Path(x['file']).name)}: "
            f"{html.escape(x['reason'])}</span>"
            for x in c["excluded"]
        )
        rows.append(
            "<tr>"
            f"<td class=l>{html.escape(c['scenario'])}</td>"
            f"<td>{html.escape(show('payload_g', c['payload_g']))}</td>"
            f"<td class=l>{html.escape(c['controller'])}</td><td>{n}</td>"
            f"<td class=l>{len(c['excluded'])}{excl}</td>"
            f"<td>{c['successes']}/{c['n']}</td>"
            + "".join(
                f"<td>{_pm(m[k], 1 if k in ONE_DECIMAL else 2)}</td>" for k in CONDITION_METRICS
            )
            + "</tr>"
        )
    head = "".join(
        f"<th{' class=l' if left else ''}>{html.escape(h)}</th>"
        for h, left in (
            (label("scenario"), True),
            (label("payload_g"), False),
            (label("controller"), True),
            ("Trials (/planned)", False),
            (label("excluded"), True),
            (label("successes"), False),
            *((label(k), False) for k in CONDITION_METRICS),
        )
    )
    return "<table><tr>" + head + "</tr>" + "".join(rows) + "</table>"


def comparison_table(rep: dict[str, Any]) -> str:
    if not rep["comparisons"]:
        return "<p>No (scenario, payload) has both lqr and pid trials.</p>"
    rows = "".join(
        f"<tr><td class=l>{html.escape(c['scenario'])}</td>"
        f"<td>{html.escape(show('payload_g', c['payload_g']))}</td>"
        f"<td>{fmt(c['lqr_mean'])}</td><td>{fmt(c['pid_mean'])}</td>"
        f"<td>{fmt(c['ratio_pid_over_lqr'])}</td><td>{fmt(c['welch_p'], 4)}</td>"
        f"<td>{c['lqr_n']} / {c['pid_n']}</td><td>{c['lqr_successes']} / {c['pid_successes']}"
        f"</td><td>{_sv('n_per_group_for_80pct_power', c)}"
        f"{' (' + html.escape(c['power_reason']) + ')' if c['power_reason'] else ''}</td></tr>"
        for c in rep["comparisons"]
    )
    return (
        f"<table><tr><th class=l>{label('scenario')}</th><th>{label('payload_g')}</th>"
        f"<th>{label('lqr_mean')}</th><th>{label('pid_mean')}</th><th>PID / LQR</th>"
        "<th>Welch p</th><th>Trials LQR / PID</th><th>Successes LQR / PID</th>"
        f"<th>{label('n_per_group_for_80pct_power')}</th></tr>" + rows + "</table>"
    )


def _peak_words(e: dict[str, Any]) -> str:
    """The peak in words; without one, says so (the reason is in the "Why" line)."""
    if e.get("peak_pitch_deg") is None:
        return "No peak pitch"
    at = f" at {_sv('peak_time_s', e)} s" if e.get("peak_time_s") is not None else ""
    return f"Peak {_sv('peak_pitch_deg', e)}°{at}"


def _recovery_words(e: dict[str, Any]) -> str:
    if e.get("recovery_s") is None:
        return "no recovery time"
    words = f"recovery {_sv('recovery_s', e)} s from onset"
    if e.get("recovery_from_peak_s") is not None:
        words += f", {_sv('recovery_from_peak_s', e)} s from the peak"
    return words


def trial_section(e: dict[str, Any], plots: dict[str, str] | None, idx: int) -> str:
    name = html.escape(Path(e["file"]).name)
    ok = e.get("success")
    cls = "ok" if ok else "bad"
    word = "success" if ok else f"not a success: {outcome(e)}"
    head = (
        f"<section class=trial id=t{idx}><h3>{name} <span class={cls}>"
        f"{html.escape(word)}</span></h3>"
        f"<p>{html.escape(str(e.get('scenario')))}, {_sv('payload_g', e)} g "
        f"({html.escape(str(e.get('payload_side')))}), {html.escape(str(e.get('controller')))}, "
        f"trial {_sv('trial_index', e)}. {_peak_words(e)}; {_recovery_words(e)}; telemetry "
        f"{_sv('telemetry_rate_hz', e)} Hz, {_sv('lost_frames', e)} lost frames.</p>"
    )
    why = remarks(e)
    if why:
        head += f"<p class=warn>Why: {html.escape('; '.join(why))}</p>"
    notes = e.get("notes")
    if notes:
        head += f"<p>Notes: {html.escape(str(notes))}</p>"
    warns = "".join(f"<li>{html.escape(w)}</li>" for w in e.get("warnings", []))
    if warns:
        head += f"<ul class=warn>{warns}</ul>"
    body = "".join((plots or {}).values())
    return head + body + "</section>"


def render(rep: dict[str, Any], plots: dict[str, dict[str, str]], out_dir: Path) -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    params = "".join(
        f"<tr><td class=l><code>--{k.replace('_', '-')}</code></td><td>{v}</td></tr>"
        for k, v in rep["parameters"].items()
    )
    index = "".join(
        f"<li><a href='#t{i}'>{html.escape(Path(e['file']).name)}</a></li>"
        for i, e in enumerate(rep["trials"])
    )
    errors = "".join(
        f"<li><code>{html.escape(e['file'])}</code>: {html.escape(e['error'])}</li>"
        for e in rep["errors"]
    )
    sections = "".join(
        trial_section(e, plots.get(e["file"]), i) for i, e in enumerate(rep["trials"])
    )
    page = f"""<!doctype html><html><head><meta charset=utf-8>
<title>twip report: {len(rep["trials"])} trials</title><style>{_CSS}</style></head><body>
<h1>Trial report</h1>
<p>{len(rep["trials"])} trials analysed, {len(rep["errors"])} could not be.
Times are robot time in seconds from each trial's first telemetry sample.</p>
<h2>Conditions</h2><p>{html.escape(LEGEND)}</p>{condition_table(rep)}
<h2>LQR vs PID: recovery time from onset</h2>{comparison_table(rep)}
{"<h2>Files that could not be analysed</h2><ul class=bad>" + errors + "</ul>" if errors else ""}
<details><summary>Metric parameters used</summary><table>{params}</table></details>
<details><summary>Trials</summary><ul>{index}</ul></details>
<h2>Trials</h2>{sections}
<script type="application/json" id="report">{embed_json(rep)}</script>
</body></html>"""
    path = out_dir / "index.html"
    path.write_text(page)
    return path
