"""QoS profiles of the stack (REP 2003): the one place callers import them from."""

from __future__ import annotations

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

from agv_msgs_py.conventions import (
    GLOBAL_TOPICS,
    TOPIC_CLOCK,
    TOPIC_REFERENCE_PATH,
    TOPIC_ROBOT_DESCRIPTION,
    TOPIC_ROBOT_FOOTPRINT,
    TOPIC_SCAN,
    TOPIC_SLAM_PATH,
    TOPIC_SLAM_STATUS,
    TOPIC_TF,
    TOPIC_TF_STATIC,
    TOPIC_TRACKER_STATUS,
    TOPIC_WORLD_MARKERS,
)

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

#: /tf as tf2_ros broadcasters and listeners use it: reliable, volatile, keep last 100.
TF_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

#: /tf_static as tf2_ros' static broadcaster offers it: reliable + transient-local, so a
#: listener or recorder that starts later still receives every static transform.
TF_STATIC_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: Default QoS per well-known topic, for recorders and players.
TOPIC_QOS: dict[str, QoSProfile] = {
    TOPIC_SCAN: SENSOR_QOS,
    TOPIC_CLOCK: CLOCK_QOS,
    TOPIC_SLAM_PATH: RELIABLE_QOS,
    TOPIC_REFERENCE_PATH: LATCHED_QOS,
    TOPIC_WORLD_MARKERS: LATCHED_QOS,
    TOPIC_SLAM_STATUS: LATCHED_QOS,
    TOPIC_TRACKER_STATUS: LATCHED_QOS,
    TOPIC_ROBOT_FOOTPRINT: LATCHED_QOS,
    TOPIC_ROBOT_DESCRIPTION: LATCHED_QOS,  # as robot_state_publisher offers it
    TOPIC_TF: TF_QOS,
    TOPIC_TF_STATIC: TF_STATIC_QOS,
}


def qos_for_topic(topic: str) -> QoSProfile:
    """Return the stack's QoS profile for a topic (reliable if not special).

    Relative and namespaced names find the profile of their root-namespace topic
    (``scan``, ``/agv1/scan`` → ``/scan``).
    """
    name = "/" + topic.lstrip("/")
    if name in TOPIC_QOS:
        return TOPIC_QOS[name]
    parts = name.strip("/").split("/")
    for i in range(1, len(parts)):
        tail = "/" + "/".join(parts[i:])
        if tail in TOPIC_QOS and tail not in GLOBAL_TOPICS:
            return TOPIC_QOS[tail]
    return RELIABLE_QOS


def with_depth(profile: QoSProfile, depth: int) -> QoSProfile:
    """``profile`` with a queue of at least ``depth`` (KEEP_LAST); the rest unchanged.

    Depth is not part of QoS matching. Bursty publishers (``play`` at ``rate`` > 1) and
    test recorders use a deeper queue so that a reliable reader that stalls briefly
    still gets every message instead of losing the overwritten ones.
    """
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(profile.depth, depth),
                      reliability=profile.reliability, durability=profile.durability)
