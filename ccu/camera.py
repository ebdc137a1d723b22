"""Camera frame sources behind one small interface: `get(timeout) -> FrameItem | None`.

- A live source (a device index, a URL) is read by a grabber thread into a
  short buffer; the CCU takes all pending frames at once, records and detects
  each in order and plans on the newest, so the planner always acts on the
  latest view and no frame is lost to a brief stall (only a CCU more than
  8 frames behind drops the oldest, counted in `dropped`).
- A video file is played at its own frame rate and every frame is handed on,
  in order, none dropped (a recorded video can be re-run through the CCU).
- The simulated camera renders the simulator's true pose at 30 fps.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from recorder.errors import CameraError


@dataclass
class FrameItem:
    capture_ns: int
    index: int
    image: np.ndarray | None = None  # BGR
    jpeg: bytes | None = None


class FrameBuffer:
    """The frames the CCU has not taken yet, oldest first, at most `depth`.

    The CCU takes them all at once (`get_batch`): it records and detects every
    one in order and plans on the newest, so a hiccup longer than a frame
    interval costs no frame. Only a CCU more than `depth` frames behind drops
    (the oldest), and counts it.
    """

    def __init__(self, depth: int = 8) -> None:
        self._items: deque[FrameItem] = deque()
        self._depth = depth
        self._cond = threading.Condition()
        self.closed = False
        self.dropped = 0

    def put(self, item: FrameItem) -> None:
        with self._cond:
            if len(self._items) >= self._depth:
                self._items.popleft()
                self.dropped += 1
            self._items.append(item)
            self._cond.notify()

    def get_batch(self, timeout: float) -> list[FrameItem]:
        with self._cond:
            if not self._items and not self.closed:
                self._cond.wait(timeout)
            out = list(self._items)
            self._items.clear()
            return out

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._cond.notify_all()


class FrameSource:
    frames = 0
    kind = "camera"
    error: BaseException | None = None  # why the source's thread stopped, if it failed

    def start(self) -> None:
        """Begin producing frames (the CCU calls this when it is ready to take them)."""

    def get_batch(self, timeout: float) -> list[FrameItem]:
        """Every frame not yet taken, oldest first (waits up to `timeout` for one)."""
        raise NotImplementedError

    def get(self, timeout: float) -> FrameItem | None:
        """The next frame in order, one at a time."""
        if not getattr(self, "_held", None):
            self._held = self.get_batch(timeout)
        return self._held.pop(0) if self._held else None

    @property
    def dropped(self) -> int:
        return 0

    @property
    def finished(self) -> bool:
        return False

    def close(self) -> None:
        """Stop producing frames."""


class _ThreadedSource(FrameSource):
    """A source whose frames come from its own thread, started with the CCU."""

    def __init__(self, name: str) -> None:
        self._slot = FrameBuffer()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._started = False

    def _run(self) -> None:
        raise NotImplementedError

    def start(self) -> None:
        if not self._started:
            self._started = True
            self._thread.start()

    def get_batch(self, timeout: float) -> list[FrameItem]:
        self.start()
        return self._slot.get_batch(timeout)

    @property
    def dropped(self) -> int:
        return self._slot.dropped

    def close(self) -> None:
        self._stop.set()
        if self._started:
            self._thread.join(timeout=3)


class CvSource(_ThreadedSource):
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


class RenderSource(_ThreadedSource):
    """Frames from a renderer function at a fixed rate (the simulated camera)."""

    kind = "sim"

    def __init__(self, render: Callable[[], tuple[np.ndarray, bytes]], fps: float = 30.0) -> None:
        self._render = render
        self.fps = fps
        super().__init__("twip-simcam")

    def _run(self) -> None:
        t0 = time.monotonic()
        i = 0
        try:
            while not self._stop.is_set():
                wait = t0 + i / self.fps - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                elif wait < -1.0 / self.fps:
                    # late (the process was busy): like a real camera, no backlog burst
                    t0 = time.monotonic() - i / self.fps
                now = time.time_ns()
                image, jpeg = self._render()
                self._slot.put(FrameItem(now, i, image=image, jpeg=jpeg))
                i += 1
                self.frames = i
        except Exception as e:  # the CCU reports it; the recorder stops the robot
            self.error = e
        finally:
            self._slot.close()


def open_source(src: str) -> FrameSource:
    return CvSource(src)
