"""The planner's decisions on a table of cases; the command gate; the failsafe."""

from __future__ import annotations

import pytest

from ccu.planner import (
    NAVIGATION,
    CommandGate,
    Failsafe,
    Mission,
    MissionError,
    Planner,
    Waypoint,
    wrap_deg,
)

from .conftest import ROOT


def planner(*wps: Waypoint) -> Planner:
    return Planner(Mission(tuple(wps)))


@pytest.mark.parametrize(
    ("heading", "target", "cmd"),
    [
        (0.0, (100.0, 0.0), "F"),  # straight ahead
        (0.0, (0.0, 100.0), "R"),  # target clockwise (y down): turn right
        (0.0, (0.0, -100.0), "L"),
        (179.0, (-100.0, -5.0), "F"),  # target at -177 deg: 4 deg away across +-180
        (-179.0, (-100.0, 5.0), "F"),
        (170.0, (-100.0, -60.0), "R"),  # -149 deg is 39 deg clockwise of 170, not 319 ccw
        (-170.0, (-100.0, 60.0), "L"),
    ],
)
def test_heading_decisions_wrap_around(
    heading: float, target: tuple[float, float], cmd: str
) -> None:
    p = planner(Waypoint(*target))
    assert p.step(0.0, 0.0, 0.0, heading).command == cmd


def test_e_psi_definition() -> None:
    d = planner(Waypoint(0.0, 100.0)).step(0.0, 0.0, 0.0, 170.0)
    assert d.e_psi_deg == pytest.approx(wrap_deg(90 - 170))
    assert d.e_d_cm == pytest.approx(100.0)


def test_turn_hysteresis() -> None:
    p = planner(Waypoint(100.0, 0.0))
    assert p.step(0, 0, 0, 30.0).command == "L"  # 30 > 25: start turning
    assert p.step(0.1, 0, 0, 15.0).command == "L"  # still above 8: keep turning
    assert p.step(0.2, 0, 0, 5.0).command == "F"  # below 8: drive
    assert p.step(0.3, 0, 0, 20.0).command == "F"  # below 25: keep driving


def test_arrival_actions_and_completion() -> None:
    p = planner(Waypoint(10.0, 0.0, ("grip", "lift")), Waypoint(50.0, 0.0))
    d = p.step(0.0, 5.0, 0.0, 0.0)  # 5 cm away: arrived
    assert d.command == "S" and "waypoint_reached: 0" in d.events and d.state == "action"
    assert p.step(0.2, 5, 0, 0).command == "S"  # settling
    assert p.step(0.6, 5, 0, 0).command == "G"
    assert p.step(1.0, 5, 0, 0).command == "S"  # dwell after grip
    assert p.step(1.7, 5, 0, 0).command == "U"
    assert p.step(3.3, 5, 0, 0).command == "F"  # actions done: on to waypoint 1
    d = p.step(9.0, 47.0, 0.0, 0.0)
    assert d.command == "S" and "mission_complete" in d.events and p.done


def test_command_gate_sends_on_change_and_keeps_alive() -> None:
    g = CommandGate(keepalive_s=1.0)
    assert g.offer("F", 0.0) and not g.offer("F", 0.5) and g.offer("F", 1.0)
    assert g.offer("L", 1.1) and g.offer("G", 1.2) and not g.offer("G", 5.0)


def test_failsafe_marker_unseen_and_frames_stopped() -> None:
    f = Failsafe(0.5)
    f.frame(0.0, True)
    assert f.reason(0.4) is None
    f.frame(0.45, False)
    assert f.reason(0.49) is None
    f.frame(0.55, False)
    assert "unseen" in (f.reason(0.55) or "")
    f.frame(0.6, True)
    assert f.reason(1.0) is None
    assert "no camera frame" in (f.reason(1.2) or "")


def test_mission_files(tmp_path) -> None:  # type: ignore[no-untyped-def]
    m = Mission.load(ROOT / "docs" / "missions" / "navigation.toml")
    assert m == NAVIGATION
    j = tmp_path / "m.json"
    j.write_text('{"waypoints": [{"x_cm": 1, "y_cm": 2, "actions": ["lift"]}]}')
    assert Mission.load(j).waypoints[0].actions == ("lift",)
    j.write_text('{"waypoints": [{"x_cm": 1, "y_cm": 2, "actions": ["dance"]}]}')
    with pytest.raises(MissionError, match="unknown action 'dance'"):
        Mission.load(j)
    with pytest.raises(MissionError, match="cannot read"):
        Mission.load(tmp_path / "none.toml")
