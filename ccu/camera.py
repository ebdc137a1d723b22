"""OpenCV camera sources (devices, video files, URLs) behind `recorder.camera.FrameSource`.

- A live source (a device index, a URL) is read by a grabber thread into a
  short buffer; the CCU takes all pending frames at once, records and detects
  each in order and plans on the newest, so the planner always acts on the
  latest view and no frame is lost to a brief stall (only a CCU more than
  8 frames behind drops the oldest, counted in `dropped`).
- A video file is played at its own frame rate and every frame is handed on,
  in order, none dropped (a recorded video can be re-run through the CCU).
- The simulated camera is `recorder.camera.RenderSource` over `sim.camera`'s renderer.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from pathlib import Path

import cv2

from recorder.camera import FrameBuffer, FrameItem, FrameSource, RenderSource, ThreadedSource
from recorder.errors import CameraError

__all__ = [
    "CameraError",
    "CvSource",
    "FrameBuffer",
    "FrameItem",
    "FrameSource",
    "RenderSource",
    "ThreadedSource",
]


class CvSource(ThreadedSource):
    """Anything `cv2.VideoCapture` opens: a device index, a file, a URL."""

    def __init__(self, src: str) -> None:
        self.src = src
        self.is_file = Path(src).is_file()
        target: int | str = int(src) if src.isdigit() else src
        self._cap = cv2.VideoCapture(target)
        if not self._cap.isOpened():
            raise CameraError(f"cannot open camera {src}")
        self.fps = float(self._cap.get(cv2.CAP_PROP_FPS)) or 30.0
        if not 1.0 <= self.fps <= 240.0:
            self.fps = 30.0
        self.kind = "file" if self.is_file else "live"
        self._done = threading.Event()
        self._queue: queue.Queue[FrameItem | None] = queue.Queue(maxsize=8)
        super().__init__("twip-camera")

    @classmethod
    def for_trial(cls, spec: str, ctx: object) -> CvSource:
        """The `opencv` camera plug-in: whatever `--camera` names that OpenCV opens."""
        return cls(spec)

    def _run(self) -> None:
        t0 = time.monotonic()
        i = 0
        try:
            while not self._stop.is_set():
                if self.is_file:
                    wait = t0 + i / self.fps - time.monotonic()
                    if wait > 0:
                        time.sleep(wait)
                ok, frame = self._cap.read()
                now = time.time_ns()
                if not ok:
                    if self.is_file:
                        break
                    time.sleep(0.01)
                    continue
                item = FrameItem(now, i, image=frame)
                i += 1
                self.frames = i
                if self.is_file:
                    while not self._stop.is_set():  # every frame, in order
                        try:
                            self._queue.put(item, timeout=0.1)
                            break
                        except queue.Full:
                            continue
                else:
                    self._slot.put(item)
        except Exception as e:  # the CCU reports it; the recorder stops the robot
            self.error = e
        finally:
            self._done.set()
            self._cap.release()
            self._slot.close()
            with contextlib.suppress(queue.Full):
                self._queue.put_nowait(None)

    def get_batch(self, timeout: float) -> list[FrameItem]:
        if not self.is_file:
            return super().get_batch(timeout)
        self.start()
        try:
            item = self._queue.get(timeout=timeout)
        except queue.Empty:
            return []
        return [item] if item is not None else []

    @property
    def finished(self) -> bool:
        return self._done.is_set() and (not self.is_file or self._queue.empty())

    def close(self) -> None:
        started = self._started
        super().close()
        if not started:
            self._cap.release()
