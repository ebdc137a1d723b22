"""The trial page's events: the trial's and the robot's, in time order, a repeat merged."""

from __future__ import annotations

import re
from typing import Any

from analysis.loader import Trial
from recorder import contract
from web.numbers import number

_WAYPOINT = re.compile(r"^waypoint_reached:\s*(\d+)$")
_REPEATS = re.compile(r"^robot event (\w+):?\s*(.*)$")  # a trial event repeating a robot one


def _event(r: Any, source: str, kind_col: str) -> dict[str, Any]:
    status = r.get("status")
    return {
        "t_s": number(r.get("t_s")),
        "source": source,
        "kind": str(r.get(kind_col, "")),
        "text": str(r.get("text", "") or ""),
        "status": status if isinstance(status, str) else None,
    }


def trial_events(trial: Trial) -> list[dict[str, Any]]:
    """The trial's and the robot's events, in time order."""
    events = []
    for topic, source, kind_col in (
        (contract.TRIAL_EVENT.name, "trial", "kind"),
        (contract.ROBOT_EVENT.name, "robot", "code"),
    ):
        for _, r in trial.df(topic).iterrows():
            events.append(_event(r, source, kind_col))
    events.sort(key=lambda e: e["t_s"] if e["t_s"] is not None else -1e9)
    return _merged(events)


def _merged(events: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A trial event that repeats a robot event ("robot event TIP: ...", at its time) and
    that robot event become one row, its source "robot → trial", the trial's word for it."""
    robot = [e for e in events if e["source"] == "robot"]
    dropped: set[int] = set()
    for e in events:
        m = _REPEATS.match(e["text"]) if e["source"] == "trial" else None
        if m is None or e["t_s"] is None:
            continue
        for r in robot:
            if (
                id(r) not in dropped
                and r["kind"] == m.group(1)
                and r["t_s"] is not None
                and abs(r["t_s"] - e["t_s"]) <= 0.1
            ):
                dropped.add(id(r))
                e["source"] = f"robot ({r['kind']}) → trial"
                e["text"] = r["text"] or m.group(2)
                break
    out = [e for e in events if id(e) not in dropped]
    for e in out:
        if m := _WAYPOINT.match(e["text"]):  # the planner's raw "waypoint_reached: 0"
            e["text"] = f"waypoint {int(m.group(1)) + 1} reached (index {m.group(1)})"
    return out
