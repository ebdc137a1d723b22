"""Bad input at the command line: one clear line, the right exit code, never a traceback."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from .conftest import ROOT, cli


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


BAD_RECORD_OPTIONS = [
    (["--payload-g", "-20"], "--payload-g"),
    (["--payload-g", "nan"], "--payload-g"),
    (["--payload-g", "inf"], "--payload-g"),
    (["--trial", "-3"], "--trial"),
    (["--trial", "0"], "--trial"),
    (["--baud", "0"], "--baud"),
    (["--baud", "fast"], "--baud"),
    (["--duration", "0"], "--duration"),
    (["--duration", "nan"], "--duration"),
    (["--marker-size-cm", "0"], "--marker-size-cm"),
    (["--arena-cm", "0", "244"], "--arena-cm"),
    (["--arena-cm", "244", "-1"], "--arena-cm"),
    (["--camera-height-cm", "inf"], "--camera-height-cm"),
    (["--px-per-cm", "-1"], "--px-per-cm"),
    (["--marker-height-cm", "nan"], "--marker-height-cm"),
    (["--robot-marker-id", "77"], "--robot-marker-id"),
    (["--seed", "-1"], "--seed"),
    (["--payload-side", "middle"], "--payload-side"),
    (["--file", "/nonexistent/dir/x.mcap"], "--file"),
    (["--mission", "/nonexistent/m.toml", "--camera", "sim"], "/nonexistent/m.toml"),
    (["--mission", "docs/missions/navigation.toml"], "--mission"),
    (["--format", "csv", "--columns", "t_ms,bogus"], "--columns"),
]


@pytest.mark.parametrize(("args", "names"), BAD_RECORD_OPTIONS)
def test_record_refuses_bad_values_before_recording(
    tmp_path: Path, env: dict[str, str], args: list[str], names: str
) -> None:
    """--port sim would record at once: nothing is written, so the check came first."""
    out = tmp_path / "out"
    r = subprocess.run(
        [*cli("twip-record"), "--port", "sim", "--out", str(out), "--duration", "1", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
        cwd=ROOT,
    )
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and names in lines[0] and "Traceback" not in r.stderr, r.stderr
    assert not out.exists()


def test_record_refuses_an_out_that_is_a_file_or_under_one(
    tmp_path: Path, env: dict[str, str]
) -> None:
    f = tmp_path / "afile"
    f.write_text("x")
    for out in (f, f / "sub"):
        r = run([*cli("twip-record"), "--port", "sim", "--out", str(out)], env)
        assert r.returncode == 2
        assert r.stderr.strip().splitlines() == [r.stderr.strip()]
        assert f"--out {out}" in r.stderr and "is a file" in r.stderr
    assert f.read_text() == "x"


def test_zero_telemetry_is_not_ok_exit_1_with_a_hint(tmp_path: Path, env: dict[str, str]) -> None:
    r = run(
        [*cli("twip-record"), "--port", "loop://", "--duration", "1", "--out", str(tmp_path)], env
    )
    assert r.returncode == 1, r.stderr
    assert "[ok]" not in r.stderr and "Traceback" not in r.stderr
    assert "no telemetry received from loop://" in r.stderr
    assert "--baud (9600)" in r.stderr and "--format (twip)" in r.stderr


def test_contradicting_labels_are_warned_in_stderr_and_in_the_file(
    tmp_path: Path, env: dict[str, str]
) -> None:
    r = run(
        [
            *cli("twip-record"),
            "--port",
            "sim",
            "--scenario",
            "navigation",
            "--duration",
            "1.5",
            "--quiet",
            "--out",
            str(tmp_path),
        ],
        env,
    )
    assert r.returncode == 0, r.stderr
    assert "twip-record: warning: --scenario navigation without a mission" in r.stderr
    (path,) = tmp_path.glob("*.mcap")
    with path.open("rb") as f:
        notes = [
            json.loads(m.data)["text"]
            for _, ch, m in make_reader(f).iter_messages(topics=["/trial/event"])
            if json.loads(m.data)["kind"] == "note"
        ]
    assert any(n.startswith("label warning: --scenario navigation") for n in notes), notes


def test_a_lifting_mission_on_a_0g_trial_is_a_label_warning() -> None:
    from recorder.mission import NAVIGATION
    from recorder.session import RecordOptions, label_warnings

    (w,) = label_warnings(RecordOptions(port="sim", scenario="navigation"), NAVIGATION)
    assert w.startswith("--payload-g is 0 but mission 'navigation' has a grip/lift action")
    assert (
        label_warnings(RecordOptions(port="sim", scenario="navigation", payload_g=20), NAVIGATION)
        == []
    )
    assert label_warnings(RecordOptions(port="sim", scenario="flat"), None) == []


def markers(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return run([sys.executable, "-m", "ccu.markers", *args], env)


def test_markers_refuse_bad_values_in_one_line(tmp_path: Path, env: dict[str, str]) -> None:
    f = tmp_path / "afile"
    f.write_text("x")
    cases = [
        (["--out", str(f)], f"--out {f}: is a file"),
        (["--out", str(f / "sub")], "is a file"),
        (["--out", str(tmp_path / "m"), "--robot-cm", "-3"], "--robot-cm"),
        (["--out", str(tmp_path / "m"), "--corner-cm", "nan"], "--corner-cm"),
        (["--out", str(tmp_path / "m"), "--dpi", "0"], "--dpi"),
        (["--out", str(tmp_path / "m"), "--dpi", "many"], "--dpi"),
    ]
    for args, names in cases:
        r = markers(args, env)
        assert r.returncode == 2, (args, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and names in lines[0] and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "m").exists() and f.read_text() == "x"
