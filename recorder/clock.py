"""Online robot-to-host clock estimate (docs/file-format.md, "Clock").

    host = offset + (1 + drift) * robot + latency,   latency >= 0

The estimator keeps the lower envelope of d = host_receive - robot: the
smallest d in each one-second bin (the sample that met the least latency), and
fits a line d = offset + drift * robot through the recent bin minima. Robot
time follows `recorder.robot_time.RobotClock`: unwrapped across the 32-bit
wrap; a sample behind the timeline is one bad sample (kept out of the fit,
published just after the latest good sample); a reboot (a `BOOT` event, or a backward
step that persists) restarts the fit (the drift estimate is kept: it is a
property of the crystal, not of the boot). A late (reordered) frame is placed
on the current estimate without being observed.

Pure: times are passed in, nothing reads a clock.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from recorder.robot_time import RobotClock

_NS_PER_MS = 1_000_000
_BIN_NS = 1_000_000_000


@dataclass(frozen=True, slots=True)
class ClockState:
    offset_ns: int
    drift_ppm: float
    residual_ms: float
    samples: int
    robot_reboots: int

    def as_dict(self) -> dict[str, float | int]:
        return {
            "offset_ns": self.offset_ns,
            "drift_ppm": self.drift_ppm,
            "residual_ms": self.residual_ms,
            "samples": self.samples,
            "robot_reboots": self.robot_reboots,
        }


class ClockEstimator:
    def __init__(self, window_bins: int = 120, min_span_s: float = 5.0) -> None:
        self._bins: deque[tuple[int, int]] = deque(maxlen=window_bins)
        self._min_span_ns = int(min_span_s * 1e9)
        self._cur_bin: int | None = None
        self._cur_min: tuple[int, int] | None = None  # (robot_ns, d_ns)
        self._robot_clock = RobotClock()
        self.offset_ns: int | None = None
        self.drift = 0.0
        self.residual_ms = 0.0
        self.samples = 0
        self.reboots = 0
        self.last_robot_ms: int | None = None  # unwrapped, of the latest sample

    def unwrap(self, t_ms: int) -> tuple[int, bool]:
        """Unwrapped robot ms for a raw `t_ms`, and whether a reboot was confirmed by it."""
        return self._robot_clock.observe(t_ms)

    def observe(self, t_ms: int, host_ns: int, boot: bool = False) -> int:
        """Take one (robot millis, host receive time) pair; return the sample's host time.

        `boot`: the sample is the robot's `BOOT` event (a reboot when anything
        came before it). A sample behind the timeline is not observed: its host
        time is that of the latest good sample (or its receive time, if earlier).
        """
        rc = self._robot_clock
        if boot:
            before = rc.reboots
            rc.restart(t_ms)
            robot_ms, rebooted = t_ms, rc.reboots > before
        else:
            robot_ms, rebooted = rc.observe(t_ms)
            if rc.behind:  # one bad sample: right after the latest good one, if known
                last = self.last_robot_ms
                if last is None or self.offset_ns is None:
                    return host_ns
                return min(host_ns, self.to_host_ns(last * _NS_PER_MS))
        self.last_robot_ms = robot_ms
        if rebooted:
            self.reboots += 1
            self._bins.clear()
            self._cur_bin = None
            self._cur_min = None
            self.offset_ns = None
        robot_ns = robot_ms * _NS_PER_MS
        d = host_ns - robot_ns
        self.samples += 1
        b = host_ns // _BIN_NS
        if self._cur_bin != b:
            if self._cur_min is not None:
                self._bins.append(self._cur_min)
                self._fit()
            self._cur_bin = b
            self._cur_min = (robot_ns, d)
        elif self._cur_min is not None and d < self._cur_min[1]:
            self._cur_min = (robot_ns, d)
        cand = d - int(self.drift * robot_ns)
        if self.offset_ns is None or (len(self._bins) < 2 and cand < self.offset_ns):
            self.offset_ns = cand
        return min(host_ns, self.to_host_ns(robot_ns))

    def place(self, t_ms: int, host_ns: int) -> int:
        """The host time of a late (reordered) frame, under the current estimate; not observed."""
        if self.offset_ns is None:
            return host_ns
        return min(host_ns, self.to_host_ns(self._robot_clock.place(t_ms) * _NS_PER_MS))

    def to_host_ns(self, robot_ns: int) -> int:
        """Host time of a robot time (of the current boot) under the current estimate."""
        off = self.offset_ns if self.offset_ns is not None else 0
        # integer sum: a float near 1.7e18 ns has a 256 ns step, which would reorder
        # samples read in one burst when they are sorted by publish time
        return off + int((1.0 + self.drift) * robot_ns)

    def to_robot_ms(self, host_ns: int) -> float | None:
        """Robot ms (current boot, unwrapped) at a host time, under the current estimate."""
        if self.offset_ns is None:
            return None
        return (host_ns - self.offset_ns) / (1.0 + self.drift) / 1e6

    def _fit(self) -> None:
        pts = self._bins
        if len(pts) < 2 or pts[-1][0] - pts[0][0] < self._min_span_ns:
            # Too short to see drift: offset from the lowest point, drift kept.
            lo = min(pts, key=lambda p: p[1] - self.drift * p[0])
            self.offset_ns = int(lo[1] - self.drift * lo[0])
            return
        n = len(pts)
        x0 = pts[0][0]
        xs = [(p[0] - x0) / 1e9 for p in pts]  # seconds, for conditioning
        ys = [float(p[1] - pts[0][1]) for p in pts]
        mx = sum(xs) / n
        my = sum(ys) / n
        sxx = sum((x - mx) ** 2 for x in xs)
        if sxx <= 0:
            return
        slope = sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sxx  # ns/s
        icpt = my - slope * mx
        res = [y - (icpt + slope * x) for x, y in zip(xs, ys, strict=True)]
        # Lower envelope: move the line down to the lowest residual.
        icpt += min(res)
        self.residual_ms = (sum(r * r for r in res) / n) ** 0.5 / 1e6
        self.drift = slope / 1e9
        self.offset_ns = int(pts[0][1] + icpt - self.drift * x0)

    def state(self) -> ClockState:
        return ClockState(
            self.offset_ns or 0,
            self.drift * 1e6,
            self.residual_ms,
            self.samples,
            self.reboots,
        )
