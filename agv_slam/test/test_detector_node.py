"""The node's scan handling without DDS: header pass-through, skip causes, beam warnings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agv_msgs_py.conversions import (
    landmark_array_to_points,
    landmark_shapes_from_cloud,
    make_scan,
    stamp_to_ns,
)
from agv_msgs_py.robot_description import RobotDescription
from agv_slam.detector_base import DetectorConfig, ScanError
from agv_slam.detector_node import detection_bytes, landmarks_from_scan, shape_cloud
from agv_slam.scan_landmarks import beam_problems, landmarks_in_scan

# 7 beams 0.1 rad apart, beam 3 on a rod at 2 m, the others on a wall at 5 m
RANGES = np.array([5.0, 5.0, 5.0, 2.0, 5.0, 5.0, 5.0])
CFG = DetectorConfig(cluster_breakpoint_angle_rad=0.5)


def scan(ranges=RANGES, frame="laser", **fields):
    msg = make_scan(1_234_567_890, frame, ranges, 0.0, 0.1, 0.05, 20.0)
    for k, v in fields.items():
        setattr(msg, k, v)
    return msg


def test_landmarks_carry_the_scan_header_and_the_rod_centre():
    out = landmarks_from_scan(scan(), CFG)
    assert out.header.frame_id == "laser"
    assert stamp_to_ns(out.header.stamp) == 1_234_567_890
    rc = 2.0 + math.pi * 0.025 / 4.0  # lone beam: range + mean depth pi*R/4
    np.testing.assert_allclose(landmark_array_to_points(out),
                               [[rc * math.cos(0.3), rc * math.sin(0.3)]], atol=1e-6)
    assert out.poses[0].orientation.w == 1.0


def test_shape_cloud_carries_the_header_and_the_diameter_bounds():
    msg = scan()
    cloud = shape_cloud(msg, landmarks_in_scan(msg, CFG).rods)
    assert cloud.header.frame_id == "laser" and stamp_to_ns(cloud.header.stamp) == 1_234_567_890
    shapes = landmark_shapes_from_cloud(cloud)
    np.testing.assert_allclose(shapes.points, landmark_array_to_points(landmarks_from_scan(
        msg, CFG)), atol=1e-6)  # float32
    # one beam at 2 m, its neighbours 0.2 rad apart passed it: D in [0, D_max],
    # D_max = 2·2·s/(1 - s), s = sin(0.1) = 0.0998334 -> 0.443622 m; the estimate is the
    # middle extent 0.1 rad: 2·2·sin(0.05)/(1 - (pi/4)·sin(0.05)) = 0.208085 m, its sigma
    # the bounds' spread / sqrt(12) = 0.128063 m
    assert shapes.beams.tolist() == [1]
    assert shapes.diameter_min_m[0] == 0.0
    assert shapes.diameter_max_m[0] == pytest.approx(0.443622, abs=1e-6)
    assert shapes.diameter_m[0] == pytest.approx(0.208085, abs=1e-6)
    assert shapes.diameter_sigma_m[0] == pytest.approx(0.128063, abs=1e-6)


@pytest.mark.parametrize(("msg", "cause", "text"), [
    (scan(frame="base_link"), "wrong_frame", "frame_id 'base_link' is not robot.laser_frame"),
    (scan(angle_max=1.2), "beam_count_mismatch", "7 ranges but .* imply 13 beams"),
    (scan(angle_increment=0.0, angle_max=0.0), "bad_increment", "finite and > 0"),
    (scan(angle_increment=-0.1, angle_max=-0.6), "bad_increment", "finite and > 0"),
    (scan(np.zeros(0), angle_max=0.0), "empty_scan", "no ranges"),
    (scan(angle_min=math.nan), "bad_angles", "non-finite"),
])
def test_unusable_scans_raise_with_a_cause(msg, cause, text):
    with pytest.raises(ScanError, match=text) as info:
        landmarks_from_scan(msg, CFG)
    assert info.value.cause == cause


def test_empty_laser_frame_accepts_any_frame():
    cfg = DetectorConfig(cluster_breakpoint_angle_rad=0.5,
                         robot=RobotDescription(laser_frame=""))
    assert len(landmarks_from_scan(scan(frame="lms_front"), cfg).poses) == 1


def test_message_range_limits_narrow_the_configured_ones():
    msg = scan(RANGES * 2.0)  # rod at 4 m, wall at 10 m
    assert len(landmarks_from_scan(msg, CFG).poses) == 1
    msg.range_max = 3.5  # the rod is now beyond the sensor's own limit
    assert len(landmarks_from_scan(msg, CFG).poses) == 0
    msg.range_max = math.nan  # insane limits are ignored, not trusted
    assert len(landmarks_from_scan(msg, CFG).poses) == 1


def test_beam_problems_count_only_suspicious_values():
    r = RANGES.copy()
    assert landmarks_in_scan(scan(r), CFG).problems == {}
    r[[0, 1]] = np.nan
    r[2] = -0.5
    r[4] = 25.0  # above the message's range_max (20 m)
    r[5], r[6] = np.inf, -np.inf  # REP 117 values: not a problem
    assert landmarks_in_scan(scan(r), CFG).problems == {
        "nan_beams": 2, "negative_beams": 1, "over_range_beams": 1}
    assert beam_problems(r, 20.0) == landmarks_in_scan(scan(r), CFG).problems
    assert beam_problems(r, float("inf")) == {"nan_beams": 2, "negative_beams": 1}


def _same_serialization(data: bytes, msg) -> None:
    """rclpy's serialization of ``msg`` but for its (uninitialized) padding, zero in ``data``."""
    from rclpy.serialization import deserialize_message, serialize_message

    ref = serialize_message(msg)
    assert len(data) == len(ref)
    assert all(data[i] == 0 for i in range(len(ref)) if data[i] != ref[i])
    assert deserialize_message(data, type(msg)) == msg


@pytest.mark.parametrize("frame", ["laser", "odd", "agv7/a_long_laser_frame_name_x"])
@pytest.mark.parametrize("ranges", [RANGES, np.full(7, 5.0), np.array([5.0, 2.0, 5.0, 5.0, 2.0,
                                                                       5.0, 5.0])])
def test_detection_bytes_are_the_old_messages(frame, ranges):
    """What the node publishes (bytes) is the serialization of what it published as messages."""
    from agv_msgs_py.conversions import cdr_header

    cfg = DetectorConfig(cluster_breakpoint_angle_rad=0.5, robot=RobotDescription(laser_frame=""))
    msg = scan(ranges=ranges, frame=frame)
    rods = landmarks_in_scan(msg, cfg).rods
    lm, shapes = detection_bytes(cdr_header(msg.header), rods)
    _same_serialization(lm, landmarks_from_scan(msg, cfg))
    _same_serialization(shapes, shape_cloud(msg, rods))
