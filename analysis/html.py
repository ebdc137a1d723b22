"""The self-contained HTML report page (`twip-report --html DIR`)."""

from __future__ import annotations

import html
import json
import math
from pathlib import Path
from typing import Any

from analysis.report import LEGEND, finite, remarks

_CSS = """
body{font-family:system-ui,sans-serif;margin:2em;max-width:1100px;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.5em}th,td{border:1px solid #ccc;
padding:.25em .6em;text-align:right}th{background:#f3f3f3}td.l,th.l{text-align:left}
.bad{color:#b00}.ok{color:#070}.warn{color:#8a5a00;font-size:.9em}
section.trial{border-top:1px solid #ddd;margin-top:1.5em;padding-top:.5em}
details summary{cursor:pointer}code{background:#f6f6f6;padding:0 .2em}
"""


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
            f"<td class=l>{html.escape(c['scenario'])}</td><td>{fmt(c['payload_g'])}</td>"
            f"<td class=l>{html.escape(c['controller'])}</td><td>{n}</td>"
            f"<td class=l>{len(c['excluded'])}{excl}</td>"
            f"<td>{c['successes']}/{c['n']}</td><td>{_pm(m['peak_pitch_deg'], 1)}</td>"
            f"<td>{_pm(m['recovery_s'])}</td><td>{_pm(m['recovery_from_peak_s'])}</td>"
            f"<td>{_pm(m['pwm_loaded_increase_pct'], 1)}</td>"
            f"<td>{_pm(m['pwm_asymmetry_pct'], 1)}</td><td>{_pm(m['path_error_mean_cm'])}</td>"
            "</tr>"
        )
    return (
        "<table><tr><th class=l>scenario</th><th>payload g</th><th class=l>controller</th>"
        "<th>n (/planned)</th><th class=l>excluded</th><th>success</th><th>peak pitch °</th>"
        "<th>recovery s</th><th>from peak s</th>"
        "<th>PWM increase %</th><th>PWM asymmetry %</th><th>path error cm</th></tr>"
        + "".join(rows)
        + "</table>"
    )


def comparison_table(rep: dict[str, Any]) -> str:
    if not rep["comparisons"]:
        return "<p>No (scenario, payload) has both lqr and pid trials.</p>"
    rows = "".join(
        f"<tr><td class=l>{html.escape(c['scenario'])}</td><td>{fmt(c['payload_g'])}</td>"
        f"<td>{fmt(c['lqr_mean'])}</td><td>{fmt(c['pid_mean'])}</td>"
        f"<td>{fmt(c['ratio_pid_over_lqr'])}</td><td>{fmt(c['welch_p'], 4)}</td>"
        f"<td>{c['lqr_n']} / {c['pid_n']}</td><td>{c['lqr_successes']} / {c['pid_successes']}"
        f"</td><td>{fmt(c['n_per_group_for_80pct_power'])}"
        f"{' (' + html.escape(c['power_reason']) + ')' if c['power_reason'] else ''}</td></tr>"
        for c in rep["comparisons"]
    )
    return (
        "<table><tr><th class=l>scenario</th><th>payload g</th><th>LQR recovery s</th>"
        "<th>PID recovery s</th><th>PID/LQR</th><th>Welch p</th><th>n LQR / PID</th>"
        "<th>successes LQR / PID</th><th>n per group for 80 % power</th></tr>" + rows + "</table>"
    )


def trial_section(e: dict[str, Any], plots: dict[str, str] | None, idx: int) -> str:
    name = html.escape(Path(e["file"]).name)
    ok = e.get("success")
    cls = "ok" if ok else "bad"
    head = (
        f"<section class=trial id=t{idx}><h3>{name} <span class={cls}>"
        f"{'success' if ok else 'not a success'}</span></h3>"
        f"<p>{html.escape(str(e.get('scenario')))}, {fmt(e.get('payload_g'))} g "
        f"({html.escape(str(e.get('payload_side')))}), {html.escape(str(e.get('controller')))}, "
        f"trial {fmt(e.get('trial_index'))}. Peak {fmt(e['peak_pitch_deg'], 1)}° at "
        f"{fmt(e['peak_time_s'])} s; recovery {fmt(e['recovery_s'])} s from onset, "
        f"{fmt(e['recovery_from_peak_s'])} s from the peak; telemetry "
        f"{fmt(e['telemetry_rate_hz'], 1)} Hz, {fmt(e['lost_frames'])} lost.</p>"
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
