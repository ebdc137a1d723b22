"""Bad input at the command line: one clear line, the right exit code, never a traceback."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

from .conftest import cli


def run(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(args, capture_output=True, text=True, env=env, timeout=60)


def test_record_missing_port_is_one_line_exit_2(tmp_path: Path, env: dict[str, str]) -> None:
    r = run([*cli("twip-record"), "--port", "/dev/does-not-exist", "--out", str(tmp_path)], env)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "/dev/does-not-exist" in lines[0] and "No such file" in lines[0]
    assert not list(tmp_path.glob("*.mcap"))


def test_record_bad_url_is_one_line_exit_2(tmp_path: Path, env: dict[str, str]) -> None:
    r = run([*cli("twip-record"), "--port", "socket://127.0.0.1:1", "--out", str(tmp_path)], env)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and "socket://127.0.0.1:1" in r.stderr


def test_report_bad_files_are_named_and_others_still_reported(
    tmp_path: Path, env: dict[str, str], small_trial: Path
) -> None:
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    text = tmp_path / "notes.mcap"
    text.write_text("this is not a trial\n")
    missing = tmp_path / "missing.mcap"
    r = run(
        [*cli("twip-report"), str(small_trial), str(empty), str(text), str(missing), "--json", "-"],
        env,
    )
    assert r.returncode == 1
    assert "Traceback" not in r.stderr
    rep = json.loads(r.stdout)
    assert [t["file"] for t in rep["trials"]] == [str(small_trial)]
    errs = {Path(e["file"]).name: e["error"] for e in rep["errors"]}
    assert "empty" in errs["empty.mcap"]
    assert "not an MCAP" in errs["notes.mcap"]
    assert "No such file" in errs["missing.mcap"]


def test_report_usage_error_exit_2(env: dict[str, str]) -> None:
    r = run([*cli("twip-report"), "--band-deg", "wide", "x.mcap"], env)
    assert r.returncode == 2 and "Traceback" not in r.stderr
