"""The one place for topic names, frame ids and joint names (QoS: :mod:`agv_msgs_py.qos`).

Every node imports these constants instead of spelling a topic, a frame or a joint
name itself. Frames follow REP 105 (``map`` → ``odom`` → ``base_link`` →
``laser``), units and axes REP 103 (x forward, y left, z up, yaw counter-clockwise,
SI units), ranges REP 117 (``+inf`` = no return), QoS REP 2003 (sensor data
best-effort, state reliable, maps and paths transient-local).
"""

from __future__ import annotations

from enum import IntEnum

# --- topics (defaults; every node lets them be remapped) -------------------------
# The names as a stack in the root namespace has them (what bags and probes see). Nodes
# create their publishers and subscriptions with :func:`node_topic`: relative (``scan``),
# so ``-r __ns:=/agv1`` moves them to ``/agv1/scan``; the fleet-wide ones stay absolute.
TOPIC_CMD_VEL = "/cmd_vel"
TOPIC_SCAN = "/scan"
TOPIC_JOINT_STATES = "/joint_states"
TOPIC_GROUND_TRUTH = "/ground_truth"
TOPIC_CLOCK = "/clock"
TOPIC_LANDMARKS = "/landmarks"
#: Diameters of the /landmarks detections (sensor_msgs/PointCloud2, same header and order).
TOPIC_LANDMARK_SHAPES = "/landmarks/shape"
TOPIC_SLAM_ODOM = "/slam/odom"
TOPIC_SLAM_LANDMARKS = "/slam/landmarks"
TOPIC_SLAM_MARKERS = "/slam/markers"
TOPIC_SLAM_PATH = "/slam/path"
TOPIC_REFERENCE_POSE = "/reference_pose"
TOPIC_REFERENCE_PATH = "/reference_path"
TOPIC_TRACKING_ERROR = "/tracking_error"
TOPIC_WORLD_MARKERS = "/world/markers"
#: Health of the estimator and of the tracker (diagnostic_msgs/DiagnosticStatus, latched).
TOPIC_SLAM_STATUS = "/slam/status"
TOPIC_TRACKER_STATUS = "/tracker/status"
#: Node health (diagnostic_msgs/DiagnosticArray, 1 Hz and on a level change); absolute, as
#: diagnostic_updater publishes it: one aggregator sees every robot (hardware_id tells them apart).
TOPIC_DIAGNOSTICS = "/diagnostics"
#: Transforms (tf2_msgs/TFMessage): dynamic on /tf, static (latched) on /tf_static.
TOPIC_TF = "/tf"
TOPIC_TF_STATIC = "/tf_static"
#: The AGV's body as a marker in base_link (visualization_msgs/Marker, latched).
TOPIC_ROBOT_FOOTPRINT = "/robot/footprint"
TOPIC_ROBOT_DESCRIPTION = "/robot_description"  # std_msgs/String, the URDF (latched)
#: A start pose for localization (geometry_msgs/PoseWithCovarianceStamped in map, as RViz sends).
TOPIC_INITIAL_POSE = "/initialpose"
TOPIC_GOAL_PATH = "/goal_path"  # nav_msgs/Path: a path for the tracker to follow, given at run time

#: Topics one graph shares between robots: one clock, one TF tree (frames told apart by
#: robot.frame_prefix, as robot_state_publisher's frame_prefix), one diagnostics bus.
GLOBAL_TOPICS = frozenset({TOPIC_CLOCK, TOPIC_TF, TOPIC_TF_STATIC, TOPIC_DIAGNOSTICS})


def node_topic(topic: str) -> str:
    """The name a node subscribes/publishes ``topic`` under: relative (no leading '/') so the
    node's namespace applies, except for :data:`GLOBAL_TOPICS`."""
    return topic if topic in GLOBAL_TOPICS else topic.lstrip("/")


def resolve_topic(name: str, namespace: str = "/") -> str:
    """rcl's rule for a topic name without ``~``: absolute stays, relative goes under the
    namespace (``scan`` in ``/agv1`` → ``/agv1/scan``)."""
    if name.startswith("/"):
        return name
    ns = "/" + namespace.strip("/")
    return (ns.rstrip("/") + "/" + name) if ns != "/" else "/" + name


# --- services (private: /<namespace>/<node>/reset) -----------------------------------
#: std_srvs/Trigger: ekf_slam restarts map and pose from its initial_* parameters,
#: backstepping_tracker restarts its trajectory.
SERVICE_RESET = "~/reset"
#: backstepping_tracker's action server (agv_interfaces/action/FollowPath), relative: in the
#: node's namespace, as Nav2's controller server names its follow_path.
ACTION_FOLLOW_PATH = "follow_path"


class DiagnosticLevel(IntEnum):
    """diagnostic_msgs/DiagnosticStatus levels; ERROR and above stop the AGV."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3

# --- frames (REP 105) -------------------------------------------------------------
FRAME_MAP = "map"
FRAME_ODOM = "odom"
FRAME_BASE_LINK = "base_link"
FRAME_LASER = "laser"

# --- joints -----------------------------------------------------------------------
LEFT_WHEEL_JOINT = "left_wheel_joint"
RIGHT_WHEEL_JOINT = "right_wheel_joint"

# QoS (REP 2003) lives in agv_msgs_py.qos (it imports the topic names from here).
