"""One robot description: declared once, set once in the stack's ``/**`` section, read by all.

The pure tests check the declarations (every node's robot parameters are the fields of
``RobotDescription``, under ``robot.``, and nothing else names the wheels, the joints or the
laser mount) and the params file (``/**`` alone sets them and reaches every node's config).
The integration test starts agv_sim, ekf_slam and backstepping_tracker with a ``/**`` file
and reads the values back from what each node built from its config.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Any

import pytest
import yaml

from agv_msgs_py.config import config_from_mapping, load_ros_parameters, parameter_fields
from agv_msgs_py.robot_description import ROBOT_FIELD, RobotDescription
from bringup import param_reference
from bringup import supervisor as sv

ROBOT_NODES = ("agv_sim", "landmark_detector", "ekf_slam", "backstepping_tracker", "robot_state")
#: Words of a parameter that describes the robot's body (old and new spellings).
GEOMETRY = re.compile(r"wheel_radius|wheel_separation|joint_name|wheel_joint|mount|laser_frame")
#: A description unlike the defaults in every field.
OTHER = RobotDescription(wheel_radius_m=0.125, wheel_separation_m=0.55, left_wheel_joint="lw",
                         right_wheel_joint="rw", laser_frame="lms", laser_mount_x_m=0.4,
                         laser_mount_y_m=0.02, laser_mount_yaw_rad=0.01)


def node_configs() -> dict[str, type]:
    return {exe: configs[0][1] for _, exe, configs in param_reference.NODES}


def robot_yaml(desc: RobotDescription) -> dict[str, Any]:
    return {ROBOT_FIELD: dataclasses.asdict(desc)}


def test_robot_parameters_are_declared_once_in_the_description() -> None:
    fields = {f.name: f for f in dataclasses.fields(RobotDescription)}
    for exe, cls in node_configs().items():
        params = {name: f for name, _, f in parameter_fields(cls)}
        robot = {n: f for n, f in params.items() if n.startswith(ROBOT_FIELD + ".")}
        if exe in ROBOT_NODES:
            assert sorted(robot) == sorted(f"{ROBOT_FIELD}.{n}" for n in fields), exe
            # the very field objects of RobotDescription: one declaration, not a copy
            assert all(f is fields[n.split(".", 1)[1]] for n, f in robot.items()), exe
        else:
            assert robot == {}, exe
        # agv_sim's true_geometry.* are not a second description: scale factors of robot.*
        # (how the simulated body differs from it), declared by the simulator alone
        body = sorted(n for n in params if n.startswith("true_geometry."))
        assert body == ([] if exe != "agv_sim" else [
            "true_geometry.left_wheel_radius_scale", "true_geometry.right_wheel_radius_scale",
            "true_geometry.wheel_separation_scale"]), exe
        others = sorted(n for n in params
                        if n not in robot and n not in body and GEOMETRY.search(n))
        assert others == [], f"{exe} declares robot geometry outside robot.*: {others}"


def test_the_stack_sets_the_robot_once_in_its_wildcard_section() -> None:
    sections = sv.load_stack_sections(sv.DEFAULT_PARAMS_FILE)
    wildcard = sections.pop(sv.WILDCARD)
    assert config_from_mapping(RobotDescription, {k.split(".", 1)[1]: v for k, v in
                                                  wildcard.items()}) == RobotDescription()
    assert sorted(wildcard) == sorted(f"{ROBOT_FIELD}.{f.name}"
                                      for f in dataclasses.fields(RobotDescription))
    for node, params in sections.items():
        assert not [k for k in params if k.startswith(ROBOT_FIELD + ".")], node
    stack = sv.load_stack(sv.DEFAULT_PARAMS_FILE)
    for node in ROBOT_NODES:
        assert config_from_mapping(node_configs()[node], stack[node]).robot == RobotDescription()


def test_a_wildcard_section_reaches_every_node_config(tmp_path: Path) -> None:
    doc = yaml.safe_load(sv.DEFAULT_PARAMS_FILE.read_text(encoding="utf-8"))
    doc["/**"]["ros__parameters"] = robot_yaml(OTHER)
    path = tmp_path / "stack.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    stack = sv.load_stack(path)
    for node in ROBOT_NODES:
        cls = node_configs()[node]
        # rcl's reading (agv_msgs_py.config, as slam_offline uses it) and the supervisor's
        assert config_from_mapping(cls, load_ros_parameters(str(path), node)).robot == OTHER
        assert config_from_mapping(cls, stack[node]).robot == OTHER
    # rcl's precedence: a node's own section wins over /** (the stack sets none)
    doc["/**/ekf_slam"]["ros__parameters"]["robot"] = {"wheel_radius_m": 0.2}
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    ekf = config_from_mapping(node_configs()["ekf_slam"], load_ros_parameters(str(path), "ekf_slam"))
    assert ekf.robot == dataclasses.replace(OTHER, wheel_radius_m=0.2)


OTHER_PREFIXED = dataclasses.replace(OTHER, frame_prefix="agv1/")


def test_the_urdf_laser_joint_is_the_transform_ekf_slam_publishes() -> None:
    """With a real robot_state_publisher (ekf_slam publish_laser_tf: false) the laser edge
    comes from the URDF: the same transform."""
    import math

    from agv_msgs_py.urdf import fixed_transforms, laser_link
    from agv_slam.pipeline_io import laser_mount_transform
    from agv_slam.slam_config import SlamConfig

    cfg = SlamConfig(robot=OTHER_PREFIXED)
    planar = laser_mount_transform(cfg)
    (laser,) = [t for t in fixed_transforms(OTHER_PREFIXED) if t.child == laser_link(OTHER_PREFIXED)]
    assert (laser.parent, laser.child) == (planar.parent, planar.child)
    x, y, yaw = planar.pose
    assert laser.translation == pytest.approx((x, y, 0.0))
    assert 2.0 * math.atan2(laser.rotation[2], laser.rotation[3]) == pytest.approx(yaw)


@pytest.mark.integration
def test_nodes_started_with_a_wildcard_file_use_its_robot(launch: Any, probe: Any,
                                                          tmp_path: Path) -> None:
    from sensor_msgs.msg import JointState, LaserScan

    from agv_control.tracker_core import TrackerConfig, build_trajectory, config_summary
    from agv_msgs_py import conventions as cv

    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": robot_yaml(OTHER)}}),
                    encoding="utf-8")
    probe.watch(cv.TOPIC_JOINT_STATES, JointState)
    probe.watch(cv.TOPIC_SCAN, LaserScan)
    sim = launch("agv_hw_sim", "agv_sim", params_file=path)
    ekf = launch("agv_slam", "ekf_slam", params_file=path)
    tracker = launch("agv_control", "backstepping_tracker", params_file=path)
    state = launch("agv_hw_sim", "robot_state", params_file=path)
    js = probe.wait_for_count(cv.TOPIC_JOINT_STATES, 1, 30.0)[0]
    assert list(js.name) == ["lw", "rw"]
    scan = probe.wait_for_count(cv.TOPIC_SCAN, 1, 30.0)[0]
    assert scan.header.frame_id == "lms"
    probe.wait_for(lambda: "EKF-SLAM from" in ekf.log_text(), 30.0, "ekf_slam start-up line")
    assert "(lw, rw)" in ekf.log_text()
    cfg = TrackerConfig(robot=OTHER)
    peak = config_summary(cfg, build_trajectory(cfg))["peak_wheel_speed_rad_s"]
    assert peak != config_summary(TrackerConfig(), build_trajectory(TrackerConfig()))[
        "peak_wheel_speed_rad_s"]
    probe.wait_for(lambda: "tracking '" in tracker.log_text(), 30.0, "tracker start-up line")
    assert f"peak_wheel_speed_rad_s={peak}" in tracker.log_text()
    # robot_state: the URDF latched for a late subscriber, the wheels on /tf at the joint
    # states' stamps and angles, the castors on /tf_static
    import math
    import xml.etree.ElementTree as ET

    from std_msgs.msg import String
    from tf2_msgs.msg import TFMessage


    probe.wait_for(lambda: "robot description:" in state.log_text(), 30.0, "robot_state up")
    probe.watch(cv.TOPIC_TF, TFMessage)
    probe.watch(cv.TOPIC_TF_STATIC, TFMessage)  # (a deep queue: two latched publishers)
    probe.watch(cv.TOPIC_ROBOT_DESCRIPTION, String)
    urdf = ET.fromstring(probe.wait_for_count(cv.TOPIC_ROBOT_DESCRIPTION, 1, 10.0)[0].data)
    cyl = urdf.find("link[@name='lw_link']/visual/geometry/cylinder")
    assert cyl is not None and float(cyl.get("radius", "nan")) == OTHER.wheel_radius_m
    lw_joint = urdf.find("joint[@name='lw']/origin")
    assert lw_joint is not None and lw_joint.get("xyz") == f"0 {OTHER.half_separation_m:.10g} 0"

    def wheel_tfs() -> list[Any]:
        return [t for m in probe.messages(cv.TOPIC_TF) for t in m.transforms
                if t.child_frame_id == "lw_link"]

    probe.wait_for(lambda: len(wheel_tfs()) >= 5, 10.0, "wheel transforms on /tf")
    angles = {(m.header.stamp.sec, m.header.stamp.nanosec): m.position[0]
              for m in probe.messages(cv.TOPIC_JOINT_STATES)}
    matched = 0
    for t in wheel_tfs():
        key = (t.header.stamp.sec, t.header.stamp.nanosec)
        if key in angles:
            q = t.transform.rotation
            assert 2.0 * math.atan2(q.y, q.w) == pytest.approx(
                math.remainder(angles[key], 2 * math.pi), abs=1e-9)
            matched += 1
    assert matched >= 3
    # at most publish_frequency_hz (20 Hz) of the 50 Hz joint states, by their stamps
    stamps = sorted({t.header.stamp.sec + 1e-9 * t.header.stamp.nanosec for t in wheel_tfs()})
    assert min(b - a for a, b in zip(stamps, stamps[1:], strict=False)) >= 0.05 - 1e-6

    def static_children() -> set[str]:  # ekf_slam's laser edge and robot_state's castors
        return {t.child_frame_id for m in probe.messages(cv.TOPIC_TF_STATIC)
                for t in m.transforms}

    probe.wait_for(lambda: {"front_castor_link", "rear_castor_link", "lms"} <= static_children(),
                   10.0, "the castors and the laser on /tf_static")
    assert sim.alive and ekf.alive and tracker.alive and state.alive
