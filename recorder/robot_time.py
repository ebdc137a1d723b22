"""Robot time: the one rule for unwrapping `millis()` and telling a wrap from a reboot.

The robot's `t_ms` is an unsigned 32-bit `millis()`: it wraps after 2^32 ms
(49.7 days) and restarts near 0 when the robot reboots. A backwards step is a
wrap when the previous value lay in the last `WRAP_WINDOW_MS` before 2^32 and
the new one in the first `WRAP_WINDOW_MS` after 0; any other backwards step is
a reboot. The decoder (to reset its `seq` tracking), the clock estimate (to
restart its fit) and the loader (to build the analysis time axis) all ask this
module, so they cannot disagree (docs/protocol.md, "Robot time").

Pure: no clock is read here.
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


def is_reboot(last_ms: int | None, t_ms: int) -> bool:
    """A backwards step that is not the wrap: `millis()` restarted."""
    return last_ms is not None and t_ms < last_ms and not is_wrap(last_ms, t_ms)


@dataclass(slots=True)
class RobotClock:
    """Online unwrapper: raw `t_ms` in, milliseconds since this boot's epoch out."""

    last_raw_ms: int | None = None
    epoch_ms: int = 0  # wraps seen in this boot x 2^32
    reboots: int = 0

    def observe(self, t_ms: int) -> tuple[int, bool]:
        """The unwrapped time of `t_ms`, and whether the robot rebooted before it."""
        last = self.last_raw_ms
        rebooted = False
        if last is not None and t_ms < last:
            if is_wrap(last, t_ms):
                self.epoch_ms += WRAP_MS
            else:
                rebooted = True
                self.reboots += 1
                self.epoch_ms = 0
        self.last_raw_ms = t_ms
        return self.epoch_ms + t_ms, rebooted


def robot_seconds(t_ms: npt.ArrayLike, host_ns: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """One continuous time axis, in seconds from the first sample, over wraps and reboots.

    Forward steps and wraps are taken from the robot's clock; across a reboot
    (by `is_reboot`) the step is the host-time step between the two samples,
    so the axis neither tears nor runs backwards.
    """
    ms = np.asarray(t_ms, dtype=np.int64)
    if len(ms) == 0:
        return np.zeros(0)
    last, cur = ms[:-1], ms[1:]
    back = cur < last
    wrap = back & (last > WRAP_MS - WRAP_WINDOW_MS) & (cur < WRAP_WINDOW_MS)
    reboot = back & ~wrap
    step = np.where(wrap, cur + WRAP_MS - last, cur - last).astype(np.float64)
    host_ms = np.diff(np.asarray(host_ns, dtype=np.int64)) / 1e6
    step = np.where(reboot, np.maximum(host_ms, 0.0), step)
    return np.concatenate([[0.0], np.cumsum(step)]) / 1000.0


def signed_step_ms(from_ms: npt.ArrayLike, to_ms: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """The shortest signed step between raw `t_ms` values, modulo the 32-bit wrap."""
    d = (np.asarray(to_ms, dtype=np.int64) - np.asarray(from_ms, dtype=np.int64)) % WRAP_MS
    return np.where(d >= WRAP_MS // 2, d - WRAP_MS, d)
