"""The committed parameter reference matches the code that declares the parameters."""

from __future__ import annotations

from pathlib import Path

from bringup import param_reference

REPO = Path(__file__).resolve().parents[1]


def test_parameter_reference_is_current() -> None:
    committed = (REPO / "docs" / "parameters.md").read_text(encoding="utf-8")
    assert committed == param_reference.reference(), (
        "docs/parameters.md is stale: run `python bringup/param_reference.py --write`")


def test_every_node_section_lists_its_parameters() -> None:
    text = param_reference.reference()
    for _, exe, _ in param_reference.NODES:
        assert f"## `{exe}`" in text
    # spot checks against the code's defaults
    assert "| `robot.wheel_radius_m` | float | 0.1 |" in text
    assert text.count("| `robot.wheel_radius_m` |") == 1  # the robot description: one table
    assert "| `k2` |" in text and "| `pose_timeout_s` |" in text


def test_foxglove_layout_shows_the_stack_in_map() -> None:
    """docs/foxglove_layout.json: a 3D panel in ``map`` with the scan, the SLAM landmarks and
    ellipses, both paths, the world and the AGV footprint — topics spelled as the stack does."""
    import json

    from agv_msgs_py import conventions as cv

    layout = json.loads((REPO / "docs" / "foxglove_layout.json").read_text(encoding="utf-8"))
    panels = layout["configById"]
    (three_d,) = [cfg for pid, cfg in panels.items() if pid.startswith("3D!")]
    assert three_d["followTf"] == cv.FRAME_MAP
    shown = {t for t, c in three_d["topics"].items() if c.get("visible")}
    assert shown == {cv.TOPIC_SCAN, cv.TOPIC_SLAM_MARKERS, cv.TOPIC_SLAM_PATH,
                     cv.TOPIC_REFERENCE_PATH, cv.TOPIC_WORLD_MARKERS, cv.TOPIC_ROBOT_FOOTPRINT}
    assert {f"frame:{f}" for f in (cv.FRAME_MAP, cv.FRAME_ODOM, cv.FRAME_BASE_LINK,
                                   cv.FRAME_LASER)} <= set(three_d["transforms"])

    def leaves(node: object) -> list[str]:
        if isinstance(node, str):
            return [node]
        assert isinstance(node, dict)
        return leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(panels)  # every panel placed once
    assert panels["Plot!agverr"]["paths"][0]["value"].startswith(cv.TOPIC_TRACKING_ERROR + ".")
    assert panels["RawMessages!agvstatus"]["topicPath"] == cv.TOPIC_SLAM_STATUS
    urdf = [lay for lay in three_d["layers"].values() if lay["layerId"] == "foxglove.Urdf"]
    assert [(u["sourceType"], u["topic"]) for u in urdf] == [("topic",
                                                             cv.TOPIC_ROBOT_DESCRIPTION)]
