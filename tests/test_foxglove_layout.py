"""The shipped Foxglove layout refers only to topics and fields the trial files have."""

from __future__ import annotations

import json

from recorder import contract

from .conftest import ROOT


def test_layout_topics_and_fields_exist() -> None:
    layout = json.loads((ROOT / "docs" / "foxglove" / "twip-layout.json").read_text())
    paths = []
    for cfg in layout["configById"].values():
        paths += [p["value"] for p in cfg.get("paths", [])]
        if "topicPath" in cfg:
            paths.append(cfg["topicPath"])
        if "imageMode" in cfg:
            assert cfg["imageMode"]["imageTopic"] in contract.CAMERA_TOPICS
    assert paths
    for p in paths:
        topic, _, field = p.partition(".")
        assert topic in contract.JSON_TOPICS, topic
        if field:
            assert field in contract.JSON_TOPICS[topic].schema["properties"], p

    # every panel in the layout tree is configured
    def leaves(node: object) -> list[str]:
        if isinstance(node, str):
            return [node]
        assert isinstance(node, dict)
        return leaves(node["first"]) + leaves(node["second"])

    assert set(leaves(layout["layout"])) == set(layout["configById"])
