"""Every command refuses bad values before doing any work: one line naming the option, exit 2.

No command prints a traceback on bad input, and none starts recording,
analysing or serving first (each case runs with a short timeout and checks
that nothing was written).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from .conftest import ROOT, SAMPLES

MODULES = {
    "twip-record": "recorder.cli",
    "twip-report": "analysis.cli",
    "twip-sim": "sim.cli",
    "twip-web": "web.cli",
    "twip-markers": "ccu.markers",
}
SAMPLE = str(sorted(SAMPLES.glob("2026*_speed_bump_20g_lqr_t01.mcap"))[0])

# (command, arguments, the option the message must name)
CASES: list[tuple[str, list[str], str]] = [
    ("twip-record", ["--port", "sim", "--payload-g", "-20"], "--payload-g"),
    ("twip-record", ["--port", "sim", "--payload-g", "nan"], "--payload-g"),
    ("twip-record", ["--port", "sim", "--payload-g", "inf"], "--payload-g"),
    ("twip-record", ["--port", "sim", "--trial", "-3"], "--trial"),
    ("twip-record", ["--port", "sim", "--trial", "0"], "--trial"),
    ("twip-record", ["--port", "sim", "--baud", "0"], "--baud"),
    ("twip-record", ["--port", "sim", "--duration", "-1"], "--duration"),
    ("twip-record", ["--port", "sim", "--marker-size-cm", "0"], "--marker-size-cm"),
    ("twip-record", ["--port", "sim", "--camera-height-cm", "nan"], "--camera-height-cm"),
    ("twip-record", ["--port", "sim", "--px-per-cm", "-2"], "--px-per-cm"),
    ("twip-record", ["--port", "sim", "--arena-cm", "0", "244"], "--arena-cm"),
    ("twip-record", ["--port", "sim", "--out", SAMPLE], "--out"),
    ("twip-report", [SAMPLE, "--band-deg", "-1"], "--band-deg"),
    ("twip-report", [SAMPLE, "--band-deg", "nan"], "--band-deg"),
    ("twip-report", [SAMPLE, "--jobs", "0"], "--jobs"),
    ("twip-report", [SAMPLE, "--json", "/nonexistent/d/r.json"], "--json"),
    ("twip-report", [SAMPLE, "--csv", "/nonexistent/d/r.csv"], "--csv"),
    ("twip-report", [SAMPLE, "--html", SAMPLE], "--html"),
    ("twip-markers", ["--out", SAMPLE], "--out"),
    ("twip-markers", ["--robot-cm", "-3"], "--robot-cm"),
    ("twip-markers", ["--dpi", "0"], "--dpi"),
    ("twip-web", ["--trials", "/nonexistent/trials"], "--trials"),
    ("twip-web", ["--trials", str(SAMPLES), "--port", "70000"], "--port"),
    ("twip-web", ["--trials", str(SAMPLES), "--host", "0.0.0.0"], "--token"),
    ("twip-sim", ["serve", "--payload-g", "-5"], "--payload-g"),
    ("twip-sim", ["serve", "--baud", "0"], "--baud"),
    ("twip-sim", ["serve", "--telemetry-hz", "0"], "--telemetry-hz"),
    ("twip-sim", ["serve", "--corrupt", "2"], "--corrupt"),
    ("twip-sim", ["matrix", "--trials", "0"], "--trials"),
    ("twip-sim", ["matrix", "--payloads", "ten"], "--payloads"),
]


@pytest.mark.parametrize(("cmd", "args", "option"), CASES, ids=lambda v: str(v))
def test_bad_value_is_refused_with_one_line(
    cmd: str, args: list[str], option: str, tmp_path: Path
) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("TWIP_WEB_TOKEN", None)
    r = subprocess.run(
        [sys.executable, "-m", MODULES[cmd], *args],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
        cwd=tmp_path,  # the default --out (trials/) would land here
    )
    assert r.returncode == 2, f"exit {r.returncode}: {r.stderr[-1500:]}"
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert lines and option in lines[-1], r.stderr
    assert not list(tmp_path.rglob("*.mcap")), "a trial file was written before refusing"
