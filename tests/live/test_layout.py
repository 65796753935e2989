"""The Foxglove layout in docs/ is the one the code writes, and shows what the server serves."""

from __future__ import annotations

import json

from dsip_ros.live import layout, server
from tests.conftest import REPO_ROOT

LAYOUT_FILE = REPO_ROOT / "docs" / "foxglove-layout.json"


def test_the_layout_file_is_the_generated_layout():
    assert LAYOUT_FILE.read_text() == layout.layout_json(), (
        "docs/foxglove-layout.json is out of date: "
        "python -m dsip_ros.live.layout > docs/foxglove-layout.json")


def test_the_layout_shows_the_scene_topics_and_logs_the_planner_status():
    text = json.loads(LAYOUT_FILE.read_text())
    three_d, log = (item["content"] for item in text["content"]["items"])
    assert three_d["panelType"] == "ThreeDee" and log["panelType"] == "Log"
    assert set(three_d["config"]["topics"]) == {server.STATIC_TOPIC, server.VEHICLES_TOPIC,
                                                server.TRAJECTORIES_TOPIC}
    assert three_d["config"]["followTf"] == "junction"
    assert log["config"]["topicToRender"] == server.STATUS_TOPIC
