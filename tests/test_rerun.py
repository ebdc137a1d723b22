"""Rerun: the exported and the live .rrd hold what the MCAP holds; a bad viewer costs nothing."""

from __future__ import annotations

import json
import socket
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from analysis import Trial, load_trial
from recorder import contract

from .conftest import SAMPLES, cli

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


DURATION_S = 4.0


def assert_complete_trial(tr: Trial, duration_s: float) -> None:
    """The trial is what a recording without any viewer would be: it ran its whole set
    duration, ended normally, and holds every frame the robot sent, at the robot's rate."""
    assert tr.finished and tr.warnings == []
    end = tr.df(contract.TRIAL_EVENT.name).query("kind == 'end'")
    assert list(end["status"]) == ["ok"]
    assert list(end["text"]) == [f"duration {duration_s:g} s reached"]
    # every robot frame (telemetry, events, acks share one 8-bit sequence counter) is in
    # the file, from the boot message on: no gap anywhere (a few seconds stay below the wrap)
    seq = np.sort(
        np.concatenate(
            [
                tr.df(t.name)["seq"].to_numpy(dtype=np.int64)
                for t in (contract.TELEMETRY, contract.ROBOT_EVENT, contract.COMMAND_ACK)
                if not tr.df(t.name).empty
            ]
        )
    )
    assert len(seq) < 256 and np.array_equal(seq, np.arange(len(seq)))
    assert int(tr.df(contract.LINK_STATS.name)["lost_frames"].iloc[-1]) == 0
    # telemetry at the rate the simulated robot was set to, over the whole duration
    hz = float(json.loads(tr.metadata[contract.META_SIM]["model"])["setup"]["telemetry_hz"])
    ms = tr.telemetry["t_robot_ms"].to_numpy(dtype=np.int64)
    assert np.all(np.abs(np.diff(ms) - 1000 / hz) <= 1)  # millis() rounding, no gaps
    assert duration_s - 0.25 <= ms[-1] / 1000 <= duration_s + 1.0  # robot time since boot
    assert len(ms) >= (duration_s - 0.25) * hz
    # the overhead camera renders at 30 fps; the CCU recorded each frame it took, with
    # its markers
    # (stored as H.264, the default: a frame the encoder could not take on a busy machine
    # is tracked, not stored, and counted on /camera/stats)
    cam = tr.df(contract.CAMERA_STATS.name)
    not_stored = int(cam["dropped"].iloc[-1]) if not cam.empty else 0
    assert tr.camera_frames + not_stored > 25 * duration_s
    assert tr.camera_frames + not_stored == len(tr.df(contract.MARKERS.name))


# a viewer that made the recorder wait for it (a blocking flush, a connect retried
# forever) shows as a recording that never ends; a loaded CI machine needs a margin
HANG_S = 60.0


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
            f"{DURATION_S:g}",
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
    assert_complete_trial(load_trial(path), DURATION_S)
    assert wall < DURATION_S + HANG_S, f"the recording took {wall:.1f} s"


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
    assert_complete_trial(load_trial(path), DURATION_S)
    assert wall < DURATION_S + HANG_S, f"the recording took {wall:.1f} s"
