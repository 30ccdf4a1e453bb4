"""The AGV's URDF, generated from the robot description: pure, no rclpy.

The paper's AGV (Sec. 2.1): a 1.0 m × 0.6 m × 0.8 m body, two driven wheels on the axle
through ``base_link`` (REP 105: x forward, z up, at the axle centre, wheel radius above the
floor) and two castors, the 180° LMS at its mount. The joints, with the description's frame
prefix on every link:

- ``<left_wheel_joint>`` / ``<right_wheel_joint>``: continuous, axis +y, at (0, ±s, 0);
  their positions are the wheel angles of ``/joint_states`` (positive drives forward);
- ``front_castor_joint`` / ``rear_castor_joint``: fixed, under the body's ends;
- ``laser_joint``: fixed, ``base_link → laser_frame`` at ``laser_mount_*`` (z = 0: the stack
  is planar, so the URDF's transform is the one ekf_slam's ``publish_laser_tf`` sends).

:func:`robot_urdf` writes the XML that ``/robot_description`` carries (and a real
robot_state_publisher takes); :func:`moving_transforms` and :func:`fixed_transforms` are what
robot_state_publisher computes from it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

from agv_msgs_py import robot
from agv_msgs_py.config import param, validate_fields
from agv_msgs_py.conventions import FRAME_LASER
from agv_msgs_py.geometry import yaw_to_quaternion
from agv_msgs_py.robot_description import RobotDescription

#: Wheel width [m] (visual and collision only).
WHEEL_WIDTH_M = 0.05
#: Castor ball radius [m]; the castors sit under the body's ends, on the floor.
CASTOR_RADIUS_M = 0.04
#: Castor x from the axle [m]: 0.1 m inside the body's ends.
CASTOR_X_M = 0.5 * robot.LENGTH_M - 0.1
#: Floor clearance of the body [m].
BODY_CLEARANCE_M = 0.05
FRONT_CASTOR_JOINT = "front_castor_joint"
REAR_CASTOR_JOINT = "rear_castor_joint"
LASER_JOINT = "laser_joint"

Quaternion = tuple[float, float, float, float]  # x, y, z, w
Vector = tuple[float, float, float]


@dataclass(frozen=True)
class RobotStateConfig:
    """Parameters of the ``robot_state`` node (agv_hw_sim): the robot description alone."""

    robot: RobotDescription = dataclasses.field(default_factory=RobotDescription)
    publish_frequency_hz: float = param(
        20.0, "Highest rate of the wheel joints on /tf, by the /joint_states stamps (as "
        "robot_state_publisher's publish_frequency) [Hz]", min=0.1, max=1000.0)

    def __post_init__(self) -> None:
        validate_fields(self)


@dataclass(frozen=True)
class Joint:
    """One URDF joint: ``parent → child`` at ``xyz`` [m] with yaw ``yaw_rad``."""

    name: str
    kind: str  # "continuous" or "fixed"
    parent: str
    child: str
    xyz: Vector
    yaw_rad: float = 0.0


@dataclass(frozen=True)
class Transform3D:
    """A TransformStamped's content: ``parent → child``, translation [m], rotation."""

    parent: str
    child: str
    translation: Vector
    rotation: Quaternion


def link_name(desc: RobotDescription, link: str) -> str:
    """A link's frame id with the description's frame prefix."""
    return desc.frame_prefix + link


def laser_link(desc: RobotDescription) -> str:
    """The laser link: ``laser_frame`` (prefixed), ``laser`` when that is empty."""
    return desc.frame_prefix + (desc.laser_frame or FRAME_LASER)


def wheel_link(joint_name: str) -> str:
    """The link a wheel joint moves: the joint name without ``_joint`` plus ``_link``."""
    return joint_name.removesuffix("_joint") + "_link"


def joints(desc: RobotDescription) -> list[Joint]:
    """The AGV's joints: the two wheels (continuous), the castors and the laser (fixed)."""
    base = desc.base_frame
    s = desc.half_separation_m
    z_castor = -desc.wheel_radius_m + CASTOR_RADIUS_M
    return [
        Joint(desc.left_wheel_joint, "continuous", base,
              link_name(desc, wheel_link(desc.left_wheel_joint)), (0.0, s, 0.0)),
        Joint(desc.right_wheel_joint, "continuous", base,
              link_name(desc, wheel_link(desc.right_wheel_joint)), (0.0, -s, 0.0)),
        Joint(FRONT_CASTOR_JOINT, "fixed", base, link_name(desc, "front_castor_link"),
              (CASTOR_X_M, 0.0, z_castor)),
        Joint(REAR_CASTOR_JOINT, "fixed", base, link_name(desc, "rear_castor_link"),
              (-CASTOR_X_M, 0.0, z_castor)),
        Joint(LASER_JOINT, "fixed", base, laser_link(desc),
              (desc.laser_mount_x_m, desc.laser_mount_y_m, 0.0), desc.laser_mount_yaw_rad),
    ]


def pitch_quaternion(angle_rad: float) -> Quaternion:
    """Rotation about y by ``angle_rad`` (a wheel joint's axis)."""
    return (0.0, math.sin(0.5 * angle_rad), 0.0, math.cos(0.5 * angle_rad))


def fixed_transforms(desc: RobotDescription) -> list[Transform3D]:
    """The fixed joints' transforms (robot_state_publisher's /tf_static)."""
    return [Transform3D(j.parent, j.child, j.xyz, yaw_to_quaternion(j.yaw_rad))
            for j in joints(desc) if j.kind == "fixed"]


@functools.lru_cache(maxsize=8)
def _continuous_joints(desc: RobotDescription) -> tuple[Joint, ...]:
    return tuple(j for j in joints(desc) if j.kind == "continuous")


def moving_transforms(desc: RobotDescription, positions: dict[str, float]) -> list[Transform3D]:
    """The continuous joints' transforms at ``positions`` [rad] by joint name (those given)."""
    return [Transform3D(j.parent, j.child, j.xyz, pitch_quaternion(positions[j.name]))
            for j in _continuous_joints(desc) if j.name in positions]


def _fmt(*values: float) -> str:
    return " ".join(f"{v:.10g}" for v in values)


def _link(root: ET.Element, name: str, shape: str, size: dict[str, str], xyz: Vector = (0, 0, 0),
          rpy: Vector = (0, 0, 0), rgba: str = "0.6 0.6 0.6 1") -> None:
    link = ET.SubElement(root, "link", name=name)
    for tag in ("visual", "collision"):
        el = ET.SubElement(link, tag)
        ET.SubElement(el, "origin", xyz=_fmt(*xyz), rpy=_fmt(*rpy))
        geom = ET.SubElement(el, "geometry")
        ET.SubElement(geom, shape, attrib=size)
        if tag == "visual":
            mat = ET.SubElement(el, "material", name=f"{name}_material")
            ET.SubElement(mat, "color", rgba=rgba)


def robot_urdf(desc: RobotDescription, name: str = "agv") -> str:
    """The URDF XML of the AGV described by ``desc`` (what ``/robot_description`` carries)."""
    root = ET.Element("robot", name=name)
    r = desc.wheel_radius_m
    height = robot.HEIGHT_M - BODY_CLEARANCE_M  # the body box, from the clearance up
    _link(root, desc.base_frame, "box",
          {"size": _fmt(robot.LENGTH_M, robot.WIDTH_M, height)},
          xyz=(0.0, 0.0, -r + BODY_CLEARANCE_M + 0.5 * height), rgba="0.9 0.6 0.1 0.6")
    for j in joints(desc):
        if j.kind == "continuous":
            _link(root, j.child, "cylinder", {"radius": _fmt(r), "length": _fmt(WHEEL_WIDTH_M)},
                  rpy=(0.5 * math.pi, 0.0, 0.0), rgba="0.1 0.1 0.1 1")
        elif j.name == LASER_JOINT:
            _link(root, j.child, "cylinder", {"radius": "0.05", "length": "0.1"},
                  rgba="0.2 0.2 0.8 1")
        else:
            _link(root, j.child, "sphere", {"radius": _fmt(CASTOR_RADIUS_M)},
                  rgba="0.3 0.3 0.3 1")
    for j in joints(desc):
        el = ET.SubElement(root, "joint", name=j.name, type=j.kind)
        ET.SubElement(el, "parent", link=j.parent)
        ET.SubElement(el, "child", link=j.child)
        ET.SubElement(el, "origin", xyz=_fmt(*j.xyz), rpy=_fmt(0.0, 0.0, j.yaw_rad))
        if j.kind == "continuous":
            ET.SubElement(el, "axis", xyz="0 1 0")
    ET.indent(root)
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def main(argv: list[str] | None = None) -> int:
    """``python -m agv_msgs_py.urdf [--params-file F] [-o OUT]``: the URDF of a params file's
    ``robot.*`` (its ``/**`` section; the defaults without a file), for robot_state_publisher."""
    import argparse
    import sys

    from agv_msgs_py.config import ConfigError, config_from_mapping, load_ros_parameters

    ap = argparse.ArgumentParser(prog="python -m agv_msgs_py.urdf", description=main.__doc__)
    ap.add_argument("--params-file", help="ROS params YAML whose robot.* describe the AGV")
    ap.add_argument("-o", "--output", help="write here instead of stdout")
    args = ap.parse_args(argv)
    try:
        params = load_ros_parameters(args.params_file, "robot_state") if args.params_file else {}
        cfg = config_from_mapping(RobotStateConfig, params)
    except (ConfigError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    text = robot_urdf(cfg.robot)
    if args.output:
        with open(args.output, "w", encoding="utf-8") as fh:
            fh.write(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
