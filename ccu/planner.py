"""Waypoint navigation from distance and heading error: a pure state machine.

    e_d   = sqrt((x_t - x_r)^2 + (y_t - y_r)^2)
    e_psi = atan2(sin(psi_t - psi_r), cos(psi_t - psi_r)),  psi_t = atan2(y_t - y_r, x_t - x_r)

Headings are in the arena frame (x right, y down, clockwise positive), so a
positive e_psi means the target is clockwise of the robot: turn right (`R`).
Thresholds have hysteresis: turning starts above `turn_on_deg` and stops
below `turn_off_deg`; a waypoint is reached inside `arrive_cm`. At a waypoint
the mission's actions run in order (grip `G`, lift `U`, release `O`, lower
`D`), each followed by a dwell. No I/O, no clock: time and pose are inputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from recorder.errors import MissionError
from recorder.mission import ACTIONS, NAVIGATION, Mission, Waypoint

__all__ = [
    "ACTIONS",
    "NAVIGATION",
    "CommandGate",
    "Decision",
    "Failsafe",
    "Mission",
    "MissionError",
    "Planner",
    "Waypoint",
]


def wrap_deg(a: float) -> float:
    r = math.radians(a)
    return math.degrees(math.atan2(math.sin(r), math.cos(r)))


@dataclass(frozen=True)
class Decision:
    command: str  # F, L, R, S or an action byte
    reason: str
    state: str  # turn, drive, arrived, action, done, lost
    waypoint_index: int
    x_cm: float
    y_cm: float
    e_d_cm: float
    e_psi_deg: float
    events: tuple[str, ...] = ()  # "waypoint_reached: <i>", "mission_complete"


@dataclass
class Planner:
    mission: Mission
    index: int = 0
    state: str = "drive"
    _actions: list[tuple[str, float]] = field(default_factory=list)
    _action_until: float = 0.0
    done: bool = False

    def step(self, t: float, x: float, y: float, heading_deg: float) -> Decision:
        m = self.mission
        if self.done:
            last = m.waypoints[-1]
            return Decision(
                "S",
                "mission complete",
                "done",
                len(m.waypoints) - 1,
                last.x_cm,
                last.y_cm,
                0.0,
                0.0,
            )
        wp = m.waypoints[self.index]
        dx, dy = wp.x_cm - x, wp.y_cm - y
        e_d = math.hypot(dx, dy)
        e_psi = wrap_deg(math.degrees(math.atan2(dy, dx)) - heading_deg)
        events: list[str] = []
        if self.state == "action":
            if t < self._action_until:
                return Decision(
                    "S",
                    "waiting for the action",
                    "action",
                    self.index,
                    wp.x_cm,
                    wp.y_cm,
                    e_d,
                    e_psi,
                )
            if self._actions:
                name, dwell = self._actions.pop(0)
                self._action_until = t + dwell
                return Decision(
                    ACTIONS[name][0],
                    f"action {name}",
                    "action",
                    self.index,
                    wp.x_cm,
                    wp.y_cm,
                    e_d,
                    e_psi,
                )
            return self._advance(t, x, y, heading_deg, events)
        if e_d <= m.arrive_cm:
            events.append(f"waypoint_reached: {self.index}")
            if wp.actions:
                self.state = "action"
                self._actions = [(a, ACTIONS[a][1]) for a in wp.actions]
                self._action_until = t + 0.5  # let it stop before acting
                return Decision(
                    "S",
                    f"reached waypoint {self.index}",
                    "action",
                    self.index,
                    wp.x_cm,
                    wp.y_cm,
                    e_d,
                    e_psi,
                    tuple(events),
                )
            return self._advance(t, x, y, heading_deg, events)
        if self.state == "turn" and abs(e_psi) < m.turn_off_deg:
            self.state = "drive"
        elif self.state != "turn" and abs(e_psi) > m.turn_on_deg:
            self.state = "turn"
        if self.state == "turn":
            cmd = "R" if e_psi > 0 else "L"
            reason = f"heading error {e_psi:+.1f} deg"
        else:
            self.state = "drive"
            cmd = "F"
            reason = f"distance {e_d:.1f} cm"
        return Decision(
            cmd, reason, self.state, self.index, wp.x_cm, wp.y_cm, e_d, e_psi, tuple(events)
        )

    def _advance(self, t: float, x: float, y: float, h: float, events: list[str]) -> Decision:
        self.index += 1
        self.state = "drive"
        if self.index >= len(self.mission.waypoints):
            self.done = True
            self.index = len(self.mission.waypoints) - 1
            events.append("mission_complete")
            wp = self.mission.waypoints[-1]
            return Decision(
                "S",
                "mission complete",
                "done",
                self.index,
                wp.x_cm,
                wp.y_cm,
                0.0,
                0.0,
                tuple(events),
            )
        d = self.step(t, x, y, h)
        return Decision(
            d.command,
            d.reason,
            d.state,
            d.waypoint_index,
            d.x_cm,
            d.y_cm,
            d.e_d_cm,
            d.e_psi_deg,
            tuple(events) + d.events,
        )


@dataclass
class CommandGate:
    """Send a command when it changes, and re-send the drive command as a keep-alive."""

    keepalive_s: float = 1.0
    last: str | None = None
    last_sent_t: float = -1e9

    def offer(self, cmd: str, t: float) -> bool:
        if cmd != self.last or (cmd in "FBLRS" and t - self.last_sent_t >= self.keepalive_s):
            self.last = cmd
            self.last_sent_t = t
            return True
        return False


@dataclass
class Failsafe:
    """Stop the robot when its marker is unseen or frames stop, for `timeout_s`."""

    timeout_s: float = 0.5
    last_seen: float | None = None
    last_frame: float | None = None
    started: float | None = None  # when watching began (no frame at all is a fault too)

    def frame(self, t: float, robot_seen: bool) -> None:
        self.last_frame = t
        if robot_seen:
            self.last_seen = t

    def reason(self, t: float) -> str | None:
        if self.last_frame is None:
            if self.started is not None and t - self.started > self.timeout_s:
                return f"no camera frame for {t - self.started:.2f} s since the start"
            return None
        if t - self.last_frame > self.timeout_s:
            return f"no camera frame for {t - self.last_frame:.2f} s"
        if self.last_seen is not None and t - self.last_seen > self.timeout_s:
            return f"robot marker unseen for {t - self.last_seen:.2f} s"
        if self.last_seen is None and self.last_frame is not None:
            return "robot marker not seen yet"
        return None
