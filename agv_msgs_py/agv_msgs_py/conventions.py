"""The one place for topic names, frame ids and joint names (QoS: :mod:`agv_msgs_py.qos`).

Every node imports these constants instead of spelling a topic, a frame or a joint
name itself. Frames follow REP 105 (``map`` → ``odom`` → ``base_link`` →
``laser``), units and axes REP 103 (x forward, y left, z up, yaw counter-clockwise,
SI units), ranges REP 117 (``+inf`` = no return), QoS REP 2003 (sensor data
best-effort, state reliable, maps and paths transient-local).
"""

from __future__ import annotations

from typing import Any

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
#: Health of the estimator and of the tracker (diagnostic_msgs/DiagnosticStatus, latched).
TOPIC_SLAM_STATUS = "/slam/status"
TOPIC_TRACKER_STATUS = "/tracker/status"

# --- frames (REP 105) -------------------------------------------------------------
FRAME_MAP = "map"
FRAME_ODOM = "odom"
FRAME_BASE_LINK = "base_link"
FRAME_LASER = "laser"

# --- joints -----------------------------------------------------------------------
LEFT_WHEEL_JOINT = "left_wheel_joint"
RIGHT_WHEEL_JOINT = "right_wheel_joint"

# --- QoS (REP 2003): import it from agv_msgs_py.qos ---------------------------------------
# Transitional: this lazy re-export only serves callers that still import QoS from here
# (agv_control/tracker_node.py, agv_slam/ekf_node.py, agv_slam/detector_node.py,
# agv_hw_sim/sim_node.py, agv_msgs_py/mcap_io.py, bench/soak.py). It is the one edge that
# closes the cycle conventions -> qos -> conventions: delete it, and its entry in
# agv_msgs_py/test/test_import_graph.py, once they import from agv_msgs_py.qos.
_QOS_NAMES = ("SENSOR_QOS", "RELIABLE_QOS", "LATCHED_QOS", "CLOCK_QOS", "TOPIC_QOS",
              "qos_for_topic", "with_depth")


def __getattr__(name: str) -> Any:
    if name in _QOS_NAMES:
        from agv_msgs_py import qos

        return getattr(qos, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
