"""The live Foxglove layout (docs/foxglove/twip-live-layout.json) names only what a trial has."""

from __future__ import annotations

import json

from recorder import contract

from .conftest import ROOT


def _leaves(node: object) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert isinstance(node, dict)
    return _leaves(node["first"]) + _leaves(node["second"])


def test_live_layout_plots_pitch_and_both_pwm_shows_the_camera_and_raw_messages() -> None:
    layout = json.loads((ROOT / "docs" / "foxglove" / "twip-live-layout.json").read_text())
    cfg = layout["configById"]
    assert set(_leaves(layout["layout"])) == set(cfg)
    paths = [p["value"] for c in cfg.values() for p in c.get("paths", [])]
    assert {"/robot/telemetry.pitch_deg", "/robot/telemetry.pwm_left"} <= set(paths)
    assert "/robot/telemetry.pwm_right" in paths
    for p in paths:
        topic, _, field = p.partition(".")
        assert field in contract.JSON_TOPICS[topic].schema["properties"], p
    raw = [c["topicPath"] for k, c in cfg.items() if k.startswith("RawMessages!")]
    assert raw and all(t in contract.JSON_TOPICS for t in raw)
    images = [c["imageMode"]["imageTopic"] for k, c in cfg.items() if k.startswith("Image!")]
    assert images == [contract.CAMERA_VIDEO_TOPIC]  # H.264, the recorder's default codec
    # live: the plots follow the newest data
    assert all(c["followingViewWidth"] > 0 for k, c in cfg.items() if k.startswith("Plot!"))
