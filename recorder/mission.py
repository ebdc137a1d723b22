"""Mission files: the waypoints a CCU drives through and the actions at each.

A mission is TOML or JSON (docs/ccu.md, "Mission files"):

    name = "square"
    start_cm = [40, 200]          # optional: where the robot starts
    start_heading_deg = -90       # optional
    payload_marker_id = 5         # optional: the payload's ArUco id
    [[waypoints]]
    x_cm = 110
    y_cm = 70
    actions = ["grip", "lift"]    # optional: grip, lift, release, lower

Its waypoints become the trial's `plan` metadata. The format lives here, at
the bottom, because the simulator (placing the robot and the payload), the
CCU (planning) and the analysis (path error) all read it.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from recorder.errors import MissionError, os_reason
from recorder.metadata import PlanMeta

# action -> (command byte, dwell in seconds after it)
ACTIONS: dict[str, tuple[str, float]] = {
    "grip": ("G", 1.0),
    "lift": ("U", 1.5),
    "release": ("O", 1.0),
    "lower": ("D", 1.0),
}


@dataclass(frozen=True)
class Waypoint:
    x_cm: float
    y_cm: float
    actions: tuple[str, ...] = ()
    name: str = ""


@dataclass(frozen=True)
class Mission:
    waypoints: tuple[Waypoint, ...]
    start_cm: tuple[float, float] | None = None
    start_heading_deg: float | None = None
    name: str = "mission"
    arrive_cm: float = 6.0
    turn_on_deg: float = 25.0
    turn_off_deg: float = 8.0
    payload_marker_id: int | None = None

    def plan_metadata(self) -> dict[str, str]:
        """The trial's `plan` record."""
        wps = tuple((w.x_cm, w.y_cm) for w in self.waypoints)
        return PlanMeta(wps, self.start_cm, self.name).to_record()

    @staticmethod
    def from_dict(d: dict[str, Any], source: str = "mission") -> Mission:
        try:
            wps = []
            for i, w in enumerate(d["waypoints"]):
                acts = tuple(w.get("actions", ()))
                bad = [a for a in acts if a not in ACTIONS]
                if bad:
                    raise MissionError(
                        f"{source}: waypoint {i + 1}: unknown action {bad[0]!r} "
                        f"(grip, lift, release, lower)"
                    )
                wps.append(
                    Waypoint(float(w["x_cm"]), float(w["y_cm"]), acts, str(w.get("name", "")))
                )
            if not wps:
                raise MissionError(f"{source}: no waypoints")
            start = d.get("start_cm")
            return Mission(
                tuple(wps),
                (float(start[0]), float(start[1])) if start else None,
                float(d["start_heading_deg"]) if "start_heading_deg" in d else None,
                str(d.get("name", Path(source).stem)),
                float(d.get("arrive_cm", 6.0)),
                float(d.get("turn_on_deg", 25.0)),
                float(d.get("turn_off_deg", 8.0)),
                int(d["payload_marker_id"]) if "payload_marker_id" in d else None,
            )
        except MissionError:
            raise
        except (KeyError, TypeError, ValueError, IndexError) as e:
            raise MissionError(f"{source}: not a mission ({type(e).__name__}: {e})") from e

    @staticmethod
    def load(path: str | Path) -> Mission:
        p = Path(path)
        try:
            text = p.read_text()
        except OSError as e:
            raise MissionError(f"cannot read mission {p}: {os_reason(e)}") from e
        try:
            d = tomllib.loads(text) if p.suffix.lower() == ".toml" else json.loads(text)
        except (tomllib.TOMLDecodeError, json.JSONDecodeError) as e:
            raise MissionError(f"{p}: {e}") from e
        return Mission.from_dict(d, str(p))


# The paper's course (docs/missions/navigation.toml holds the same).
NAVIGATION = Mission(
    (
        Waypoint(40.0, 130.0, (), "leave the start box"),
        Waypoint(110.0, 70.0, ("grip", "lift"), "payload"),
        Waypoint(190.0, 110.0, (), "turn point"),
        Waypoint(190.0, 190.0, ("release",), "goal"),
    ),
    start_cm=(40.0, 200.0),
    start_heading_deg=-90.0,
    name="navigation",
    payload_marker_id=5,
)
