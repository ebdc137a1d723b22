"""twip-report end to end: JSON shape of docs/report.md, CSV, HTML, --jobs, bad files."""

from __future__ import annotations

import csv
import json
import re
import subprocess
from pathlib import Path

from recorder import contract
from recorder.writer import TrialWriter

from .conftest import ROOT, SAMPLES, cli

TRIAL_KEYS = {
    "file",
    "scenario",
    "payload_g",
    "payload_side",
    "controller",
    "trial_index",
    "robot_id",
    "source",
    "operator",
    "notes",
    "software",
    "success",
    "tip_over",
    "onset_s",
    "peak_pitch_deg",
    "peak_pitch_signed_deg",
    "peak_time_s",
    "recovered",
    "recovery_s",
    "recovery_from_peak_s",
    "pwm_loaded_increase_pct",
    "pwm_asymmetry_pct",
    "path_error_mean_cm",
    "path_error_rms_cm",
    "path_error_max_cm",
    "telemetry_rate_hz",
    "lost_frames",
    "warnings",
    "trial_id",
    "campaign",
    "finished",
    "failure",
    "waypoints_reached",
}


def report(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*cli("twip-report"), *args], capture_output=True, text=True, env=env, timeout=180, cwd=ROOT
    )


def test_json_shape_csv_html_and_jobs(tmp_path: Path, env: dict[str, str]) -> None:
    files = sorted(str(p) for p in SAMPLES.glob("2026*.mcap"))
    r1 = report(
        [
            *files,
            "--json",
            str(tmp_path / "a.json"),
            "--csv",
            str(tmp_path / "t.csv"),
            "--html",
            str(tmp_path / "html"),
        ],
        env,
    )
    assert r1.returncode == 0, r1.stderr
    r2 = report([*files, "--jobs", "2", "--json", str(tmp_path / "b.json")], env)
    assert r2.returncode == 0, r2.stderr
    a = json.loads((tmp_path / "a.json").read_text())
    b = json.loads((tmp_path / "b.json").read_text())
    assert a == b  # --jobs changes nothing but the speed
    assert set(a) == {"parameters", "trials", "conditions", "comparisons", "errors"}
    for t in a["trials"]:
        assert set(t) == TRIAL_KEYS
        assert isinstance(t["payload_g"], int | float) and isinstance(t["trial_index"], int)
    c = a["conditions"][0]
    assert set(c) == {
        "scenario",
        "payload_g",
        "controller",
        "n",
        "planned",
        "successes",
        "excluded",
        "metrics",
    }
    assert set(c["metrics"]["recovery_s"]) == {
        "n",
        "mean",
        "std",
        "ci95_low",
        "ci95_high",
        "min",
        "max",
    }
    assert a["parameters"]["band_deg"] == 2.0 and a["parameters"]["hold_s"] == 0.5
    assert {(x["scenario"], x["payload_g"]) for x in a["comparisons"]} == {
        ("payload_pickup", 20),
        ("seesaw", 20),
        ("speed_bump", 20),
    }
    # the terminal table is shaped like the paper's: mean ± std and successes/n
    assert "speed_bump" in r1.stdout and "±" in r1.stdout and "2/2" in r1.stdout
    with open(tmp_path / "t.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(files) and rows[0]["file"] == files[0]
    page = (tmp_path / "html" / "index.html").read_text()
    assert page.count("<svg") >= 2 * len(files)
    assert "LQR vs PID" in page and "recovered" in page and "payload lift" in page


def test_parameters_change_results_and_are_echoed(tmp_path: Path, env: dict[str, str]) -> None:
    f = str(next(SAMPLES.glob("*speed_bump_20g_lqr_t01.mcap")))
    base = json.loads(report([f, "--json", "-"], env).stdout)
    wide = json.loads(report([f, "--json", "-", "--band-deg", "6"], env).stdout)
    assert wide["parameters"]["band_deg"] == 6.0
    assert wide["trials"][0]["recovery_s"] < base["trials"][0]["recovery_s"]


def test_file_without_telemetry_is_an_error_others_reported(
    tmp_path: Path, env: dict[str, str]
) -> None:
    p = tmp_path / "events_only.mcap"
    w = TrialWriter(p)
    w.metadata("trial", {"scenario": "flat"})
    w.write(contract.TRIAL_EVENT.name, {"kind": "start", "text": "x"}, 1, 1)
    w.close()
    truncated = tmp_path / "cut.mcap"
    src = next(SAMPLES.glob("*seesaw_20g_lqr_t01.mcap")).read_bytes()
    truncated.write_bytes(src[:200])  # inside the first chunk
    good = str(next(SAMPLES.glob("*seesaw_20g_lqr_t01.mcap")))
    r = report([str(p), str(truncated), good, "--json", "-"], env)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    rep = json.loads(r.stdout)
    errs = {Path(e["file"]).name: e["error"] for e in rep["errors"]}
    assert "no telemetry" in errs["events_only.mcap"]
    assert "truncated" in errs["cut.mcap"]
    assert [t["file"] for t in rep["trials"]] == [good]


def test_progress_bar_on_a_tty(env: dict[str, str]) -> None:
    import os
    import pty

    master, slave = pty.openpty()
    files = sorted(str(p) for p in SAMPLES.glob("2026*.mcap"))
    proc = subprocess.Popen(
        [*cli("twip-report"), *files, "--jobs", "2"],
        stdout=subprocess.DEVNULL,
        stderr=slave,
        env=env,
        cwd=ROOT,
    )
    os.close(slave)
    seen = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:
            break
        if not chunk:
            break
        seen += chunk
    proc.wait(timeout=60)
    os.close(master)
    assert proc.returncode == 0
    assert re.search(rb"\[#+\.*\] \d+/%d files" % len(files), seen)
