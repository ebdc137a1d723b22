"""The plug-in registry: sources and participants found by name, composed by record()."""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import pytest

from recorder import plugins
from recorder.errors import ConfigError, PluginError
from recorder.session import RecordOptions, record


def test_twip_registers_its_own_parts_by_entry_point() -> None:
    assert "sim" in plugins.names("links")
    assert {"sim", "opencv"} <= set(plugins.names("cameras"))
    assert {"ccu", "rerun"} <= set(plugins.names("participants"))
    assert plugins.find("links", "/dev/ttyUSB0") is None  # a device: the serial built-in


def test_an_unknown_name_lists_what_is_installed() -> None:
    with pytest.raises(PluginError, match=r"no twip\.cameras plug-in named 'x'.*opencv"):
        plugins.get("cameras", "x")


class Probe:
    """A participant that ends the trial after a few loop turns and records what it saw."""

    name = "probe"
    seen: ClassVar[dict[str, Any]] = {}

    def __init__(self, ctx: plugins.TrialContext) -> None:
        self.ctx, self.turns = ctx, 0

    def __enter__(self) -> Probe:
        Probe.seen["entered"] = True
        return self

    def __exit__(self, *exc: object) -> None:
        Probe.seen["exited"] = True

    def start(self, ctx: plugins.TrialContext) -> None:
        Probe.seen["file_open_at_start"] = ctx.recorder is not None and ctx.path is not None

    def check(self) -> tuple[str, str] | None:
        self.turns += 1
        return ("ok", "the probe ended it") if self.turns > 20 else None

    def stop(self) -> None:
        Probe.seen["s_sent_before_stop"] = "S" in self.ctx.commands

    def result(self) -> int:
        return self.turns

    def summary(self) -> str | None:
        return "probe: done"


def test_a_registered_participant_takes_part_and_ends_the_trial(tmp_path: Path) -> None:
    Probe.seen.clear()
    plugins.register("participants", "probe", Probe)
    try:
        res = record(RecordOptions(port="loop://", out=tmp_path, status=False, duration=30))
    finally:
        plugins.unregister("participants", "probe")
    assert res.reason == "the probe ended it" and res.status == "ok"
    assert res.participants["probe"] > 20 and "probe: done" in res.summaries
    assert Probe.seen == {
        "entered": True,
        "file_open_at_start": True,
        "s_sent_before_stop": True,
        "exited": True,
    }
    assert res.path.exists() and res.commands_sent[-1] == "S"


def test_a_failing_link_plugin_leaves_nothing_behind(tmp_path: Path) -> None:
    closed: list[str] = []

    class Broken:
        port = "/nonexistent/tty"
        source_label, robot_id = "robot", ""
        default_duration_s = max_mission_s = None
        default_mission = None

        def __init__(self, ctx: plugins.TrialContext) -> None:
            pass

        def __enter__(self) -> Broken:
            return self

        def __exit__(self, *exc: object) -> None:
            closed.append("link source")

    plugins.register("links", "broken", Broken)
    try:
        with pytest.raises(Exception, match="/nonexistent/tty"):
            record(RecordOptions(port="broken", out=tmp_path / "t", status=False))
    finally:
        plugins.unregister("links", "broken")
    assert closed == ["link source"]
    assert not list(tmp_path.rglob("*.mcap"))


def test_sim_camera_without_the_sim_robot_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="--camera sim needs --port sim"):
        record(RecordOptions(port="loop://", camera="sim", out=tmp_path, status=False))
    assert not list(tmp_path.rglob("*.mcap"))
