"""Camera storage, both codecs: record -> twip-report -> dashboard frame -> Rerun export.

Real recordings (`twip-record --port sim --camera sim --camera-codec ...`), a real
`twip-web` under uvicorn, PyAV decoding the H.264 stream, rerun's own reader.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import Any

import av
import cv2
import numpy as np
import pytest
import rerun as rr
from foxglove_schemas_protobuf.CompressedVideo_pb2 import CompressedVideo
from google.protobuf import descriptor_pb2

from analysis import load_trial
from recorder import contract
from recorder.mcapscan import Scan, scan_file
from recorder.video import H264Encoder, VideoRecorder, is_keyframe, nal_types
from recorder.writer import TrialWriter
from sim.camera import OverheadCamera, RobotView, Scene

from .conftest import ROOT, cli

CODECS = ("jpeg", "h264")


def _frames(n: int) -> list[np.ndarray]:
    cam = OverheadCamera(scene=Scene())
    return [
        cam.render(RobotView(60 + i, 122 + 10 * math.sin(i / 9), 2.0 * i, 3 * math.sin(i)))[0]
        for i in range(n)
    ]


def _decode_all(samples: list[bytes]) -> list[Any]:
    cc = av.CodecContext.create("h264", "r")
    out = []
    for s in samples:
        out += cc.decode(av.Packet(s))
    return out + list(cc.decode(None))


# ---------------------------------------------------------------------- the encoder alone
def test_encoder_stream_is_annexb_one_frame_per_sample_keyframes_each_second() -> None:
    frames = _frames(75)  # 2.5 s at 30 fps
    enc = H264Encoder(fps=30.0)
    t0 = 1_700_000_000_000_000_000
    samples = []
    for i, f in enumerate(frames):
        got = enc.encode(f, t0 + i * 33_333_333)
        assert len(got) == 1  # no lookahead, no B-frames: each frame out as it goes in
        samples += got
    assert enc.flush() == []
    assert [s.capture_ns for s in samples] == [t0 + i * 33_333_333 for i in range(75)]
    for s in samples:
        assert s.data.startswith(b"\x00\x00\x00\x01")  # Annex B, not length-prefixed
        assert s.keyframe == is_keyframe(s.data)
    keys = [s.capture_ns for s in samples if s.keyframe]
    assert keys[0] == t0 and len(keys) >= 3
    assert max(np.diff(keys)) <= 1_000_000_000
    decoded = _decode_all([s.data for s in samples])
    assert len(decoded) == len(samples)
    kinds = {av.video.frame.PictureType(f.pict_type) for f in decoded}
    assert kinds <= {av.video.frame.PictureType.I, av.video.frame.PictureType.P}  # no B
    # the picture is the frame: close to the raw image it came from
    err = np.abs(decoded[40].to_ndarray(format="bgr24").astype(int) - frames[40]).mean()
    assert err < 4.0


def test_odd_sized_frames_and_a_size_change_start_a_new_keyframe() -> None:
    enc = H264Encoder(fps=30.0)
    a = np.full((121, 161, 3), 90, np.uint8)
    b = np.full((240, 320, 3), 200, np.uint8)
    s1 = enc.encode(a, 0) + enc.encode(a, 33_000_000)
    s2 = enc.encode(b, 66_000_000)
    assert s1[0].keyframe and not s1[1].keyframe and s2[-1].keyframe
    assert 7 in nal_types(s2[-1].data)  # a new SPS for the new size
    assert _decode_all([s.data for s in s2])[-1].width == 320


def test_an_encoder_that_falls_behind_drops_and_says_so_never_blocks(tmp_path: Path) -> None:
    w = TrialWriter(tmp_path / "t.mcap")
    told: list[str] = []
    vr = VideoRecorder(w, queue_frames=2, on_behind=told.append)
    frame = _frames(1)[0]
    results = [vr.submit(frame, 1_000 + i) for i in range(60)]  # far faster than it encodes
    vr.close()
    w.close()
    assert not all(results) and vr.dropped == results.count(False) > 0
    assert vr.encoded == results.count(True) == vr.submitted - vr.dropped
    assert len(told) == 1 and "behind" in told[0]
    st = vr.stats()
    assert st["dropped"] == vr.dropped and st["recorded"] == vr.encoded and st["codec"] == "h264"


# ---------------------------------------------------------------------- real recordings
@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, Path]]:
    """codec -> (trial file, live-view .rrd) of one short simulated trial each."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out: dict[str, tuple[Path, Path]] = {}
    root = tmp_path_factory.mktemp("video")
    for codec in CODECS:
        d = root / codec
        live = root / f"live_{codec}.rrd"
        r = subprocess.run(
            [
                *cli("twip-record"),
                *("--port", "sim", "--camera", "sim", "--camera-codec", codec),
                *("--scenario", "navigation", "--duration", "4", "--seed", "5"),
                *("--out", str(d), "--rerun", str(live), "--quiet"),
            ],
            capture_output=True,
            text=True,
            env=env,
            timeout=180,
        )
        assert r.returncode == 0, r.stderr
        out[codec] = (next(d.glob("*.mcap")), live)
    return out


def _messages(path: Path, topic: str) -> tuple[Scan, list[tuple[int, bytes]]]:
    scan = Scan()
    got: list[tuple[int, bytes]] = []
    scan_file(
        str(path),
        want=lambda t: t == topic,
        sink=lambda c, lg, p, d: got.append((p, bytes(d))),
        scan=scan,
    )
    return scan, got


def test_each_codec_writes_its_own_topic(recordings: dict[str, tuple[Path, Path]]) -> None:
    for codec, (path, _) in recordings.items():
        scan = scan_file(str(path), want=lambda _t: False)
        topics = {ch.topic for ch in scan.channels.values()}
        mine = contract.CAMERA_VIDEO_TOPIC if codec == "h264" else contract.CAMERA_IMAGE_TOPIC
        other = contract.CAMERA_IMAGE_TOPIC if codec == "h264" else contract.CAMERA_VIDEO_TOPIC
        assert mine in topics and other not in topics
        tr = load_trial(path)  # the analysis counts the frames whichever the codec
        cam = tr.df(contract.CAMERA_STATS.name)
        assert cam.empty == (codec == "jpeg")
        # every frame tracked and stored (H.264: but for what the encoder could not take
        # on a busy machine, which it counts)
        not_stored = 0 if cam.empty else int(cam["dropped"].iloc[-1])
        assert tr.camera_frames + not_stored == len(tr.df(contract.MARKERS.name)) > 60
        assert not_stored <= 0.05 * tr.camera_frames


def test_h264_channel_is_a_foxglove_compressed_video(
    recordings: dict[str, tuple[Path, Path]],
) -> None:
    scan, msgs = _messages(recordings["h264"][0], contract.CAMERA_VIDEO_TOPIC)
    ch = next(c for c in scan.channels.values() if c.topic == contract.CAMERA_VIDEO_TOPIC)
    assert ch.message_encoding == "protobuf"
    name, encoding, data = scan.schemas[ch.schema_id]
    assert (name, encoding) == ("foxglove.CompressedVideo", "protobuf")
    fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    types = {f"{f.package}.{m.name}" for f in fds.file for m in f.message_type}
    assert {"foxglove.CompressedVideo", "google.protobuf.Timestamp"} <= types
    for pub, raw in msgs:
        m = CompressedVideo.FromString(raw)
        assert m.format == "h264" and m.frame_id == "overhead"
        assert m.timestamp.ToNanoseconds() == pub


def test_h264_stream_decodes_in_order_with_a_keyframe_every_second(
    recordings: dict[str, tuple[Path, Path]],
) -> None:
    _, msgs = _messages(recordings["h264"][0], contract.CAMERA_VIDEO_TOPIC)
    samples = [bytes(CompressedVideo.FromString(raw).data) for _, raw in msgs]
    assert is_keyframe(samples[0])
    decoded = _decode_all(samples)
    assert len(decoded) == len(msgs) > 60
    assert (decoded[0].width, decoded[0].height) == (1280, 720)
    keys = [pub for (pub, _), s in zip(msgs, samples, strict=True) if is_keyframe(s)]
    gaps = np.diff([keys[0], *keys[1:], msgs[-1][0]])
    assert len(keys) >= 3 and gaps.max() <= 1_000_000_000
    stats = load_trial(recordings["h264"][0]).df(contract.CAMERA_STATS.name)
    last = stats.iloc[-1]
    assert last["recorded"] == len(msgs) and last["frames"] == last["recorded"] + last["dropped"]


def test_report_is_the_same_whichever_codec(recordings: dict[str, tuple[Path, Path]]) -> None:
    rows = {}
    for codec, (path, _) in recordings.items():
        r = subprocess.run(
            [*cli("twip-report"), str(path), "--json", "-"],
            capture_output=True,
            text=True,
            timeout=120,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
        )
        assert r.returncode == 0, r.stderr
        rows[codec] = json.loads(r.stdout)["trials"][0]
    assert rows["jpeg"].keys() == rows["h264"].keys()
    for row in rows.values():  # the path comes from /ccu/pose, not the pictures
        assert row["path_error_mean_cm"] is not None and row["finished"]


@pytest.fixture(scope="module")
def web_url(recordings: dict[str, tuple[Path, Path]]) -> Any:
    folder = recordings["jpeg"][0].parent.parent
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen(
        [sys.executable, "-m", "web.cli", "--trials", str(folder), "--port", str(port)],
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        stderr=subprocess.DEVNULL,
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            urllib.request.urlopen(url + "/api/trials", timeout=30).read()
            break
        except OSError:
            time.sleep(0.2)
    else:
        proc.kill()
        raise AssertionError("twip-web did not start")
    yield url
    proc.terminate()
    proc.wait(timeout=10)


def _nearest_picture(path: Path, codec: str, target_ns: int) -> np.ndarray:
    """What the frame near `target_ns` is, decoded here independently of the dashboard."""
    if codec == "jpeg":
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

        _, msgs = _messages(path, contract.CAMERA_IMAGE_TOPIC)
        _, raw = min(msgs, key=lambda m: abs(m[0] - target_ns))
        data = CompressedImage.FromString(raw).data
        return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    _, msgs = _messages(path, contract.CAMERA_VIDEO_TOPIC)
    decoded = _decode_all([bytes(CompressedVideo.FromString(raw).data) for _, raw in msgs])
    i = min(range(len(msgs)), key=lambda k: abs(msgs[k][0] - target_ns))
    return np.asarray(decoded[i].to_ndarray(format="bgr24"))


def test_dashboard_frame_is_the_picture_near_t(
    recordings: dict[str, tuple[Path, Path]], web_url: str
) -> None:
    for codec, (path, _) in recordings.items():
        rel = f"{codec}/{path.name}"
        tel = load_trial(path).telemetry
        t = 2.5
        target = int(np.interp(t, tel["t_s"], tel["publish_time_ns"].astype(float)))
        with urllib.request.urlopen(f"{web_url}/api/trials/{rel}/frame?t={t}", timeout=60) as r:
            assert r.headers["Content-Type"] == "image/jpeg"
            body = r.read()
        img = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR)
        assert img is not None and img.shape == (720, 1280, 3)
        want = _nearest_picture(path, codec, target)
        assert np.abs(img.astype(int) - want).mean() < 3.0, codec
        first = _nearest_picture(path, codec, 0)  # the robot has moved since: not that one
        assert np.abs(img.astype(int) - want).sum() < np.abs(img.astype(int) - first).sum()


def _blob(cell: Any) -> bytes:
    a = np.asarray(cell)
    if a.dtype == object:  # a list of one blob per row
        a = np.asarray(a[0])
    return bytes(a.astype(np.uint8).tobytes())


def _rrd_column(path: Path, component: str) -> list[Any]:
    srv = rr.server.Server(datasets={"ds": [str(path)]})
    try:
        ds = rr.catalog.CatalogClient(srv.url()).get_dataset("ds")
        df = ds.filter_contents("/camera/image").reader(index="robot_time").to_pandas()
    finally:
        srv.shutdown()
    col = f"/camera/image:{component}"
    return list(df[col].dropna()) if col in df.columns else []


def test_rerun_export_and_live_view_carry_every_frame(
    recordings: dict[str, tuple[Path, Path]], tmp_path: Path
) -> None:
    for codec, (path, live) in recordings.items():
        out = tmp_path / f"{codec}.rrd"
        r = subprocess.run(
            [*cli("twip-report"), str(path), "--rerun", str(out)],
            capture_output=True,
            text=True,
            timeout=180,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
        )
        assert r.returncode == 0, r.stderr
        n = load_trial(path).camera_frames
        comp = "VideoStream:sample" if codec == "h264" else "EncodedImage:blob"
        exported = _rrd_column(out, comp)
        assert len(exported) == n
        if codec == "h264":  # the samples are the file's own access units, in order
            _, msgs = _messages(path, contract.CAMERA_VIDEO_TOPIC)
            want = [bytes(CompressedVideo.FromString(raw).data) for _, raw in msgs]
            assert [_blob(s) for s in exported] == want
        assert len(_rrd_column(live, comp)) == n  # the live view kept up: every frame


def test_camera_codec_errors_are_one_line_before_any_work(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    base = ["--port", "sim", "--camera", "sim", "--duration", "1", "--out", str(tmp_path)]
    bad = subprocess.run(
        [*cli("twip-record"), *base, "--camera-codec", "mpeg2"],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert bad.returncode == 2 and "--camera-codec" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    # no PyAV on this machine: said at once, naming the option, and nothing recorded
    no_av = (
        "import sys; sys.modules['av'] = None; sys.argv[0] = 'twip-record'; "
        "from recorder.cli import main; sys.exit(main())"
    )
    r = subprocess.run(
        [sys.executable, "-c", no_av, *base],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert r.returncode == 2, r.stderr
    assert "--camera-codec h264 needs PyAV" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not list(tmp_path.glob("*.mcap"))


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")

_WEBCODECS = """async ([codec, samples]) => {
  const support = await VideoDecoder.isConfigSupported({codec});
  if (!support.supported) return {supported: false};
  const out = {supported: true, frames: 0, error: null, width: 0, height: 0};
  const dec = new VideoDecoder({
    output: f => {
      out.frames++; out.width = f.displayWidth; out.height = f.displayHeight; f.close();
    },
    error: e => { out.error = String(e); },
  });
  dec.configure({codec, optimizeForLatency: true});  // no description: Annex B
  samples.forEach(([b64, key], i) => {
    const data = Uint8Array.from(atob(b64), c => c.charCodeAt(0));
    dec.decode(new EncodedVideoChunk({type: key ? 'key' : 'delta', timestamp: i * 33333, data}));
  });
  await dec.flush();
  return out;
}"""


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run does)")
def test_h264_plays_in_a_browser_decoder_like_foxglove_and_lichtblick(
    recordings: dict[str, tuple[Path, Path]],
) -> None:
    """Foxglove and Lichtblick play foxglove.CompressedVideo with the browser's WebCodecs
    VideoDecoder, Annex B, no description: the same here, in headless Chromium."""
    import base64

    from playwright.sync_api import sync_playwright

    _, msgs = _messages(recordings["h264"][0], contract.CAMERA_VIDEO_TOPIC)
    samples = [bytes(CompressedVideo.FromString(raw).data) for _, raw in msgs]
    sps = next(s for s in samples if is_keyframe(s))
    at = sps.index(b"\x00\x00\x01\x67") + 4  # the SPS: profile, constraints, level
    codec = "avc1." + sps[at : at + 3].hex()
    payload = [[base64.b64encode(s).decode(), is_keyframe(s)] for s in samples]
    with sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path=CHROMIUM, args=["--no-sandbox", "--disable-gpu"]
        )
        try:
            page = browser.new_page()  # WebCodecs needs a secure context: localhost is one
            page.route(
                "http://localhost/",
                lambda r: r.fulfill(body="<html></html>", content_type="text/html"),
            )
            page.goto("http://localhost/")
            got = page.evaluate(_WEBCODECS, [codec, payload])
        finally:
            browser.close()
    assert got["supported"], codec
    assert got["error"] is None
    assert got["frames"] == len(samples) and (got["width"], got["height"]) == (1280, 720)


def test_status_line_says_when_the_encoder_is_behind(tmp_path: Path) -> None:
    import io

    from recorder.core import TrialRecorder
    from recorder.protocol import Decoder
    from recorder.status import StatusLine

    rec = TrialRecorder(TrialWriter(tmp_path / "t.mcap"), Decoder())
    out = io.StringIO()
    line = StatusLine(out, enabled=True)
    stats = {"codec": "h264", "frames": 10, "recorded": 10, "dropped": 0}
    rec.camera_stats = lambda: stats
    line.update(rec, time.monotonic(), force=True)
    assert "not stored" not in out.getvalue()
    stats = {**stats, "recorded": 7, "dropped": 3}
    line.update(rec, time.monotonic(), force=True)
    assert "camera: 3 frames not stored (encoder behind)" in out.getvalue()
    rec.finish(time.time_ns(), "ok", "done")
    cam = load_trial(tmp_path / "t.mcap").df(contract.CAMERA_STATS.name)
    assert int(cam["dropped"].iloc[-1]) == 3  # and in the file, with the link stats
