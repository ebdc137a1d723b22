"""Camera frames to H.264 (`twip-record --camera-codec h264`), off the CCU's critical path.

- `H264Encoder`: BGR frames in, H.264 access units out (PyAV's libx264,
  imported on first use): Annex B byte stream, no B-frames (one access unit
  per frame, decodable in order, none held back), an IDR keyframe at least
  every `KEYFRAME_INTERVAL_S` with SPS/PPS in front of it, so a viewer can
  start at any second of the trial.
- `VideoRecorder`: the CCU hands it each raw frame after tracking it
  (`submit`, never waits); its own thread encodes and writes
  `foxglove.CompressedVideo` messages on `/camera/video`. The queue is
  bounded: when the encoder falls behind, the newest frames are not recorded,
  counted in `dropped`, noted once as a trial event, and shown on
  `/camera/stats` (docs/file-format.md); the CCU and the link never wait.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from recorder import contract
from recorder.errors import ConfigError

KEYFRAME_INTERVAL_S = 1.0
QUEUE_FRAMES = 30  # one second at 30 fps
CRF = 23  # x264's constant-quality default
PRESET = "ultrafast"  # measured: ~35x smaller than JPEG q85 at a few ms per 720p frame


class VideoError(ConfigError):
    """The H.264 encoder cannot be had (PyAV or its libx264 is missing)."""


def file_descriptor_set(message_class: Any) -> bytes:
    """The serialized FileDescriptorSet of a protobuf message class and its dependencies
    (what an MCAP protobuf schema holds)."""
    from google.protobuf import descriptor_pb2

    fds = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: Any) -> None:
        for dep in fd.dependencies:
            add(dep)
        if fd.name in seen:
            return
        seen.add(fd.name)
        proto = descriptor_pb2.FileDescriptorProto()
        fd.CopyToProto(proto)
        fds.file.append(proto)

    add(message_class.DESCRIPTOR.file)
    return bytes(fds.SerializeToString())


def video_schema() -> bytes:
    from foxglove_schemas_protobuf.CompressedVideo_pb2 import CompressedVideo

    return file_descriptor_set(CompressedVideo)


def encode_video_message(sample: bytes, capture_ns: int, frame_id: str = "overhead") -> bytes:
    from foxglove_schemas_protobuf.CompressedVideo_pb2 import CompressedVideo

    msg = CompressedVideo(frame_id=frame_id, data=sample, format="h264")
    msg.timestamp.FromNanoseconds(capture_ns)
    return bytes(msg.SerializeToString())


def nal_types(annexb: bytes) -> list[int]:
    """The NAL unit types of an Annex B access unit, in order (5: IDR slice, 7: SPS, 8: PPS)."""
    out = []
    i = annexb.find(b"\x00\x00\x01")
    while i >= 0 and i + 3 < len(annexb):
        out.append(annexb[i + 3] & 0x1F)
        i = annexb.find(b"\x00\x00\x01", i + 3)
    return out


def is_keyframe(annexb: bytes) -> bool:
    """Whether an access unit starts a decodable run: an IDR slice, SPS and PPS with it."""
    t = nal_types(annexb)
    return 5 in t and 7 in t and 8 in t


def check_available() -> None:
    """Raise `VideoError` (one line) unless PyAV with an H.264 encoder is installed."""
    try:
        import av
    except ImportError as e:
        raise VideoError(f"--camera-codec h264 needs PyAV (pip install av): {e}") from e
    try:
        av.codec.Codec("libx264", "w")
    except Exception as e:
        raise VideoError(f"--camera-codec h264: PyAV has no libx264 encoder ({e})") from e


@dataclass
class Sample:
    data: bytes  # one access unit, Annex B
    capture_ns: int
    keyframe: bool


class H264Encoder:
    """Frames (BGR, uint8, HxWx3) to H.264 access units, one per frame, in order."""

    def __init__(self, fps: float = 30.0, crf: int = CRF, preset: str = PRESET) -> None:
        import av

        self._av = av
        self.fps = fps
        self.crf = crf
        self.preset = preset
        self._cc: Any = None
        self._shape: tuple[int, int] | None = None
        self._last_key_ns: int | None = None
        self._t0: int | None = None
        self._last_pts = -1
        self._pending: dict[int, int] = {}  # pts -> capture ns

    def _open(self, w: int, h: int) -> None:
        av = self._av
        cc = av.CodecContext.create("libx264", "w")
        cc.width, cc.height, cc.pix_fmt = w, h, "yuv420p"
        cc.time_base = Fraction(1, 1000)
        cc.framerate = Fraction(round(self.fps * 1000), 1000)
        gop = max(1, int(self.fps * KEYFRAME_INTERVAL_S))
        cc.gop_size = gop
        cc.max_b_frames = 0
        cc.thread_count = 1  # the encoder's own thread; the CCU keeps the other core
        cc.options = {
            "preset": self.preset,
            "tune": "zerolatency",  # no lookahead: each frame out as it goes in
            "crf": str(self.crf),
            "forced-idr": "1",
            # repeat-headers: SPS/PPS before every IDR; Annex B, not avcC
            "x264-params": f"keyint={gop}:min-keyint={gop}:scenecut=0:bframes=0"
            ":repeat-headers=1:annexb=1",
        }
        cc.open()
        self._cc = cc
        self._shape = (h, w)
        self._last_key_ns = None

    def encode(self, image: np.ndarray, capture_ns: int) -> list[Sample]:
        h, w = image.shape[:2]
        h2, w2 = h & ~1, w & ~1  # 4:2:0 needs even sizes: drop an odd last row/column
        out: list[Sample] = []
        if self._shape != (h2, w2):
            if self._cc is not None:
                out += self.flush()
            self._open(w2, h2)
        if (h2, w2) != (h, w):
            image = image[:h2, :w2]
        av = self._av
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="bgr24")
        frame = frame.reformat(format="yuv420p")
        if self._t0 is None:
            self._t0 = capture_ns
        pts = max(self._last_pts + 1, (capture_ns - self._t0) // 1_000_000)
        self._last_pts = pts
        frame.pts = pts
        key_due = (
            self._last_key_ns is None
            # 1.5 frames early: a frame arriving a little late never stretches the interval
            or capture_ns - self._last_key_ns >= KEYFRAME_INTERVAL_S * 1e9 - 1.5e9 / self.fps
        )
        if key_due:
            frame.pict_type = av.video.frame.PictureType.I
        self._pending[pts] = capture_ns
        out += self._packets(self._cc.encode(frame))
        return out

    def _packets(self, packets: Any) -> list[Sample]:
        out = []
        for p in packets:
            ns = self._pending.pop(int(p.pts), None) if p.pts is not None else None
            if ns is None:
                ns = self._t0 or 0
            key = bool(p.is_keyframe)
            if key:
                self._last_key_ns = ns
            out.append(Sample(bytes(p), ns, key))
        return out

    def flush(self) -> list[Sample]:
        if self._cc is None:
            return []
        out = self._packets(self._cc.encode(None))
        self._cc = None
        self._shape = None
        return out


class VideoRecorder:
    """The encoder's thread: frames from the CCU, `/camera/video` messages to the writer."""

    def __init__(
        self,
        writer: Any,
        fps: float = 30.0,
        queue_frames: int = QUEUE_FRAMES,
        on_sample: Callable[[Sample], None] | None = None,
        on_behind: Callable[[str], None] | None = None,
    ) -> None:
        check_available()
        self.writer = writer
        self.encoder = H264Encoder(fps)
        self.on_sample = on_sample  # the live view, after the file
        self.on_behind = on_behind  # told once, when the first frame is not recorded
        self._q: queue.Queue[tuple[np.ndarray, int] | None] = queue.Queue(maxsize=queue_frames)
        self.submitted = 0
        self.encoded = 0
        self.dropped = 0  # frames not recorded because the encoder was behind
        self.bytes = 0
        self.keyframes = 0
        self.cpu_s = 0.0  # the encoder thread's own CPU time
        self.error: BaseException | None = None
        self._told = False
        self._closed = False
        writer.register_raw_channel(
            contract.CAMERA_VIDEO_TOPIC,
            contract.CAMERA_VIDEO_SCHEMA_NAME,
            "protobuf",
            video_schema(),
            "protobuf",
        )
        self._thread = threading.Thread(target=self._run, name="twip-video", daemon=True)
        self._thread.start()

    def submit(self, image: np.ndarray, capture_ns: int) -> bool:
        """Queue a frame for encoding; never waits. False: not recorded (encoder behind)."""
        self.submitted += 1
        if self._closed or self.error is not None:
            self.dropped += 1
            return False
        try:
            self._q.put_nowait((image, capture_ns))
            return True
        except queue.Full:
            self.dropped += 1
            if not self._told and self.on_behind is not None:
                self._told = True
                self.on_behind(
                    "camera encoder behind: frames are not being recorded "
                    "(the CCU still tracks them; see /camera/stats)"
                )
            return False

    def _run(self) -> None:
        try:
            while True:
                item = self._q.get()
                if item is None:
                    break
                c0 = time.thread_time()
                samples = self.encoder.encode(*item)
                self.cpu_s += time.thread_time() - c0
                self._write(samples)
            c0 = time.thread_time()
            samples = self.encoder.flush()
            self.cpu_s += time.thread_time() - c0
            self._write(samples)
        except BaseException as e:  # noted in the stats; the trial goes on without video
            self.error = e

    def _write(self, samples: list[Sample]) -> None:
        for s in samples:
            msg = encode_video_message(s.data, s.capture_ns)
            self.writer.write_bytes(contract.CAMERA_VIDEO_TOPIC, msg, s.capture_ns, s.capture_ns)
            self.encoded += 1
            self.bytes += len(s.data)
            self.keyframes += s.keyframe
            if self.on_sample is not None:
                self.on_sample(s)

    def stats(self) -> dict[str, Any]:
        """The `/camera/stats` message (cumulative)."""
        m: dict[str, Any] = {
            "codec": "h264",
            "frames": self.submitted,
            "recorded": self.encoded,
            "dropped": self.dropped,
            "queued": self._q.qsize(),
            "bytes": self.bytes,
            "keyframes": self.keyframes,
            "encode_cpu_ms": round(self.cpu_s * 1e3, 3),
        }
        if self.error is not None:
            m["error"] = f"{type(self.error).__name__}: {self.error}"
        return m

    def close(self, timeout_s: float = 10.0) -> None:
        """Encode what is queued, flush the encoder, and stop (before the file is closed)."""
        if self._closed:
            return
        self._closed = True
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self._q.put(None, timeout=0.1)
                break
            except queue.Full:
                if not self._thread.is_alive() or time.monotonic() > deadline:
                    break
        self._thread.join(timeout=max(0.1, deadline - time.monotonic()))
        if self._thread.is_alive():  # not drained in time: the rest is not recorded
            n = 0
            while True:
                try:
                    self._q.get_nowait()
                    n += 1
                except queue.Empty:
                    break
            self.dropped += n
