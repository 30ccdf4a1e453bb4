"""Unknown parameter names: where an override came from decides whether a node refuses it."""

from __future__ import annotations

from typing import Any

from agv_msgs_py.param_overrides import (
    UnknownParametersError,
    missing_section,
    node_pattern_matches,
    params_file_sections,
    ros_argument_sources,
    unknown_overrides,
)

EKF_DECLARED = ["initial_x_m", "initial_y_m", "robot.wheel_radius_m", "robot.laser_frame"]
RECORD_DECLARED = ["output", "topics"]

STACK: dict[str, Any] = {
    "/**": {"ros__parameters": {"robot": {"wheel_radius_m": 0.1, "laser_frame": "laser"},
                                "pose_topic": "/slam/odom"}},
    "ekf_slam": {"ros__parameters": {"initial_x_m": 0.0, "initail_y_m": -3.0}},
    "record": {"ros__parameters": {"output": "x.mcap"}},
}


def _files(**docs: Any) -> Any:
    return lambda path: docs[path]


def test_ros_arguments_are_split_into_cli_names_and_params_files() -> None:
    src = ros_argument_sources(["exe", "--help-not", "--ros-args", "-r", "__node:=a", "-p",
                                "k1:=2.0", "--params-file", "f.yaml", "-p", "ekf_slam:x:=1",
                                "--", "-p", "ignored:=1", "--ros-args", "--param", "y:=[1,2]"])
    assert src.cli == [(None, "k1"), ("ekf_slam", "x"), (None, "y")]
    assert src.params_files == ["f.yaml"]


def test_node_patterns_follow_rcl_wildcards() -> None:
    assert node_pattern_matches("/**", "/agv1/ekf_slam")
    assert node_pattern_matches("ekf_slam", "/ekf_slam")
    assert not node_pattern_matches("ekf_slam", "/agv1/ekf_slam")  # bare = root namespace
    assert node_pattern_matches("/**/ekf_slam", "/agv1/ekf_slam")
    assert node_pattern_matches("/**/ekf_slam", "/ekf_slam")
    assert node_pattern_matches("/agv1/*", "/agv1/ekf_slam")
    assert not node_pattern_matches("/agv1/*", "/agv2/ekf_slam")
    assert not node_pattern_matches("/agv1/*", "/agv1/x/ekf_slam")


def test_nested_namespace_sections_are_flattened() -> None:
    doc = {"agv1": {"ekf_slam": {"ros__parameters": {"a": 1, "robot": {"b": 2}}}}}
    assert params_file_sections(doc) == [("agv1/ekf_slam", ["a", "robot.b"])]


def test_a_typo_in_the_nodes_own_section_is_refused_but_another_nodes_key_is_not() -> None:
    src = ros_argument_sources(["exe", "--ros-args", "--params-file", "s.yaml"])
    overridden = ["initial_x_m", "initail_y_m", "robot.wheel_radius_m", "robot.laser_frame",
                  "pose_topic", "use_sim_time"]
    assert unknown_overrides("/ekf_slam", EKF_DECLARED, overridden, src,
                             _files(**{"s.yaml": STACK})) == ["initail_y_m"]
    # record takes no robot description: the /** robot.* keys and pose_topic are not its own
    assert unknown_overrides("/record", RECORD_DECLARED,
                             ["output", "robot.wheel_radius_m", "robot.laser_frame",
                              "pose_topic"], src, _files(**{"s.yaml": STACK})) == []


def test_a_typo_in_a_wildcard_group_the_node_declares_is_refused() -> None:
    doc = {"/**": {"ros__parameters": {"robot": {"whel_radius_m": 0.1}}}}
    src = ros_argument_sources(["exe", "--ros-args", "--params-file", "w.yaml"])
    assert unknown_overrides("/ekf_slam", EKF_DECLARED, ["robot.whel_radius_m"], src,
                             _files(**{"w.yaml": doc})) == ["robot.whel_radius_m"]
    assert unknown_overrides("/record", RECORD_DECLARED, ["robot.whel_radius_m"], src,
                             _files(**{"w.yaml": doc})) == []


def test_command_line_names_must_be_declared_unless_scoped_to_another_node() -> None:
    src = ros_argument_sources(["exe", "--ros-args", "-p", "whel_radius_m:=0.2",
                                "-p", "other:bogus:=1", "-p", "use_sim_time:=true",
                                "-p", "qos_overrides./scan.subscription.depth:=5"])
    overridden = ["whel_radius_m", "use_sim_time", "qos_overrides./scan.subscription.depth"]
    assert unknown_overrides("/ekf_slam", EKF_DECLARED, overridden, src, _files()) == [
        "whel_radius_m"]


def test_an_override_no_source_explains_is_refused() -> None:
    assert unknown_overrides("/ekf_slam", EKF_DECLARED, ["mystery"],
                             ros_argument_sources(["exe"]), _files()) == ["mystery"]


def test_the_error_names_every_unknown_parameter_on_one_line() -> None:
    err = UnknownParametersError("ekf_slam", ["initail_y_m", "whel_radius_m"])
    assert isinstance(err, ValueError) and err.parameter == "initail_y_m"
    text = str(err)
    assert "\n" not in text and "'initail_y_m', 'whel_radius_m'" in text and "ekf_slam" in text


def test_a_params_file_without_a_section_for_the_node_is_named() -> None:
    src = ros_argument_sources(["exe", "--ros-args", "--params-file", "s.yaml"])
    files = _files(**{"s.yaml": STACK})
    assert missing_section("/ekf_slam", src, files) is None
    # a plain key is the root namespace's node: named, with the key that applies anywhere
    reason = missing_section("/agv1/ekf_slam", src, files)
    assert reason is not None and "'ekf_slam' (s.yaml)" in reason and "'/**/ekf_slam'" in reason
    # the wildcard applies to a node the file does not name: no warning
    assert missing_section("/agv1/backstepping_tracker", src, files) is None
    # a file of other nodes' sections only
    others = {"record": {"ros__parameters": {"output": "x.mcap"}}}
    reason = missing_section("/ekf_slam", src, _files(**{"s.yaml": others}))
    assert reason is not None and "running on defaults" in reason
    any_ns = {"/**/ekf_slam": {"ros__parameters": {"initial_x_m": 1.0}}}
    assert missing_section("/agv1/ekf_slam", src, _files(**{"s.yaml": any_ns})) is None
    assert missing_section("/agv1/ekf_slam", ros_argument_sources(["exe"]), files) is None


def test_every_shipped_params_file_keys_its_nodes_for_any_namespace() -> None:
    """A node started by hand in a namespace with a shipped file gets its section."""
    from pathlib import Path

    import yaml

    root = Path(__file__).resolve().parents[2]
    files = [*root.glob("*/config/*.yaml"), *root.glob("bringup/*.yaml")]
    checked = 0
    for path in files:
        doc = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
        sections = [p for p, _ in params_file_sections(doc)]
        if not sections:
            continue  # not a ROS params file (a world, a map)
        checked += 1
        for pattern in sections:
            assert pattern == "/**" or pattern.startswith("/**/"), (path.name, pattern)
            if pattern != "/**":
                assert node_pattern_matches(pattern, "/agv1" + pattern[3:]), (path, pattern)
    assert checked >= 9
