"""Robot time: the one rule for unwrapping `millis()`: a wrap, a glitch or a reboot.

The robot's `t_ms` is an unsigned 32-bit `millis()`: it wraps after 2^32 ms
(49.7 days) and restarts near 0 when the robot reboots. The rule
(docs/protocol.md, "Robot time"):

- A backwards step is the **wrap** when the previous value lay in the last
  `WRAP_WINDOW_MS` before 2^32 and the new one in the first `WRAP_WINDOW_MS`
  after 0; the unwrapped time continues across it.
- Any other backwards step puts that one sample **behind the timeline**: it is
  held as one bad sample (a glitch), and the timeline is not moved.
- It is a **reboot** when the step persists: the next sample continues from
  the held value (it is at or after it and still behind the timeline), or the
  robot says so with a `BOOT` event (`RobotClock.restart`). A next sample back
  on (or past) the timeline leaves the held one a glitch: nothing restarts.

Frames that arrive late (reordered on the link, known from `seq` by the
decoder) are not observed at all; `RobotClock.place` gives their time.

The decoder (its reboot count and `seq` tracking), the clock estimate (to
restart its fit) and the loader (`robot_seconds`, the analysis time axis) all
use this module, so they cannot disagree. Pure: no clock is read here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

WRAP_MS: Final = 1 << 32
WRAP_WINDOW_MS: Final = 10 * 60 * 1000


def is_wrap(last_ms: int, t_ms: int) -> bool:
    """A backwards step from `last_ms` to `t_ms` that is the 32-bit wrap."""
    return last_ms > WRAP_MS - WRAP_WINDOW_MS and t_ms < WRAP_WINDOW_MS


def step_ms(from_ms: int, to_ms: int) -> int:
    """The shortest signed step between two raw `t_ms` values, modulo the 32-bit wrap."""
    d = (to_ms - from_ms) % WRAP_MS
    return d - WRAP_MS if d >= WRAP_MS // 2 else d


@dataclass(slots=True)
class RobotClock:
    """Online unwrapper: raw `t_ms` in, milliseconds since this boot's epoch out."""

    last_raw_ms: int | None = None  # the latest sample on the timeline
    epoch_ms: int = 0  # wraps seen in this boot x 2^32
    reboots: int = 0
    held_ms: int | None = None  # the latest sample, when it was behind the timeline
    behind: bool = False  # whether the latest observed sample was behind the timeline

    def observe(self, t_ms: int) -> tuple[int, bool]:
        """The unwrapped time of `t_ms`, and whether a reboot was confirmed by it.

        A sample behind the timeline sets `behind` (its time is not to be
        trusted): the value returned for it is its place in the current boot.
        A reboot is confirmed on the second sample of the new boot.
        """
        last, held = self.last_raw_ms, self.held_ms
        self.behind = False
        self.held_ms = None
        if last is None or t_ms >= last:
            self.last_raw_ms = t_ms
            return self.epoch_ms + t_ms, False
        if is_wrap(last, t_ms):
            self.epoch_ms += WRAP_MS
            self.last_raw_ms = t_ms
            return self.epoch_ms + t_ms, False
        if held is not None and held <= t_ms:
            self.restart(t_ms)
            return t_ms, True
        self.behind = True
        self.held_ms = t_ms
        return self.epoch_ms + t_ms, False

    def restart(self, t_ms: int) -> None:
        """The robot rebooted (a `BOOT` event, or a backward step that persisted)."""
        if self.last_raw_ms is not None:
            self.reboots += 1
        self.epoch_ms = 0
        self.last_raw_ms = t_ms
        self.held_ms = None
        self.behind = False

    def place(self, t_ms: int) -> int:
        """The unwrapped time of a late frame's `t_ms` on the current timeline (not observed)."""
        last = self.last_raw_ms
        if last is None:
            return self.epoch_ms + t_ms
        return self.epoch_ms + last + step_ms(last, t_ms)


def robot_seconds(t_ms: npt.ArrayLike, host_ns: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """One continuous time axis, in seconds from the first sample, over wraps, glitches, reboots.

    Forward steps and wraps are taken from the robot's clock. A sample behind
    the timeline (by `RobotClock`) is placed by the host-time step from the
    sample before it, and the samples after it continue from the timeline, so
    one glitch neither tears nor stretches the axis; across a reboot the new
    boot continues from there, so the axis never runs backwards.
    """
    ms = np.asarray(t_ms, dtype=np.int64)
    if len(ms) == 0:
        return np.zeros(0)
    host = np.asarray(host_ns, dtype=np.int64)
    last, cur = ms[:-1], ms[1:]
    back = cur < last
    wrap = back & (last > WRAP_MS - WRAP_WINDOW_MS) & (cur < WRAP_WINDOW_MS)
    if not (back & ~wrap).any():
        step = np.where(wrap, cur + WRAP_MS - last, cur - last).astype(np.float64)
        return np.concatenate([[0.0], np.cumsum(step)]) / 1000.0
    out = np.zeros(len(ms))
    clock = RobotClock()
    clock.observe(int(ms[0]))
    base = -float(ms[0])  # axis ms = base + unwrapped ms, for samples on the timeline
    for i in range(1, len(ms)):
        held = clock.held_ms
        unwrapped, rebooted = clock.observe(int(ms[i]))
        if clock.behind:
            out[i] = out[i - 1] + max(float(host[i] - host[i - 1]) / 1e6, 0.0)
            continue
        if rebooted and held is not None:
            base = out[i - 1] - float(held)  # the held sample started this boot
        out[i] = base + float(unwrapped)
    return out / 1000.0


def signed_step_ms(from_ms: npt.ArrayLike, to_ms: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """The shortest signed step between raw `t_ms` values, modulo the 32-bit wrap."""
    d = (np.asarray(to_ms, dtype=np.int64) - np.asarray(from_ms, dtype=np.int64)) % WRAP_MS
    return np.where(d >= WRAP_MS // 2, d - WRAP_MS, d)
