"""Camera frame sources: the interface the CCU reads, and the sources that need no OpenCV.

- `FrameSource`: `get_batch(timeout)` returns every frame not yet taken,
  oldest first; `finished`, `dropped`, `frames` and `error` say how it goes.
  Every source is a context manager (leaving it closes the source).
- `ThreadedSource`: frames from the source's own thread into a short
  `FrameBuffer`; the CCU takes them all at once, records and detects each in
  order and plans on the newest, so no frame is lost to a brief stall (only a
  CCU more than 8 frames behind drops the oldest, counted in `dropped`).
- `RenderSource`: frames from a renderer function at a fixed rate (the
  simulated camera renders the simulator's true pose at 30 fps).

OpenCV captures (devices, video files, URLs) are in `ccu.camera`.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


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

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class ThreadedSource(FrameSource):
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


class RenderSource(ThreadedSource):
    """Frames from a renderer function at a fixed rate (the simulated camera)."""

    kind = "sim"

    def __init__(
        self, render: Callable[[], tuple[np.ndarray, bytes | None]], fps: float = 30.0
    ) -> None:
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
