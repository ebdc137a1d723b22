"""The one table of labels (analysis/labels.py) and what reads it: the terminal and HTML
reports, the dashboard's rows and trial page, and the plots (wide, legends outside the
data, left and right PWM told apart)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from analysis import labels
from analysis.html import condition_table, trial_section
from analysis.loader import load_trial
from analysis.metrics import MetricParams
from analysis.plots import PWM_LINES, pitch_figure, pwm_figure, svg
from analysis.report import analyse, build_report
from analysis.terminal import render_terminal
from recorder import contract
from web import trialpage, views
from web.cache import Row

from .conftest import SAMPLES

TIPPED = "20260101-000000_flat_0g_pid_published_t01.mcap"
LIFT = "20260101-000100_payload_pickup_20g_lqr_t02.mcap"


def test_counts_are_whole_flags_words_numbers_their_decimals() -> None:
    assert labels.show("robot_reboots", 0.0) == "0"
    assert labels.show("lost_frames", 3) == "3"
    assert labels.show("reconnects", 2.0) == "2"
    assert labels.show("success", True) == "yes" and labels.show("tip_over", False) == "no"
    assert labels.show("peak_pitch_deg", 14.0312) == "14.03"
    assert labels.show("pwm_loaded_increase_pct", 33.64) == "33.6"
    assert labels.show("payload_g", 20) == "20" and labels.show("payload_g", 12.5) == "12.5"
    assert labels.show("recovery_s", None) == "-"
    assert labels.show("recovery_s", float("nan")) == "-"
    assert labels.show("notes", "a <b>") == "a <b>"  # escaping is the page's job
    assert labels.show_with_unit("peak_pitch_deg", 3.0) == "3.00 °"
    assert labels.show_with_unit("peak_pitch_deg", None) == "-"


def test_every_report_field_has_a_label_in_words() -> None:
    rep = build_report([], [], MetricParams())
    assert rep["trials"] == []
    keys = [*contract.TRIAL_KEYS, *views.ROW_FIELDS, *trialpage.METRIC_ROWS]
    keys += [*contract.LINK_STATS_FIELDS, "connected", "reconnects"]
    keys += ["drift_ppm", "residual_ms", "robot_reboots", "failure"]
    for k in keys:
        assert k in labels.FIELDS, k
        lab = labels.label(k)
        assert "_" not in lab and lab[0].isupper(), (k, lab)
    assert labels.label("pwm_loaded_increase_pct") == "PWM increase with load (%)"
    assert labels.heading("recovery_s") == "recovery s"
    # a field the table does not know still reads as words
    assert labels.label("some_new_field") == "Some new field"
    assert labels.event_words("payload_lift") == "payload lifted"
    assert labels.event_words("tip_over") == "tipped over"


def _entry(name: str) -> dict[str, Any]:
    trial = load_trial(SAMPLES / name)
    return analyse(trial).as_dict()


def test_outcome_in_words() -> None:
    assert labels.outcome(_entry(LIFT)) == "success"
    assert re.fullmatch(r"tipped over at \d+\.\d\d s", labels.outcome(_entry(TIPPED)))
    assert labels.outcome({"success": False, "failure": None, "tip_over": True}) == "tipped over"
    assert labels.outcome({"success": False}) == "not a success"


def test_terminal_and_html_reports_use_the_labels() -> None:
    entries = [_entry(TIPPED), _entry(LIFT)]
    rep = build_report(entries, [], MetricParams())
    text = render_terminal(rep, per_trial=True)
    head = text.splitlines()[0].split()
    assert head[:3] == ["trial", "ok", "peak"]
    assert "PWM inc %" in text.splitlines()[0]
    lines = {ln.split()[0]: ln for ln in text.splitlines() if ".mcap" in ln}
    assert re.search(r"\s0\s+tipped over at", lines[TIPPED])  # lost frames: 0, not 0.00
    html = condition_table(rep)
    assert "<th>Peak pitch (°)</th>" in html and "PWM increase with load (%)" in html
    sec = trial_section(entries[0], None, 0)
    assert "not a success: tipped over at" in sec and "0 lost frames" in sec
    # no disturbance measured: said in words, never "Peak -° at - s"
    assert "-°" not in sec and " - s" not in sec
    assert "No peak pitch" in sec and "no recovery time" in sec
    lift = trial_section(entries[1], None, 1)
    assert re.search(r"Peak \d+\.\d+° at \d+\.\d+ s; recovery \d+\.\d+ s from onset", lift)


@dataclass(frozen=True)
class _LiveRow(Row):
    live: bool = True


def _row(name: str, live: bool = False) -> Row:
    e = _entry(name)
    cls = _LiveRow if live else Row
    return cls(rel=name, size=1, mtime_ns=1, entry=e, error=None, finished=not live)


def test_trials_row_links_live_trials_and_says_why_not_a_success() -> None:
    r = views.table_row(_row(TIPPED))
    assert r["link"] == f"/trial/{TIPPED}" and r["live"] is False
    assert r["outcome"].startswith("tipped over at")
    live = views.table_row(_row(LIFT, live=True))
    assert live["live"] is True and live["link"] == f"/live/{LIFT}"
    cols = [c["label"] for c in views.columns(views.TrialQuery())]
    assert "Payload (g)" in cols and "Peak pitch (°)" in cols
    assert all("_" not in c for c in cols)
    sel = views.selects([_row(LIFT)], views.TrialQuery())
    assert [s["label"] for s in sel][:2] == ["Scenario", "Payload (g)"]


def test_trial_page_rows_carry_labels_and_events_read_as_words() -> None:
    e = _entry(TIPPED)
    d = {
        "status": "finished",
        "trial": e,
        "camera_frames": 0,
        "link": {"lost_frames": 0, "connected": True},
        "clock": {"robot_reboots": 0.0},
        "events": [
            {"t_s": 0.45, "source": "trial", "kind": "tip_over", "text": "", "status": None}
        ],
    }
    page = trialpage.trial_page(TIPPED, d, {})
    assert page["success"] is False and page["outcome"].startswith("tipped over at")
    assert ("robot_reboots", "Robot reboots", 0.0) in page["link"]
    assert page["events"][0]["kind"] == "tipped over"
    assert ("tip_over", "Tipped over", True) in page["metrics"]


def _overlaps(a: Any, b: Any) -> bool:
    return bool(a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1)


@pytest.mark.parametrize("name", [TIPPED, LIFT])
def test_plots_legends_sit_outside_the_data(name: str) -> None:
    trial = load_trial(SAMPLES / name)
    a = analyse(trial)
    for fig in (pitch_figure(trial, a, MetricParams()), pwm_figure(trial, a, MetricParams())):
        fig.draw_without_rendering()
        (ax,) = fig.axes
        leg = ax.get_legend()
        assert leg is not None
        assert not _overlaps(leg.get_window_extent(), ax.get_window_extent())
    if name == TIPPED:
        assert (
            pitch_figure(trial, a, MetricParams())
            .axes[0]
            .get_title(loc="left")
            .startswith("not a success: tipped over at")
        )


def test_pwm_left_and_right_are_told_apart_and_the_svg_is_page_wide() -> None:
    trial = load_trial(SAMPLES / LIFT)
    a = analyse(trial)
    fig = pwm_figure(trial, a, MetricParams())
    lines = {ln.get_label(): ln for ln in fig.axes[0].get_lines()}
    left, right = lines["PWM left"], lines["PWM right"]
    assert left.get_color() != right.get_color()
    assert left.get_linestyle() != right.get_linestyle()
    assert len(PWM_LINES) == 2
    s = svg(fig)
    tag = s[: s.index(">")]
    assert 'width="100%"' in tag and "viewBox=" in tag and "height=" not in tag


def test_the_api_description_explains_the_fields(tmp_path: Path) -> None:
    from web.app import create_app

    text = create_app(tmp_path).openapi()["info"]["description"]
    assert "| `pwm_loaded_increase_pct` | PWM increase with load | % | number |" in text
    assert "| `robot_reboots` | Robot reboots |  | whole number |" in text
    assert "`outcome`" not in text  # a page's column, not a JSON key


def test_the_trials_page_marks_a_live_trial_and_links_its_live_page() -> None:
    from web.templating import environment

    rows = [_row(LIFT, live=True), _row(TIPPED)]
    html = (
        environment()
        .get_template("trials.html")
        .render(
            title="x",
            **views.trials_page(rows, views.TrialQuery()),
            # as web/pages.py gives it: the indexer's status (both rows analysed)
            index={"trials": len(rows), "analysed": len(rows)},
        )
    )
    live_row = next(ln for ln in html.split("<tr") if LIFT in ln)
    assert "● live" in live_row and f"href='/live/{LIFT}'" in live_row
    tipped_row = next(ln for ln in html.split("<tr") if TIPPED in ln)
    assert "● live" not in tipped_row and f"href='/trial/{TIPPED}'" in tipped_row
    assert re.search(r"tipped over at \d+\.\d\d s</td>", tipped_row)
