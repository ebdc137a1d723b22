"""twip-report explains every number: notes, legend, exclusions, done/planned, power,
finite JSON, embedded JSON that JSON.parse reads, validation before work, one trial once.

Everything runs through the real `twip-report` CLI on real trial files: the
sample logs, and trials simulated here by the batch simulator.
"""

from __future__ import annotations

import csv
import json
import math
import re
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from scipy import stats

from recorder import contract
from recorder.writer import TrialWriter

from .conftest import ROOT, SAMPLES, cli


def report(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*cli("twip-report"), *args], capture_output=True, text=True, env=env, timeout=300, cwd=ROOT
    )


def strict_json(text: str) -> Any:
    """json.loads that refuses NaN and Infinity, as a browser's JSON.parse does."""

    def bad(name: str) -> Any:
        raise ValueError(f"non-JSON constant {name}")

    return json.loads(text, parse_constant=bad)


def sample(pattern: str) -> str:
    return str(next(SAMPLES.glob(pattern)))


def rewrite(src: Path, dst: Path, trial: dict[str, str]) -> None:
    """Copy a trial file message by message with `trial` metadata keys added."""
    with open(src, "rb") as f:
        r = make_reader(f)
        metas = {m.name: dict(m.metadata) for m in r.iter_metadata()}
        f.seek(0)
        msgs = [(c.topic, m) for _, c, m in make_reader(f).iter_messages(log_time_order=False)]
    w = TrialWriter(dst)
    metas[contract.META_TRIAL] = {**metas.get(contract.META_TRIAL, {}), **trial}
    for name, rec in metas.items():
        w.metadata(name, rec)
    for topic, m in msgs:
        w.write(topic, json.loads(m.data), m.log_time, m.publish_time)
        w.maybe_flush(m.log_time)  # chunks on the recorder's flush interval, as recorded
    w.close()


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A campaign folder: speed_bump 20 g, lqr and pid, 3 simulated trials each, and its
    campaign.json planning 3 of each (done) and a third condition not yet run."""
    from sim.batch import matrix_specs, run_specs

    out = tmp_path_factory.mktemp("campaign")
    specs = matrix_specs(out, 3, 11, ["speed_bump"], [20.0], ["lqr", "pid"])
    run_specs(specs, jobs=1)
    conds = [
        {"scenario": "speed_bump", "payload_g": 20, "controller": c, "planned": 3}
        for c in ("lqr", "pid")
    ]
    conds.append({"scenario": "seesaw", "payload_g": 20, "controller": "lqr", "planned": 4})
    doc = {
        "version": 1,
        "name": "bump-lqr-vs-pid",
        "plan": "plan.toml",
        "order": "blocked",
        "seed": 1,
        "trials_per_condition": 3,
        "conditions": conds,
        "trials": [
            {
                "n": i + 1,
                "condition": i // 3,
                "repeat": i % 3 + 1,
                "status": "done",
                "file": s.path.name,
                "trial_id": None,
            }
            for i, s in enumerate(specs)
        ],
    }
    (out / "campaign.json").write_text(json.dumps(doc))
    return out


def test_tipped_and_unfinished_trials_are_explained_and_excluded(
    tmp_path: Path, env: dict[str, str]
) -> None:
    good = [sample("*speed_bump_20g_lqr_t01.mcap"), sample("*speed_bump_20g_lqr_t02.mcap")]
    unfinished = sample("unfinished_speed_bump_20g_lqr.mcap")
    tipped = sample("*speed_bump_35g_pid_t01.mcap")
    out = ["--json", str(tmp_path / "r.json"), "--csv", str(tmp_path / "t.csv")]
    r = report([*good, unfinished, tipped, *out, "--html", str(tmp_path / "h")], env)
    assert r.returncode == 0, r.stderr
    lines = {
        ln.split()[0]: ln for ln in r.stdout.splitlines() if ln.endswith(".mcap") or ".mcap " in ln
    }
    # the per-trial notes say why: tipped (with its time), unfinished, censored
    assert re.search(r"tipped over at \d+\.\d\d s", lines[Path(tipped).name])
    assert "unfinished file" in lines[Path(unfinished).name]
    assert "recovery censored" in lines[Path(unfinished).name]
    # a legend: units, ± = SD, n, and the exclusion rule
    flat = " ".join(r.stdout.split())
    assert "mean ± SD (sample standard deviation) over n trials" in flat
    assert "Tipped or failed trials are left out of the pitch and recovery statistics" in flat
    assert f"excluded: {Path(tipped).name}: tipped over at" in r.stdout
    rep = strict_json((tmp_path / "r.json").read_text())
    by = {(c["scenario"], c["payload_g"], c["controller"]): c for c in rep["conditions"]}
    lqr = by[("speed_bump", 20, "lqr")]
    assert lqr["n"] == 3 and lqr["planned"] is None
    assert lqr["excluded"] == [{"file": unfinished, "reason": "unfinished file"}]
    # the unfinished trial has a peak, but it is not averaged in; the peak stats are the two good
    peaks = [t["peak_pitch_deg"] for t in rep["trials"] if t["file"] in good]
    assert lqr["metrics"]["peak_pitch_deg"]["n"] == 2
    assert lqr["metrics"]["peak_pitch_deg"]["mean"] == pytest.approx(sum(peaks) / 2)
    assert lqr["metrics"]["telemetry_rate_hz"]["n"] == 3  # link figures keep every trial
    pid35 = by[("speed_bump", 35, "pid")]
    (x,) = pid35["excluded"]
    assert x["file"] == tipped and x["reason"].startswith("tipped over at")
    assert pid35["metrics"]["peak_pitch_deg"]["n"] == 0
    assert pid35["metrics"]["peak_pitch_deg"]["mean"] is None
    t = next(t for t in rep["trials"] if t["file"] == tipped)
    assert t["tip_over"] is True and t["success"] is False and t["failure"] == x["reason"]
    with open(tmp_path / "t.csv") as f:
        rows = {row["file"]: row for row in csv.DictReader(f)}
    assert rows[tipped]["excluded"].startswith("tipped over at")
    assert rows[unfinished]["excluded"] == "unfinished file"
    assert rows[good[0]]["excluded"] == "" and rows[good[0]]["pwm_asymmetry_pct"] == ""
    page = (tmp_path / "h" / "index.html").read_text()
    assert "unfinished file" in page and "mean ± SD" in page and "tipped over at" in page


def test_campaign_folder_done_planned_and_power(campaign: Path, env: dict[str, str]) -> None:
    r = report([str(campaign), "--json", "-"], env)
    assert r.returncode == 0, r.stderr
    rep = strict_json(r.stdout)
    by = {(c["scenario"], c["controller"]): c for c in rep["conditions"]}
    assert set(by) == {("speed_bump", "lqr"), ("speed_bump", "pid")}
    for c in by.values():
        assert c["n"] == c["planned"] == 3
    assert "n/planned" in r.stderr and "3/3" in r.stderr
    (cmp,) = rep["comparisons"]
    lq = [t["recovery_s"] for t in rep["trials"] if t["controller"] == "lqr"]
    pd_ = [t["recovery_s"] for t in rep["trials"] if t["controller"] == "pid"]
    assert None not in lq + pd_
    # Cohen's d from the means and the pooled SD, recomputed here
    m1, m2 = sum(lq) / 3, sum(pd_) / 3
    v1 = sum((x - m1) ** 2 for x in lq) / 2
    v2 = sum((x - m2) ** 2 for x in pd_) / 2
    d = abs(m1 - m2) / math.sqrt((v1 + v2) / 2)
    assert cmp["cohens_d"] == pytest.approx(d)
    n = cmp["n_per_group_for_80pct_power"]
    assert isinstance(n, int) and n >= 2 and cmp["power_reason"] is None

    def power(k: int) -> float:  # two-sided two-sample t-test, equal n, noncentral t
        tc = stats.t.ppf(0.975, 2 * k - 2)
        nc = d * math.sqrt(k / 2)
        return float(stats.nct.sf(tc, 2 * k - 2, nc) + stats.nct.cdf(-tc, 2 * k - 2, nc))

    assert power(n) >= 0.8 and (n == 2 or power(n - 1) < 0.8)


def test_power_is_null_with_a_reason_for_one_trial_per_group(env: dict[str, str]) -> None:
    files = [sample("*speed_bump_20g_lqr_t01.mcap"), sample("*speed_bump_20g_pid_t01.mcap")]
    rep = strict_json(report([*files, "--json", "-"], env).stdout)
    (cmp,) = rep["comparisons"]
    assert cmp["n_per_group_for_80pct_power"] is None
    assert "fewer than 2" in cmp["power_reason"]


def test_one_trial_counted_once_recovered_copy_wins(
    small_trial: Path, tmp_path: Path, env: dict[str, str]
) -> None:
    d = tmp_path / "trials"
    d.mkdir()
    tid = {"trial_id": "0b9d3c1e-59a2-4c5e-9d7e-6f2b1c0a7e11"}
    rewrite(small_trial, d / "x.recovered.mcap", tid)
    rewrite(small_trial, d / "x.mcap", tid)
    data = (d / "x.mcap").read_bytes()
    (d / "x.mcap").write_bytes(data[: int(len(data) * 0.8)])  # a killed recorder's copy
    tid2 = {"trial_id": "5d1f2a3b-0c4d-4e5f-8a6b-7c8d9e0f1a2b"}
    rewrite(small_trial, d / "b_intact.mcap", tid2)
    rewrite(small_trial, d / "a_damaged.mcap", tid2)  # sorts first, finished, but damaged
    with open(d / "a_damaged.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) >= 3
    mid = summary.chunk_indexes[len(summary.chunk_indexes) // 2]
    buf = bytearray((d / "a_damaged.mcap").read_bytes())
    buf[mid.chunk_start_offset + mid.chunk_length // 2] ^= 0xFF  # the reader skips that chunk
    (d / "a_damaged.mcap").write_bytes(bytes(buf))
    rewrite(small_trial, d / "other.mcap", {"trial_id": ""})  # no trial_id: its own trial
    shutil.copy(small_trial, d / "plain.mcap")
    r = report([str(d), "--json", "-"], env)
    rep = strict_json(r.stdout)
    files = sorted(Path(t["file"]).name for t in rep["trials"])
    assert files == ["b_intact.mcap", "other.mcap", "plain.mcap", "x.recovered.mcap"], r.stderr
    kept = next(t for t in rep["trials"] if t["file"].endswith("x.recovered.mcap"))
    assert f"also in {d / 'x.mcap'} (unfinished copy), not counted twice" in kept["warnings"]
    intact = next(t for t in rep["trials"] if t["file"].endswith("b_intact.mcap"))
    assert f"also in {d / 'a_damaged.mcap'} (copy), not counted twice" in intact["warnings"]
    alone = strict_json(report([str(d / "a_damaged.mcap"), "--json", "-"], env).stdout)
    assert any("damaged" in w for w in alone["trials"][0]["warnings"])  # it was damaged
    assert kept["trial_id"] == tid["trial_id"]
    assert rep["conditions"][0]["n"] == 4


def test_nan_and_overflow_never_reach_json_and_a_bad_file_costs_nothing(
    tmp_path: Path, env: dict[str, str]
) -> None:
    bad = tmp_path / "huge.mcap"
    w = TrialWriter(bad)
    w.metadata("trial", {"scenario": "speed_bump", "payload_g": "20", "controller": "lqr"})
    for i in range(200):
        tel = {"t_ms": i * 40, "seq": i % 256, "pitch_deg": 1e308 if i > 100 else -1e308}
        tel.update(pwm_left=0, pwm_right=0, t_robot_ms=i * 40)
        w.write(contract.TELEMETRY.name, tel, 10**18 + i * 40_000_000, 10**18 + i * 40_000_000)
    w.close()
    types = tmp_path / "types.mcap"
    w = TrialWriter(types)
    w.metadata("trial", {"scenario": "seesaw", "payload_g": "x"})
    for i in range(50):
        tel = {"t_ms": i * 40, "seq": i, "pitch_deg": "level", "pwm_left": [1], "pwm_right": None}
        w.write(contract.TELEMETRY.name, tel, 10**18 + i * 40_000_000, 10**18 + i * 40_000_000)
    w.close()
    good = sample("*speed_bump_20g_lqr_t01.mcap")
    out = tmp_path / "r.json"
    r = report(
        [str(bad), str(types), good, "--json", str(out), "--csv", str(tmp_path / "c.csv")], env
    )
    assert r.returncode in (0, 1) and "Traceback" not in r.stderr, r.stderr
    text = out.read_text()
    assert "NaN" not in text and "Infinity" not in text
    rep = strict_json(text)
    named = {Path(t["file"]).name for t in rep["trials"]} | {
        Path(e["file"]).name for e in rep["errors"]
    }
    assert named == {"huge.mcap", "types.mcap", Path(good).name}
    assert any(t["file"] == good and t["recovery_s"] for t in rep["trials"])
    for e in rep["errors"]:
        assert e["error"]
    assert "nan" not in (tmp_path / "c.csv").read_text().lower().replace("nan_", "")


def test_html_embeds_json_that_json_parse_reads(tmp_path: Path, env: dict[str, str]) -> None:
    hostile = "</script><script>alert(1)</script> & <b>bold</b> \"quoted\" 'single'"
    f = tmp_path / "hostile.mcap"
    rewrite(Path(sample("*seesaw_20g_lqr_t01.mcap")), f, {"notes": hostile})
    r = report([str(f), "--html", str(tmp_path / "h")], env)
    assert r.returncode == 0, r.stderr
    page = (tmp_path / "h" / "index.html").read_text()
    m = re.search(r'<script type="application/json" id="report">(.*?)</script>', page, re.S)
    assert m is not None
    raw = m.group(1)
    assert "<" not in raw and ">" not in raw and "&" not in raw  # nothing HTML can act on
    assert "&quot;" not in raw and "&lt;" not in raw  # and no HTML entities in the JSON
    rep = strict_json(raw)
    assert rep["trials"][0]["notes"] == hostile
    assert page.count("<script") == 1  # the hostile text never became a script


BAD_OPTIONS = [
    (["--band-deg", "-1"], "--band-deg"),
    (["--band-deg", "0"], "--band-deg"),
    (["--window-s", "0"], "--window-s"),
    (["--hold-s", "nan"], "--hold-s"),
    (["--tip-deg", "inf"], "--tip-deg"),
    (["--onset-threshold-deg", "-inf"], "--onset-threshold-deg"),
    (["--band-frac", "-0.1"], "--band-frac"),
    (["--pwm-before-to-s", "3"], "--pwm-before-from-s"),
    (["--jobs", "0"], "--jobs"),
    (["--json", "/nonexistent/d/r.json"], "--json"),
    (["--csv", "/nonexistent/d/t.csv"], "--csv"),
]


@pytest.mark.parametrize(("args", "option"), BAD_OPTIONS)
def test_bad_options_refused_before_any_work(
    args: list[str], option: str, env: dict[str, str]
) -> None:
    files = sorted(str(p) for p in SAMPLES.glob("2026*.mcap"))
    t0 = time.perf_counter()
    r = report([*files, *args], env)
    assert r.returncode == 2, (args, r.stdout, r.stderr)
    assert r.stdout == ""  # nothing analysed, no table
    (line,) = r.stderr.splitlines()
    assert option in line and "Traceback" not in line
    assert time.perf_counter() - t0 < 60


def test_output_paths_that_are_files_or_folders_are_refused(
    tmp_path: Path, env: dict[str, str]
) -> None:
    afile = tmp_path / "page"
    afile.write_text("x")
    f = sample("*seesaw_20g_lqr_t01.mcap")
    cases = [
        (["--html", str(afile)], "--html"),
        (["--html", str(afile / "sub")], "--html"),
        (["--json", str(tmp_path)], "--json"),
        (["--csv", str(afile / "t.csv")], "--csv"),
    ]
    for args, option in cases:
        r = report([f, *args], env)
        assert r.returncode == 2 and r.stdout == "", (args, r.stderr)
        (line,) = r.stderr.splitlines()
        assert option in line and str(afile if "sub" in str(args) else args[1]) in line


def test_metrics_fit_the_scenario(tmp_path: Path, env: dict[str, str]) -> None:
    from sim.batch import matrix_specs, run_specs

    (spec,) = matrix_specs(tmp_path / "sim", 1, 5, ["flat"], [0.0], ["lqr"])
    run_specs([spec], jobs=1)
    nav, free = tmp_path / "nav.mcap", tmp_path / "free.mcap"
    # copies of one trial relabelled: each its own trial_id, or they would count once
    rewrite(spec.path, nav, {"scenario": "navigation", "trial_id": "nav"})
    rewrite(spec.path, free, {"scenario": "pushed by hand", "trial_id": "free"})
    pickup = sample("*payload_pickup_20g_pid_t01.mcap")
    r = report([str(spec.path), str(nav), str(free), pickup, "--json", "-"], env)
    assert r.returncode == 0, r.stderr
    rows = {Path(t["file"]).name: t for t in strict_json(r.stdout)["trials"]}
    flat, n, fr, pk = (
        rows[x] for x in (spec.path.name, "nav.mcap", "free.mcap", Path(pickup).name)
    )
    # flat and navigation: no disturbance, so no driving-start "onset"
    for t in (flat, n):
        assert t["onset_s"] is None and t["peak_pitch_deg"] is None
        assert not any("detected from pitch" in w for w in t["warnings"])
    assert any("no disturbance in a flat trial" in w for w in flat["warnings"])
    assert n["waypoints_reached"] == 0 and flat["waypoints_reached"] is None
    assert n["success"] is False and n["failure"] == "reached 0 of 0 waypoints"
    # free text: the detected onset, and a warning saying so
    assert fr["onset_s"] is not None
    assert any("has no metric profile" in w for w in fr["warnings"])
    # payload_pickup: pitch around the lift (not the braking at ~1 s); the PID's stopping
    # swing reaches into the "before" window, so its PWM figures are null with the reason
    with open(pickup, "rb") as f:
        lift = [
            m
            for _, c, m in make_reader(f).iter_messages(topics=[contract.TRIAL_EVENT.name])
            if json.loads(m.data)["kind"] == "payload_lift"
        ]
    assert len(lift) == 1 and pk["onset_s"] > 3.5
    assert pk["pwm_loaded_increase_pct"] is None and pk["pwm_asymmetry_pct"] is None
    assert any("overlaps the stop transient" in w for w in pk["warnings"])
    assert "PWM null: robot not at rest" in r.stderr
