"""The URDF generated from the robot description: a tree whose links and joints match robot.*."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from agv_msgs_py import robot
from agv_msgs_py.robot_description import RobotDescription
from agv_msgs_py.urdf import (
    CASTOR_RADIUS_M,
    fixed_transforms,
    laser_link,
    main,
    moving_transforms,
    robot_urdf,
)

OTHER = RobotDescription(wheel_radius_m=0.125, wheel_separation_m=0.55, left_wheel_joint="lw",
                         right_wheel_joint="rw", laser_frame="lms", laser_mount_x_m=0.4,
                         laser_mount_y_m=0.02, laser_mount_yaw_rad=0.01, frame_prefix="agv1/")


def parse(desc: RobotDescription) -> tuple[dict[str, ET.Element], dict[str, ET.Element]]:
    root = ET.fromstring(robot_urdf(desc))
    assert root.tag == "robot"
    links = {el.get("name"): el for el in root.findall("link")}
    joints = {el.get("name"): el for el in root.findall("joint")}
    return links, joints  # type: ignore[return-value]


def floats(text: str | None) -> list[float]:
    assert text is not None
    return [float(v) for v in text.split()]


@pytest.mark.parametrize("desc", [RobotDescription(), OTHER], ids=["default", "other"])
def test_the_urdf_is_one_tree_rooted_at_base_link_whose_joints_match_the_description(
        desc: RobotDescription) -> None:
    links, joints = parse(desc)
    children = {j.find("child").get("link") for j in joints.values()}  # type: ignore[union-attr]
    parents = {j.find("parent").get("link") for j in joints.values()}  # type: ignore[union-attr]
    assert children | parents <= set(links)
    assert set(links) - children == {desc.base_frame}  # one root
    assert len(children) == len(joints) == 5
    s, r = desc.half_separation_m, desc.wheel_radius_m
    for name, y in ((desc.left_wheel_joint, s), (desc.right_wheel_joint, -s)):
        j = joints[name]
        assert j.get("type") == "continuous"
        assert floats(j.find("origin").get("xyz")) == pytest.approx([0.0, y, 0.0])  # type: ignore[union-attr]
        assert floats(j.find("axis").get("xyz")) == [0.0, 1.0, 0.0]  # type: ignore[union-attr]
        wheel = links[j.find("child").get("link")]  # type: ignore[union-attr,index]
        cyl = wheel.find("visual/geometry/cylinder")
        assert cyl is not None and float(cyl.get("radius", "nan")) == pytest.approx(r)
    laser = next(j for j in joints.values()
                 if j.find("child").get("link") == laser_link(desc))  # type: ignore[union-attr]
    assert laser.get("type") == "fixed"
    assert floats(laser.find("origin").get("xyz")) == pytest.approx(  # type: ignore[union-attr]
        [desc.laser_mount_x_m, desc.laser_mount_y_m, 0.0])
    assert floats(laser.find("origin").get("rpy"))[2] == pytest.approx(  # type: ignore[union-attr]
        desc.laser_mount_yaw_rad)
    box = links[desc.base_frame].find("visual/geometry/box")
    assert box is not None
    length, width, _ = floats(box.get("size"))
    assert (length, width) == (robot.LENGTH_M, robot.WIDTH_M)
    # the castors stand on the floor the wheels stand on (base_link is r above it)
    for t in fixed_transforms(desc):
        if "castor" in t.child:
            assert t.translation[2] - CASTOR_RADIUS_M == pytest.approx(-r)


def test_the_wheel_transforms_turn_about_the_axle_by_the_joint_position() -> None:
    desc = RobotDescription()
    (left, right) = moving_transforms(desc, {desc.left_wheel_joint: math.pi / 2,
                                             desc.right_wheel_joint: -1.0})
    assert (left.parent, left.child) == ("base_link", "left_wheel_link")
    assert left.rotation == pytest.approx((0.0, math.sin(math.pi / 4), 0.0, math.cos(math.pi / 4)))
    assert right.translation == pytest.approx((0.0, -0.25, 0.0))
    qx, qy, qz, qw = right.rotation
    assert np.hypot(qy, qw) == pytest.approx(1.0) and qx == qz == 0.0
    assert 2.0 * math.atan2(qy, qw) == pytest.approx(-1.0)
    # only the joints given
    assert [t.child for t in moving_transforms(desc, {desc.right_wheel_joint: 0.0})] == [
        "right_wheel_link"]


def test_the_cli_writes_the_urdf_of_a_params_file(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    params = tmp_path / "p.yaml"
    params.write_text("/**:\n  ros__parameters:\n    robot:\n      wheel_radius_m: 0.125\n",
                      encoding="utf-8")
    assert main(["--params-file", str(params)]) == 0
    root = ET.fromstring(capsys.readouterr().out)
    cyl = root.find("link[@name='left_wheel_link']/visual/geometry/cylinder")
    assert cyl is not None and cyl.get("radius") == "0.125"
    params.write_text("/**:\n  ros__parameters:\n    robot:\n      wheel_radius_m: -1.0\n",
                      encoding="utf-8")
    assert main(["--params-file", str(params)]) == 2
    assert "wheel_radius_m" in capsys.readouterr().err
