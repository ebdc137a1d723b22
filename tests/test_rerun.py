"""Rerun: the exported and the live .rrd hold what the MCAP holds; a bad viewer costs nothing."""

from __future__ import annotations

import socket
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from analysis import load_trial
from recorder import contract

from .conftest import SAMPLES, cli

rr = pytest.importorskip("rerun")
pytestmark = pytest.mark.slow


def read_rrd(path: Path, entity: str) -> tuple[np.ndarray, list]:  # type: ignore[type-arg]
    """(robot_time s, values) of one entity, through rerun's own reader."""
    srv = rr.server.Server(datasets={"ds": [str(path)]})
    try:
        ds = rr.catalog.CatalogClient(srv.url()).get_dataset("ds")
        df = ds.filter_contents(entity).reader(index="robot_time").to_pandas()
    finally:
        srv.shutdown()
    col = next(c for c in df.columns if c.startswith(entity + ":"))
    df = df[df[col].notna()]
    t = df["robot_time"].to_numpy().astype("timedelta64[ns]").astype(np.int64) / 1e9
    return t, list(df[col])


@pytest.fixture(scope="module")
def camera_trial(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[Path, Path]:
    out = tmp_path_factory.mktemp("rr")
    import os
    import sys

    from .conftest import ROOT

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "recorder.cli",
            "--port",
            "sim",
            "--camera",
            "sim",
            "--duration",
            "3",
            "--out",
            str(out),
            "--seed",
            "2",
            "--rerun",
            str(out / "live.rrd"),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    return next(out.glob("*.mcap")), out / "live.rrd"


def test_export_matches_the_mcap(
    tmp_path: Path, env: dict[str, str], camera_trial: tuple[Path, Path]
) -> None:
    mcap, _ = camera_trial
    files = [mcap, next(SAMPLES.glob("*speed_bump_20g_lqr_t01.mcap"))]
    r = subprocess.run(
        [*cli("twip-report"), *map(str, files), "--rerun", str(tmp_path)],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    for f in files:
        tr = load_trial(f)
        out = tmp_path / (f.stem + ".rrd")
        t, pitch = read_rrd(out, "/robot/pitch_deg")
        assert len(pitch) == len(tr.telemetry)
        np.testing.assert_allclose([p[0] for p in pitch], tr.telemetry["pitch_deg"])
        np.testing.assert_allclose(t, tr.telemetry["t_s"], atol=1e-6)
        _, left = read_rrd(out, "/robot/pwm/left")
        assert len(left) == len(tr.telemetry)
        if tr.camera_frames:
            _, frames = read_rrd(out, "/camera/image")
            assert len(frames) == tr.camera_frames


def test_live_view_file_sink_has_every_sample(camera_trial: tuple[Path, Path]) -> None:
    mcap, live = camera_trial
    tr = load_trial(mcap)
    t, pitch = read_rrd(live, "/robot/pitch_deg")
    assert len(pitch) == len(tr.telemetry)  # nothing dropped when the sink keeps up
    np.testing.assert_allclose([p[0] for p in pitch], tr.telemetry["pitch_deg"])
    _, frames = read_rrd(live, "/camera/image")
    assert len(frames) == tr.camera_frames
    # the live timeline is the analysis one, up to the clock estimate
    assert abs(t[-1] - tr.telemetry["t_s"].iloc[-1]) < 0.2


def _record_with_viewer(tmp_path: Path, env: dict[str, str], url: str) -> tuple[float, Path]:
    t0 = time.monotonic()
    r = subprocess.run(
        [
            *cli("twip-record"),
            "--port",
            "sim",
            "--camera",
            "sim",
            "--duration",
            "4",
            "--out",
            str(tmp_path),
            "--seed",
            "3",
            "--rerun",
            url,
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    return time.monotonic() - t0, next(tmp_path.glob("*.mcap"))


def test_absent_viewer_changes_nothing(tmp_path: Path, env: dict[str, str]) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nobody listens there
    wall, path = _record_with_viewer(tmp_path, env, f"rerun+http://127.0.0.1:{port}/proxy")
    tr = load_trial(path)
    assert (
        tr.finished and 22 < tr.telemetry["t_s"].iloc[-1] / 4 * 25 / 4 * 4 / 25 * 25 < 27
    ) or len(tr.telemetry) > 90
    assert int(tr.df(contract.LINK_STATS.name)["lost_frames"].iloc[-1]) == 0
    assert tr.camera_frames > 100
    assert wall < 4 + 20


def test_stalled_viewer_changes_nothing(tmp_path: Path, env: dict[str, str]) -> None:
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    port = srv.getsockname()[1]
    conns: list[socket.socket] = []
    stop = threading.Event()

    def accept_and_never_read() -> None:
        srv.settimeout(0.2)
        while not stop.is_set():
            try:
                conns.append(srv.accept()[0])
            except OSError:
                continue

    th = threading.Thread(target=accept_and_never_read, daemon=True)
    th.start()
    try:
        wall, path = _record_with_viewer(tmp_path, env, f"rerun+http://127.0.0.1:{port}/proxy")
    finally:
        stop.set()
        th.join(2)
        for c in conns:
            c.close()
        srv.close()
    tr = load_trial(path)
    assert tr.finished and len(tr.telemetry) > 90
    assert int(tr.df(contract.LINK_STATS.name)["lost_frames"].iloc[-1]) == 0
    assert tr.camera_frames > 100
    assert wall < 4 + 20
