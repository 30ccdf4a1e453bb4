"""The one place for topic names, frame ids, joint names and QoS profiles.

Every node imports these constants instead of spelling a topic, a frame or a QoS
profile itself. Frames follow REP 105 (``map`` → ``odom`` → ``base_link`` →
``laser``), units and axes REP 103 (x forward, y left, z up, yaw counter-clockwise,
SI units), ranges REP 117 (``+inf`` = no return), QoS REP 2003 (sensor data
best-effort, state reliable, maps and paths transient-local).
"""

from __future__ import annotations

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

# --- topics (defaults; every node lets them be remapped) -------------------------
TOPIC_CMD_VEL = "/cmd_vel"
TOPIC_SCAN = "/scan"
TOPIC_JOINT_STATES = "/joint_states"
TOPIC_GROUND_TRUTH = "/ground_truth"
TOPIC_CLOCK = "/clock"
TOPIC_LANDMARKS = "/landmarks"
TOPIC_SLAM_ODOM = "/slam/odom"
TOPIC_SLAM_LANDMARKS = "/slam/landmarks"
TOPIC_SLAM_MARKERS = "/slam/markers"
TOPIC_SLAM_PATH = "/slam/path"
TOPIC_REFERENCE_POSE = "/reference_pose"
TOPIC_REFERENCE_PATH = "/reference_path"
TOPIC_TRACKING_ERROR = "/tracking_error"
TOPIC_WORLD_MARKERS = "/world/markers"

# --- frames (REP 105) -------------------------------------------------------------
FRAME_MAP = "map"
FRAME_ODOM = "odom"
FRAME_BASE_LINK = "base_link"
FRAME_LASER = "laser"

# --- joints -----------------------------------------------------------------------
LEFT_WHEEL_JOINT = "left_wheel_joint"
RIGHT_WHEEL_JOINT = "right_wheel_joint"

# --- QoS (REP 2003) ----------------------------------------------------------------
#: Sensor streams (/scan): best effort, keep last 5, volatile.
SENSOR_QOS: QoSProfile = qos_profile_sensor_data

#: Commands and state (/cmd_vel, /joint_states, odometry, landmarks): reliable.
RELIABLE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

#: Maps, paths, world markers: reliable + transient-local so late joiners and
#: recorders still receive the last message.
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: /clock, as rosbag2's player and Gazebo publish it (rclpy's TimeSource
#: subscribes best-effort, depth 1).
CLOCK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)

#: Default QoS per well-known topic, for recorders and players.
TOPIC_QOS: dict[str, QoSProfile] = {
    TOPIC_SCAN: SENSOR_QOS,
    TOPIC_CLOCK: CLOCK_QOS,
    TOPIC_SLAM_PATH: RELIABLE_QOS,
    TOPIC_REFERENCE_PATH: LATCHED_QOS,
    TOPIC_WORLD_MARKERS: LATCHED_QOS,
}


def qos_for_topic(topic: str) -> QoSProfile:
    """Return the stack's QoS profile for a topic (reliable if not special)."""
    return TOPIC_QOS.get(topic, RELIABLE_QOS)
