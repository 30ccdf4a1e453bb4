"""``robot_state`` node: the AGV's URDF on /robot_description and its joints on /tf.

What robot_state_publisher does for this robot, without needing it installed: the URDF
generated from ``robot.*`` (:func:`agv_msgs_py.urdf.robot_urdf`) published once, latched
(reliable, transient local), the castors on /tf_static, and the wheel joints on /tf from
/joint_states (its stamp, the wheels' angles; at most ``publish_frequency_hz`` by the stamps,
as robot_state_publisher's publish_frequency), so a viewer draws the AGV with turning wheels.
``base_link → laser`` is left to ekf_slam's ``publish_laser_tf`` (one publisher per edge);
on a full ROS install robot_state_publisher can take this node's place with the same URDF
(``python -m agv_msgs_py.urdf``) and ``publish_laser_tf: false``.
"""

from __future__ import annotations

import math

from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from agv_msgs_py.conventions import (
    TOPIC_JOINT_STATES,
    TOPIC_ROBOT_DESCRIPTION,
    TOPIC_TF,
    TOPIC_TF_STATIC,
    node_topic,
)
from agv_msgs_py.conversions import (
    ConversionError,
    make_tf_message_3d,
    stamp_to_ns,
    tf_message_available,
)
from agv_msgs_py.node_runtime import ThrottledWarner, run_node
from agv_msgs_py.parameters import ConfigBinding
from agv_msgs_py.qos import qos_for_topic
from agv_msgs_py.urdf import (
    RobotStateConfig,
    fixed_transforms,
    joints,
    laser_link,
    moving_transforms,
    robot_urdf,
)

NODE_NAME = "robot_state"


class RobotStateNode(Node):
    """Publishes /robot_description, the castors on /tf_static, the wheels on /tf."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self._binding = ConfigBinding(self, RobotStateConfig)
        self._warner = ThrottledWarner(self)
        desc = self._binding.config.robot
        self.urdf = robot_urdf(desc)
        self._pub_desc = self.create_publisher(String, node_topic(TOPIC_ROBOT_DESCRIPTION),
                                               qos_for_topic(TOPIC_ROBOT_DESCRIPTION))
        self._pub_desc.publish(String(data=self.urdf))
        self._wheels = {j.name for j in joints(desc) if j.kind == "continuous"}
        self._min_period_ns = round(1e9 / self._binding.config.publish_frequency_hz)
        self._last_ns: int | None = None  # stamp of the last wheel transforms sent
        self._pub_tf = None
        if not tf_message_available():
            self.get_logger().warning("tf2_msgs is not importable: no /tf, /tf_static (source "
                                      "a ROS install or run `make build`)")
        else:
            from tf2_msgs.msg import TFMessage

            self._pub_tf = self.create_publisher(TFMessage, node_topic(TOPIC_TF),
                                                 qos_for_topic(TOPIC_TF))
            pub_static = self.create_publisher(TFMessage, node_topic(TOPIC_TF_STATIC),
                                               qos_for_topic(TOPIC_TF_STATIC))
            castors = [t for t in fixed_transforms(desc) if t.child != laser_link(desc)]
            pub_static.publish(make_tf_message_3d(self.get_clock().now().nanoseconds, castors))
            self._pub_static = pub_static  # kept: a latched publisher must outlive its message
        self.create_subscription(JointState, node_topic(TOPIC_JOINT_STATES),
                                 self._on_joint_states, qos_for_topic(TOPIC_JOINT_STATES))
        self.get_logger().info(f"robot description: {len(self.urdf)} bytes of URDF, joints "
                               f"{sorted(j.name for j in joints(desc))}")

    def _on_joint_states(self, msg: JointState) -> None:
        if self._pub_tf is None:
            return
        stamp_ns = stamp_to_ns(msg.header.stamp)
        if self._last_ns is not None and 0 <= stamp_ns - self._last_ns < self._min_period_ns:
            return  # within publish_frequency_hz of the last one (a stamp back: sent anew)
        positions = {n: float(p) for n, p in zip(msg.name, msg.position, strict=False)
                     if n in self._wheels and math.isfinite(p)}
        if len(positions) != len(self._wheels):
            self._warner.warn("joint_states", f"a /joint_states without finite positions of "
                                              f"{sorted(self._wheels)}: skipped")
            return
        self._last_ns = stamp_ns
        try:
            self._pub_tf.publish(make_tf_message_3d(
                msg.header.stamp, moving_transforms(self._binding.config.robot, positions)))
        except ConversionError as exc:
            self._warner.warn("tf", str(exc))


def main(argv: list[str] | None = None) -> None:
    """Entry point of ``ros2 run agv_hw_sim robot_state``."""
    raise SystemExit(run_node(
        RobotStateNode, executable=NODE_NAME, configs=[RobotStateConfig], argv=argv,
        description="Publish the AGV's URDF (from robot.*) on /robot_description, latched, "
                    "and its wheel joints on /tf from /joint_states, as robot_state_publisher."))
