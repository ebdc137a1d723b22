"""What the live page is sent while a trial is recorded: events built from a growing file.

`LiveFeed.step()` reads what the trial file gained since the last step
(recorder/tail.py) and turns it into Server-Sent Events (web/live.py sends
them); each is a name and a JSON-ready value:

| event | data |
|---|---|
| `meta` | `{"file", "trial", "plan", "arena"}`: the metadata records so far |
| `telemetry` | a list of samples, each `log_time` (host epoch ns) and the telemetry fields |
| `link` | the newest link counters (`/link/stats`), `log_time`, the telemetry and camera rates |
| `frame` | `{"n", "log_time", "url"}`: a camera frame to fetch, at most one per 0.1 s |
| `pose` | a list of `{"log_time", "x_cm", "y_cm", "x_px", "y_px", "heading_deg"}`, <= 10 per s |
| `target` | the planner's newest target (`/ccu/target`): the next waypoint |
| `event` | a list of trial events `{"log_time", "kind", "text", "status"}` |
| `warning` | a list of what the reader found damaged in the file |
| `finished` | `{"complete", "url", "reason"}`: the recording is over |

A first step on a file already long sends its last `WINDOW_S` of telemetry,
its newest frame, its whole (thinned) path and every event. Camera frames are
kept in a `FrameRing` that the frame endpoint answers from.
"""

from __future__ import annotations

import json
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast
from urllib.parse import quote

from recorder import contract
from recorder.tail import McapTail, TailMessage
from recorder.video import is_keyframe
from web.frames import to_jpeg

WINDOW_S = 30.0  # telemetry a first step sends from a file already recording
RATE_WINDOW_NS = 2_000_000_000  # rates over the last 2 s of the file
FRAME_EVERY_NS = 100_000_000  # >= 5 fps for the page: one frame each 0.1 s
POSE_EVERY_NS = 100_000_000
STEP_BYTES = 16 << 20  # what one poll reads at most (a first step of a long file polls more)
TOPICS = frozenset(
    (
        contract.TELEMETRY.name,
        contract.LINK_STATS.name,
        contract.POSE.name,
        contract.NAV_TARGET.name,
        contract.TRIAL_EVENT.name,
        contract.CAMERA_IMAGE_TOPIC,
        contract.CAMERA_VIDEO_TOPIC,
    )
)
POSE_KEYS = ("x_cm", "y_cm", "x_px", "y_px", "heading_deg")
EVENT_KEYS = ("kind", "text", "status")
Event = tuple[str, Any]


class FrameRing:
    """The newest camera frames (JPEG) of one file, by their number in the file."""

    def __init__(self, keep: int = 40) -> None:
        self._frames: deque[tuple[int, bytes]] = deque(maxlen=keep)
        self._lock = threading.Lock()
        self.users = 0  # live streams of this file feeding it

    def put(self, n: int, jpeg: bytes) -> None:
        with self._lock:
            if not self._frames or n > self._frames[-1][0]:
                self._frames.append((n, jpeg))

    def get(self, n: int | None) -> bytes | None:
        """Frame `n` if still kept, else the newest one (None: no frame yet)."""
        with self._lock:
            if not self._frames:
                return None
            if n is not None:
                for k, jpeg in reversed(self._frames):
                    if k == n:
                        return jpeg
            return self._frames[-1][1]


def jpeg_of(data: bytes) -> bytes:
    """The image bytes of a `foxglove.CompressedImage` message."""
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    msg = CompressedImage()
    msg.ParseFromString(data)
    return bytes(msg.data)


def _json(m: TailMessage) -> dict[str, Any] | None:
    try:
        v = json.loads(m.data)
    except ValueError:
        return None
    return v if isinstance(v, dict) else None


def _floats(text: str | None) -> Any:
    try:
        return json.loads(text) if text else None
    except ValueError:
        return None


@dataclass
class _Batch:
    """What one step found, before it becomes events."""

    tel: list[dict[str, Any]] = field(default_factory=list)
    pose: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    frames: list[dict[str, Any]] = field(default_factory=list)
    link: dict[str, Any] | None = None
    target: dict[str, Any] | None = None


class LiveFeed:
    """The live events of one trial file, step by step (thread-safe: one step at a time)."""

    def __init__(self, path: Path, rel: str, frames: FrameRing) -> None:
        self.rel = rel
        self.frames = frames
        self.tail = McapTail(path, want=lambda t: t in TOPICS)
        self._lock = threading.Lock()
        self._first = True
        self._meta_seen: set[str] = set()
        self._warned = 0
        self._frames_seen = 0
        self._last_frame_ns = -FRAME_EVERY_NS
        self._last_pose_ns = -POSE_EVERY_NS
        self._tel_times: deque[int] = deque()
        self._frame_times: deque[int] = deque()
        self._video = LiveVideo()  # /camera/video (H.264): decoded as it comes
        self.samples = 0  # telemetry samples sent
        self.finished = False

    @property
    def url(self) -> str:
        return f"/trial/{quote(self.rel)}"

    def frame_url(self, n: int) -> str:
        return f"/api/live/{quote(self.rel)}/frame?n={n}"

    def close(self) -> None:
        with self._lock:
            self.tail.close()

    def size(self) -> int:
        return self.tail.size()

    def step(self) -> list[Event]:
        """The events of what the file gained since the last step."""
        with self._lock:
            if self.tail.closed:
                return []
            acc = _Batch()
            self._collect(self.tail.poll(STEP_BYTES), acc)
            while self._first and self.tail.behind():  # catching up: read to the end
                self._collect(self.tail.poll(STEP_BYTES), acc)  # (frames are not kept)
            events = self._events(acc)
            self._first = False
            if self.tail.finished:
                self.finished = True
                events.append(("finished", {"complete": True, "url": self.url, "reason": ""}))
            return events

    # ------------------------------------------------------------------ building events
    def _collect(self, msgs: list[TailMessage], acc: _Batch) -> None:
        for m in msgs:
            topic = m.topic
            if topic == contract.CAMERA_VIDEO_TOPIC:
                if f := self._video.frame(self, m):
                    acc.frames.append(f)
                    if self._first:
                        del acc.frames[:-1]
                continue
            if topic == contract.CAMERA_IMAGE_TOPIC:
                if f := self._frame(m):
                    acc.frames.append(f)
                    if self._first:
                        del acc.frames[:-1]  # a file already recording: its newest frame
                continue
            v = _json(m)
            if v is None:
                continue
            if topic == contract.TELEMETRY.name:
                acc.tel.append({"log_time": m.log_time, **v})
                self._tel_times.append(m.log_time)
            elif topic == contract.LINK_STATS.name:
                acc.link = {"log_time": m.log_time, **v}
            elif topic == contract.POSE.name:
                if m.log_time - self._last_pose_ns >= POSE_EVERY_NS:
                    self._last_pose_ns = m.log_time
                    acc.pose.append({"log_time": m.log_time, **{k: v.get(k) for k in POSE_KEYS}})
            elif topic == contract.NAV_TARGET.name:
                acc.target = {"log_time": m.log_time, **v}
            elif topic == contract.TRIAL_EVENT.name:
                acc.events.append({"log_time": m.log_time, **{k: v.get(k) for k in EVENT_KEYS}})
        if self._first and acc.tel:  # a file already recording: its recent telemetry only
            newest = acc.tel[-1]["log_time"]
            acc.tel = [s for s in acc.tel if s["log_time"] >= newest - WINDOW_S * 1e9]

    def _events(self, acc: _Batch) -> list[Event]:
        out: list[Event] = []
        if meta := self._meta():
            out.append(("meta", meta))
        self.samples += len(acc.tel)
        out += [("telemetry", acc.tel)] if acc.tel else []
        out += [("pose", acc.pose)] if acc.pose else []
        out += [("target", acc.target)] if acc.target else []
        out += [("event", acc.events)] if acc.events else []
        out += [("frame", f) for f in acc.frames]
        if acc.link is not None:
            out.append(("link", {**acc.link, **self._rates(acc.link["log_time"])}))
        if len(self.tail.warnings) > self._warned:
            out.append(("warning", self.tail.warnings[self._warned :]))
            self._warned = len(self.tail.warnings)
        return out

    def _frame(self, m: TailMessage, jpeg_fn: Callable[[], bytes | None] | None = None) -> Any:
        n = self._frames_seen
        self._frames_seen += 1
        self._frame_times.append(m.log_time)
        if m.log_time - self._last_frame_ns < FRAME_EVERY_NS:
            return None
        try:
            jpeg = jpeg_fn() if jpeg_fn is not None else jpeg_of(m.data)
        except Exception:  # an unreadable frame is no frame
            return None
        if not jpeg:
            return None
        self._last_frame_ns = m.log_time
        self.frames.put(n, jpeg)
        return {"n": n, "log_time": m.log_time, "url": self.frame_url(n)}

    def _rates(self, now_ns: int) -> dict[str, float]:
        """Telemetry samples and camera frames per second over the file's last 2 s."""
        out = {}
        for key, times in (("telemetry_hz", self._tel_times), ("camera_fps", self._frame_times)):
            while times and times[0] < now_ns - RATE_WINDOW_NS:
                times.popleft()
            out[key] = round(len(times) / (RATE_WINDOW_NS / 1e9), 1)
        return out

    def _meta(self) -> dict[str, Any] | None:
        md = self.tail.metadata
        if set(md) <= self._meta_seen:
            return None
        self._meta_seen = set(md)
        plan = md.get(contract.META_PLAN, {})
        arena = md.get(contract.META_ARENA, {})
        return {
            "file": self.rel,
            "trial": md.get(contract.META_TRIAL, {}),
            "plan": {
                "name": plan.get("name", ""),
                "waypoints_cm": _floats(plan.get("waypoints_cm")) or [],
                "start_cm": _floats(plan.get("start_cm")),
            },
            "arena": {k: _floats(arena.get(k)) for k in ("width_cm", "height_cm")},
        }


class LiveVideo:
    """The H.264 camera of a file being recorded: every access unit goes through one decoder
    (from the first keyframe on); the picture of a frame that is shown becomes a JPEG."""

    def __init__(self) -> None:
        self._cc: Any = None
        self._picture: Any = None

    def frame(self, feed: LiveFeed, m: TailMessage) -> dict[str, Any] | None:
        try:
            self._decode(m.data)
        except Exception:  # a damaged access unit: start again at the next keyframe
            self._cc = None
        if self._picture is None:
            return None
        return cast("dict[str, Any] | None", feed._frame(m, self._jpeg))

    def _decode(self, data: bytes) -> None:
        import av
        from foxglove_schemas_protobuf.CompressedVideo_pb2 import CompressedVideo

        msg = CompressedVideo()
        msg.ParseFromString(data)
        sample = bytes(msg.data)
        if is_keyframe(sample):
            if self._cc is None:
                self._cc = av.CodecContext.create("h264", "r")
        elif self._cc is None:
            return  # no keyframe yet: not decodable
        for fr in self._cc.decode(av.Packet(sample)):
            self._picture = fr

    def _jpeg(self) -> bytes | None:
        return to_jpeg(self._picture.to_ndarray(format="bgr24"))
