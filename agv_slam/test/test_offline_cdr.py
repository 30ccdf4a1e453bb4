"""slam_offline's scan and joint-state readers equal what the nodes compute from messages."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseArray
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import LaserScan

from agv_hw_sim.lidar import LidarConfig
from agv_msgs_py.cdr import encode_point_array
from agv_msgs_py.conventions import FRAME_LASER
from agv_msgs_py.conversions import (
    ConversionError,
    WheelState,
    make_joint_state,
    make_scan,
    wheel_state,
)
from agv_msgs_py.mcap_io import BagMessage
from agv_slam.detector_base import DetectorConfig
from agv_slam.detector_node import landmarks_from_scan
from agv_slam.offline import WheelStateReader, detect_in_scan, wheel_state_of
from tests.support import evaluation as ev

MS = 1_000_000


def _bag(topic: str, type_name: str, msg: object) -> BagMessage:
    return BagMessage(topic, type_name, 0, 0, serialize_message(msg))


def test_wheel_state_of_a_recorded_joint_state_equals_wheel_state_and_keeps_its_errors(
        ) -> None:
    msg = make_joint_state(5 * MS, ["x", "right_wheel_joint", "left_wheel_joint"],
                           [0.5, 1.25, -3.5], [0.1, 0.2, 0.3])
    ws = wheel_state(msg, "left_wheel_joint", "right_wheel_joint")
    got = wheel_state_of(_bag("/joint_states", "sensor_msgs/msg/JointState", msg),
                         "left_wheel_joint", "right_wheel_joint")
    assert got == ws == WheelState(5 * MS, -3.5, 1.25, 0.3, 0.2)
    no_vel = make_joint_state(5 * MS, ["left_wheel_joint", "right_wheel_joint"], [1.0, 2.0])
    t = wheel_state_of(_bag("/joint_states", "sensor_msgs/msg/JointState", no_vel),
                       "left_wheel_joint", "right_wheel_joint")
    assert (t.left_position, t.right_position) == (1.0, 2.0)
    assert math.isnan(t.left_velocity) and math.isnan(t.right_velocity)
    with pytest.raises(ConversionError, match="lacks 'left_wheel_joint'"):
        wheel_state_of(_bag("/joint_states", "sensor_msgs/msg/JointState", make_joint_state(
            0, ["a", "b"], [0.0, 0.0])), "left_wheel_joint", "right_wheel_joint")
    store = get_typestore(Stores.ROS2_JAZZY)  # big-endian bytes: the rclpy fallback
    t_ = store.types
    be = bytes(store.serialize_cdr(t_["sensor_msgs/msg/JointState"](
        t_["std_msgs/msg/Header"](t_["builtin_interfaces/msg/Time"](0, 5 * MS), ""), list(msg.name),
        np.array(msg.position), np.array(msg.velocity), np.zeros(0)),
        "sensor_msgs/msg/JointState", little_endian=False))
    assert be[1] == 0
    assert wheel_state_of(BagMessage("/joint_states", "sensor_msgs/msg/JointState", 0, 0, be),
                          "left_wheel_joint", "right_wheel_joint") == ws


def test_wheel_state_reader_equals_wheel_state_of_across_layout_changes() -> None:
    """The layout-remembering reader gives wheel_state_of's result (equal dataclasses,
    NaN rates compared as NaN) on a stream whose layout changes: joint order, a third
    joint, no velocities, velocities shorter than the names, efforts, a frame id,
    big-endian bytes (rclpy fallback), a missing joint (the same ConversionError)."""
    from agv_msgs_py.cdr import encode_joint_state

    lw, rw = "left_wheel_joint", "right_wheel_joint"
    js = "sensor_msgs/msg/JointState"
    msgs: list[bytes] = []
    for k in range(3):  # the same layout three times: read at the remembered offsets
        msgs.append(encode_joint_state(k * 20 * MS, [lw, rw], [0.1 * k, -0.2 * k],
                                       [1.0 + k, 2.0 - k]))
    msgs.append(encode_joint_state(60 * MS, [rw, "x", lw], [7.0, 8.0, 9.0], [0.7, 0.8, 0.9]))
    msgs.append(encode_joint_state(80 * MS, [rw, "x", lw], [7.5, 8.5, 9.5], [0.75, 0.85, 0.95]))
    msgs.append(encode_joint_state(100 * MS, [lw, rw], [3.0, 4.0]))  # no velocities
    msgs.append(encode_joint_state(120 * MS, [lw, rw], [3.5, 4.5]))
    msgs.append(encode_joint_state(140 * MS, [lw, rw], [5.0, 6.0], [0.5]))  # one rate only
    framed = make_joint_state(160 * MS, [lw, rw], [1.5, 2.5], [0.1, 0.2])
    framed.header.frame_id = "base_link"
    msgs.append(serialize_message(framed))
    effort = make_joint_state(180 * MS, [lw, rw], [1.0, 2.0], [0.3, 0.4])
    effort.effort = [9.0, 9.5]
    msgs.append(serialize_message(effort))
    effort.position = [1.25, 2.25]
    effort.header.stamp.nanosec = 200 * MS
    msgs.append(serialize_message(effort))
    store = get_typestore(Stores.ROS2_JAZZY)
    t_ = store.types
    msgs.append(bytes(store.serialize_cdr(t_["sensor_msgs/msg/JointState"](
        t_["std_msgs/msg/Header"](t_["builtin_interfaces/msg/Time"](0, 220 * MS), ""),
        [lw, rw], np.array([6.0, 7.0]), np.array([0.6, 0.7]), np.zeros(0)),
        js, little_endian=False)))
    msgs.append(encode_joint_state(240 * MS, [lw, rw], [6.5, 7.5], [0.65, 0.75]))
    reader = WheelStateReader(lw, rw)

    def same(a: WheelState, b: WheelState) -> bool:
        return all(x == y or (math.isnan(x) and math.isnan(y))
                   for x, y in zip(dataclasses.astuple(a), dataclasses.astuple(b), strict=True))

    got = [reader(BagMessage("/joint_states", js, 0, 0, m)) for m in msgs]
    ref = [wheel_state_of(BagMessage("/joint_states", js, 0, 0, m), lw, rw) for m in msgs]
    assert all(same(g, r) for g, r in zip(got, ref, strict=True))
    assert got[2] == WheelState(40 * MS, 0.2, -0.4, 3.0, 0.0)  # by hand
    assert got[4] == WheelState(80 * MS, 9.5, 7.5, 0.95, 0.75)
    assert math.isnan(got[6].left_velocity) and got[6].right_position == 4.5
    assert got[10].left_position == 1.25 and got[10].stamp_ns == 200 * MS
    assert got[12] == WheelState(240 * MS, 6.5, 7.5, 0.65, 0.75)
    with pytest.raises(ConversionError, match="lacks 'left_wheel_joint'"):
        reader(BagMessage("/joint_states", js, 0, 0, encode_joint_state(0, ["a", "b"], [0, 0])))


def test_detect_in_scan_equals_the_detector_node_on_simulated_scans() -> None:
    lap = ev.simulated_lap(seed=2, keep_scans=True, duration_s=6.0)
    las, cfg = LidarConfig(), DetectorConfig()
    n_rods = 0
    for k in range(0, len(lap.scans), 5):
        msg = make_scan(int(lap.det_stamps_ns[k]), FRAME_LASER, lap.scans[k], las.angle_min_rad,
                        las.resolution_rad, las.min_range_m, las.max_range_m)
        # what the node gets from DDS: float32 fields rounded by the serialization
        ref = landmarks_from_scan(deserialize_message(serialize_message(msg), LaserScan), cfg)
        stamp, frame, pts = detect_in_scan(_bag("/scan", "sensor_msgs/msg/LaserScan", msg), cfg)
        assert stamp == (ref.header.stamp.sec, ref.header.stamp.nanosec)
        assert frame == ref.header.frame_id
        assert np.array_equal(pts, np.array([[p.position.x, p.position.y] for p in ref.poses]
                                            ).reshape(-1, 2))
        assert deserialize_message(encode_point_array(stamp, frame, pts), PoseArray) == ref
        n_rods += pts.shape[0]
    assert n_rods > 10


