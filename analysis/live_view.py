"""The live Rerun view of a trial (`twip-record --rerun spawn|serve|PATH.rrd|rerun+http://…`).

Same layout as the exporter (`analysis.rerun_export`). The view runs in a
child process fed through a bounded queue: the recorder offers updates
without ever waiting, and when the queue is full (a slow, stalled or absent
viewer) updates are dropped and counted. Recorded data never is: the trial
file is written before anything is offered to the view. A Rerun SDK that
hangs on a stalled network peer (it can, even at interpreter exit) or fails
outright is confined to that child, which the recorder ends when the trial
does.

Timeline `robot_time`: the robot's own clock (unwrapped millis) in seconds
from the first telemetry sample, as in the analysis; camera frames, commands
and host events are placed on it through the recorder's clock estimate
(items that arrive before the first telemetry sample wait for it). Camera
frames are JPEG images or, with `--camera-codec h264`, the recorded H.264
stream itself (Rerun's VideoStream; after a dropped update the view resumes
at the next keyframe).
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import queue
import sys
import threading
from collections.abc import Callable
from typing import Any

from recorder.errors import PluginError

QUEUE_ITEMS = 300  # ~10 s of camera frames at 30 fps
Item = tuple[Any, ...]


def _view_main(target: str, recording_id: str | None, q: Any, ready: Any) -> None:
    """The child process: build the Rerun stream, log what arrives, flush on 'close'."""
    try:
        import numpy as np
        import rerun as rr

        from analysis.rerun_export import APP_ID, TIMELINE, marker_strips

        rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
        url = None
        if target == "spawn":
            rec.spawn(connect=True)
        elif target == "serve":
            url = rec.serve_grpc()
        elif target.startswith(("rerun://", "rerun+http://", "rerun+https://")):
            rec.connect_grpc(target)
        else:
            rec.save(target)
        ready.put(("ok", url))
    except Exception as e:
        ready.put(("error", f"{type(e).__name__}: {e}"))
        return
    video_codec_sent = False
    while True:
        item = q.get()
        kind = item[0]
        if kind == "close":
            break
        try:
            if kind == "tel":
                _, t, pitch, left, right = item
                rec.set_time(TIMELINE, duration=t)
                rec.log("robot/pitch_deg", rr.Scalars(pitch))
                rec.log("robot/pwm/left", rr.Scalars(float(left)))
                rec.log("robot/pwm/right", rr.Scalars(float(right)))
            elif kind == "text":
                _, entity, t, text = item
                rec.set_time(TIMELINE, duration=t)
                rec.log(entity, rr.TextLog(text))
            elif kind == "video":
                _, t, sample, key = item
                if not video_codec_sent:
                    video_codec_sent = True
                    rec.log("camera/image", rr.VideoStream(codec=rr.VideoCodec.H264), static=True)
                rec.set_time(TIMELINE, duration=t)
                rec.log("camera/image", rr.VideoStream.from_fields(sample=sample, is_keyframe=key))
            elif kind == "frame":
                _, t, jpeg, markers, path = item
                rec.set_time(TIMELINE, duration=t)
                if jpeg is not None:
                    rec.log("camera/image", rr.EncodedImage(contents=jpeg, media_type="image/jpeg"))
                strips, labels = marker_strips(markers)
                rec.log(
                    "camera/image/markers",
                    rr.LineStrips2D(strips, labels=labels, colors=[(255, 60, 60)]),
                )
                if len(path) > 1:
                    rec.log(
                        "camera/image/path",
                        rr.LineStrips2D([np.asarray(path)], colors=[(60, 120, 255)]),
                    )
            elif kind == "ideal":
                rec.log(
                    "camera/image/ideal",
                    rr.LineStrips2D([np.asarray(item[1])], colors=[(80, 200, 80)]),
                    static=True,
                )
        except Exception as e:
            print(f"twip-record: Rerun view: {e}", file=sys.stderr)
    rec.flush(timeout_sec=5.0)
    if target.endswith(".rrd"):
        rec.disconnect()


class LiveView:
    """The recorder's side: non-blocking offers, robot-time placement, the child's lifetime."""

    def __init__(
        self,
        target: str,
        recording_id: str | None = None,
        robot_s: Callable[[int], float | None] = lambda _ns: None,
        start_timeout_s: float = 20.0,
    ) -> None:
        ctx = mp.get_context("spawn")
        self.target = target
        self._q = ctx.Queue(maxsize=QUEUE_ITEMS)
        ready = ctx.Queue()
        self._proc = ctx.Process(
            target=_view_main,
            args=(target, recording_id, self._q, ready),
            name="twip-rerun",
            daemon=True,
        )
        self._proc.start()
        try:
            status, info = ready.get(timeout=start_timeout_s)
        except queue.Empty:
            self._proc.kill()
            raise PluginError("the Rerun view did not start") from None
        if status != "ok":
            self._proc.join(timeout=2)
            raise PluginError(str(info))
        self.url: str | None = info
        self.robot_s = robot_s  # host ns -> robot seconds (set by the recorder)
        self._pending: list[tuple[int, Callable[[float], Item]]] = []
        self._path: list[tuple[float, float]] = []
        self.dropped = 0
        self.offered = 0
        self.closed = False
        self._video_lock = threading.Lock()
        self._video_gap = True  # until the first keyframe

    # ------------------------------------------------------------------ offers
    def _offer(self, item: Item) -> None:
        if self.closed:
            return
        try:
            self._q.put_nowait(item)
            self.offered += 1
        except queue.Full:
            self.dropped += 1

    def _later(self, ns: int, make: Callable[[float], Item]) -> None:
        """Place on the timeline now if the clock is known, else once it is."""
        t = self.robot_s(ns)
        if t is None:
            if len(self._pending) < 600:
                self._pending.append((ns, make))
            else:
                self.dropped += 1
            return
        self._offer(make(t))

    def telemetry(self, t: float, pitch_deg: float, pwm_left: int, pwm_right: int) -> None:
        self._offer(("tel", t, float(pitch_deg), int(pwm_left), int(pwm_right)))
        if self._pending:
            pending, self._pending = self._pending, []
            for ns, make in pending:
                self._later(ns, make)

    def text(self, entity: str, ns: int, text: str) -> None:
        self._later(ns, lambda t: ("text", entity, t, text))

    def video(self, ns: int, sample: bytes, keyframe: bool) -> None:
        """One H.264 access unit (from the encoder's thread). After a dropped one, the
        stream waits for the next keyframe: a viewer cannot decode across a gap."""
        with self._video_lock:
            if self._video_gap and not keyframe:
                self.dropped += 1
                return
            before = self.dropped
            self._later(ns, lambda t: ("video", t, sample, keyframe))
            self._video_gap = self.dropped > before

    def frame(
        self,
        ns: int,
        jpeg: bytes | None,
        markers: list[dict[str, Any]],
        robot_px: tuple[float, float] | None,
    ) -> None:
        if robot_px is not None:
            self._path.append((float(robot_px[0]), float(robot_px[1])))
            if len(self._path) > 5000:
                del self._path[: len(self._path) - 5000]
        path = list(self._path[:: max(1, len(self._path) // 500)])
        self._later(ns, lambda t: ("frame", t, jpeg, markers, path))

    def ideal(self, pts_px: Any) -> None:
        self._offer(("ideal", [[float(x), float(y)] for x, y in pts_px]))

    # ------------------------------------------------------------------ end
    def close(self, timeout_s: float | None = None) -> None:
        """Let the child log what is queued and flush; end it if it does not in time."""
        if self.closed:
            return
        self.closed = True
        wait = (
            timeout_s if timeout_s is not None else (30.0 if self.target.endswith(".rrd") else 3.0)
        )
        with contextlib.suppress(queue.Full):
            self._q.put(("close",), timeout=min(wait, 2.0))
        self._proc.join(timeout=wait)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(timeout=2)
        self._q.cancel_join_thread()  # never wait at exit for a pipe nobody reads


class RerunParticipant:
    """The `rerun` participant: `--rerun TARGET` shows the trial live in a Rerun viewer.

    The view is optional: when it cannot start, the trial is recorded without
    it and the operator is told why.
    """

    name = "rerun"

    def __init__(self, view: LiveView) -> None:
        self.view = view

    @classmethod
    def for_trial(cls, ctx: Any) -> RerunParticipant | None:
        target = ctx.options.rerun
        if not target:
            return None
        try:
            view = LiveView(target, recording_id=ctx.path.stem if ctx.path else None)
        except Exception as e:
            print(f"twip-record: Rerun view unavailable ({e}); recording without it", file=ctx.log)
            return None
        if view.url:
            print(f"twip-record: Rerun view at {view.url}", file=ctx.log)
        ctx.recorder.attach_view(view)
        return cls(view)

    def start(self, ctx: Any) -> None:
        pass

    def check(self) -> tuple[str, str] | None:
        return None

    def stop(self) -> None:
        pass

    def result(self) -> dict[str, int]:
        return {"offered": self.view.offered, "dropped": self.view.dropped}

    def summary(self) -> str | None:
        if not self.view.dropped:
            return None
        return (
            f"twip-record: Rerun view: {self.view.dropped} updates dropped "
            "(the viewer was slow); the trial file has everything"
        )

    def __enter__(self) -> RerunParticipant:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.view.close()
