"""agv_msgs_py.cdr: the fast decoders equal rclpy's deserialize_message, the encoders rosbags'
serialize_cdr byte for byte (zero padding) and rclpy's serialize_message but for its padding
(rclpy leaves the alignment bytes uninitialized)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from geometry_msgs.msg import PoseArray, Vector3Stamped
from nav_msgs.msg import Odometry, Path
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState, LaserScan

from agv_msgs_py.cdr import (
    CdrError,
    CdrHeader,
    decode_header,
    decode_joint_state,
    decode_laser_scan,
    decode_planar_odometry,
    decode_pose_array,
    decode_tf_message,
    doubles_after_header,
    encode_joint_state,
    encode_path,
    encode_planar_odometry,
    encode_point_array,
    encode_point_cloud,
    encode_pose_stamped,
    encode_tf_message,
    encode_twist,
    encode_twist_stamped,
    encode_vector3_stamped,
)
from agv_msgs_py.conventions import FRAME_BASE_LINK, FRAME_LASER, FRAME_MAP
from agv_msgs_py.conversions import (
    LandmarkShapes,
    cdr_joint_state,
    cdr_laser_scan,
    cdr_planar_odometry,
    cdr_pose_array,
    landmark_shape_records,
    landmark_shapes_from_cloud,
    make_header,
    make_joint_state,
    make_landmark_array,
    make_landmark_shape_cloud,
    make_odometry,
    make_pose_stamped,
    make_scan,
    make_tf_message,
    make_twist,
    make_twist_stamped,
    make_vector3_stamped,
    odometry_to_planar,
    path_from_poses,
    tf_message_available,
    tf_message_to_planar,
)
from agv_msgs_py.geometry import yaw_to_quaternion
from agv_msgs_py.robot import LASER_MAX_RANGE_M, LASER_MIN_RANGE_M, LASER_RESOLUTION_RAD
from agv_msgs_py.tf import StampedTransform

MS = 1_000_000
BEAMS = 361
STORE = get_typestore(Stores.ROS2_JAZZY)


def _rosbags(msg: Any) -> Any:
    """The rosbags message with the values of an rclpy message (numeric arrays as numpy)."""
    parts = type(msg).__module__.split(".")
    cls = STORE.types[f"{parts[0]}/{parts[1]}/{type(msg).__name__}"]
    values = {}
    for name, ftype in msg.get_fields_and_field_types().items():
        v = getattr(msg, name)
        if hasattr(v, "get_fields_and_field_types"):
            v = _rosbags(v)
        elif "/" in ftype and isinstance(v, list):
            v = [_rosbags(e) for e in v]
        elif ftype.startswith("double") or ftype == "sequence<double>":
            v = np.asarray(v, dtype=np.float64)
        elif ftype == "sequence<uint8>":
            v = np.frombuffer(bytes(v), dtype=np.uint8)
        values[name] = v
    return cls(**values)


def rosbags_cdr(msg: Any) -> bytes:
    """rosbags' ``serialize_cdr`` of an rclpy message: the reference encoder (zero padding)."""
    ros = _rosbags(msg)
    return bytes(STORE.serialize_cdr(ros, ros.__msgtype__))


def assert_serialization_of(data: bytes, msg: Any) -> None:
    """``data`` is the serialization of ``msg``: rosbags' byte for byte, rclpy's
    ``serialize_message`` but for its padding (uninitialized there, zero here: every byte
    that differs is zero in ``data``), and rclpy reads ``msg`` back from it."""
    assert data == rosbags_cdr(msg)
    ref = serialize_message(msg)
    assert len(data) == len(ref)
    assert all(data[i] == 0 for i in range(len(ref)) if data[i] != ref[i])
    assert deserialize_message(data, type(msg)) == msg


#: frame ids: the usual, odd lengths (padding before the doubles: 2, 5, 6 bytes with the
#: NUL), empty, long
FRAMES = [FRAME_MAP, FRAME_BASE_LINK, "a", "odd", "laser", "", "agv7/" + "very_long_frame_" * 6]
STAMPS = [0, 1_700_000_000_123_456_789, 999_999_999, -5]  # -5 clamps to 0 as make_header


@pytest.mark.parametrize("names, pos, vel", [
    (["left_wheel_joint", "right_wheel_joint"], [1.5, -2.25], [3.0, 4.0]),
    (["a", "bb", "ccc"], [0.1, 0.2, 0.3], []),  # odd lengths: alignment; no velocities
    ([], [], []),
])
def test_joint_state_decoder_equals_rclpy(names: list[str], pos: list[float],
                                          vel: list[float]) -> None:
    msg = make_joint_state(1_234_567_891 * 7, names, pos, vel)
    msg.header.frame_id = "odd_frame"  # 10 bytes with NUL: padding before the names
    msg.effort = [9.0] * len(names)
    ref = deserialize_message(serialize_message(msg), JointState)
    got = decode_joint_state(serialize_message(msg))
    assert (got.header.sec, got.header.nanosec) == (ref.header.stamp.sec,
                                                     ref.header.stamp.nanosec)
    assert got.header.frame_id == ref.header.frame_id and got.name == list(ref.name)
    assert np.array_equal(got.position, np.asarray(ref.position))
    assert np.array_equal(got.velocity, np.asarray(ref.velocity))
    assert np.array_equal(got.effort, np.asarray(ref.effort))


def test_laser_scan_decoder_equals_rclpy_and_is_zero_copy() -> None:
    rng = np.random.default_rng(0)
    ranges = rng.uniform(0.1, 20.0, BEAMS).astype(np.float32)
    ranges[[0, 7, 100]] = (np.inf, np.nan, -np.inf)
    msg = make_scan(3 * MS + 17, FRAME_LASER, ranges, -math.pi / 2, LASER_RESOLUTION_RAD,
                    LASER_MIN_RANGE_M, LASER_MAX_RANGE_M, scan_time=0.04)
    msg.intensities = [float(v) for v in range(BEAMS)]
    data = serialize_message(msg)
    ref = deserialize_message(data, LaserScan)
    got = decode_laser_scan(data)
    assert got.header.stamp_ns == 3 * MS + 17 and got.header.frame_id == FRAME_LASER
    for f in ("angle_min", "angle_max", "angle_increment", "time_increment", "scan_time",
              "range_min", "range_max"):
        assert getattr(got, f) == getattr(ref, f), f
    assert np.array_equal(got.ranges, np.asarray(ref.ranges, dtype=np.float32), equal_nan=True)
    assert np.array_equal(got.intensities, np.asarray(ref.intensities, dtype=np.float32))
    assert got.ranges.base is not None and not got.ranges.flags.writeable  # a view of the bytes


def test_pose_array_decoder_and_encoder_round_trip() -> None:
    pts = np.array([[1.0, -2.0], [3.5, 0.25], [-0.125, 8.0]])
    msg = make_landmark_array(make_header(42 * MS, FRAME_LASER), pts)
    data = encode_point_array(42 * MS, FRAME_LASER, pts)
    assert data == rosbags_cdr(msg)
    assert encode_point_array(7, "map", np.zeros((0, 2))) == rosbags_cdr(
        make_landmark_array(make_header(7, "map"), np.zeros((0, 2))))
    raw = serialize_message(msg)  # rclpy: same bytes except uninitialized padding
    assert len(raw) == len(data)
    got = decode_pose_array(raw)
    assert got.header.stamp_ns == 42 * MS and got.header.frame_id == FRAME_LASER
    assert np.array_equal(got.points_xy(), pts)
    assert np.array_equal(got.poses[:, 6], np.ones(3)) and decode_pose_array(
        encode_point_array(0, "m", np.zeros((0, 2)))).poses.shape == (0, 7)


def test_planar_odometry_encoder_equals_rosbags_on_the_message() -> None:
    cov = np.array([[1e-4, 2e-5, -3e-6], [2e-5, 4e-4, 5e-6], [-3e-6, 5e-6, 1e-3]])
    args = (1_700_000_000_123_456_789, FRAME_MAP, FRAME_BASE_LINK, [1.5, -0.25, 2.9], cov,
            0.45, -0.2)
    data = encode_planar_odometry(*args)
    assert data == rosbags_cdr(make_odometry(*args))
    assert encode_planar_odometry(-5, "m", "odd_child", [0, 0, 0], np.eye(3), 0, 0) == \
        rosbags_cdr(make_odometry(-5, "m", "odd_child", [0, 0, 0], np.eye(3), 0, 0))
    back = deserialize_message(data, Odometry)
    assert back.child_frame_id == FRAME_BASE_LINK and back.twist.twist.angular.z == -0.2
    assert back.pose.covariance[35] == 1e-3 and back.pose.covariance[5] == -3e-6


@pytest.mark.parametrize("names, pos, vel", [
    (["left_wheel_joint", "right_wheel_joint"], [1.5, -2.25], [0.5, 3.0]),
    (["a"], [0.125], None),  # no velocities
    (["abc", "de"], [1.0, 2.0], [1.0]),  # odd lengths: padding before each array
    ([], [], None),
])
def test_joint_state_encoder_equals_rosbags(names: list[str], pos: list[float],
                                            vel: list[float] | None) -> None:
    msg = make_joint_state(1_700_000_000_000_000_123, names, pos, vel)
    data = encode_joint_state(1_700_000_000_000_000_123, names, pos, vel)
    assert data == rosbags_cdr(msg)
    back = decode_joint_state(data)
    assert back.name == names and np.array_equal(back.position, pos)
    assert np.array_equal(back.velocity, [] if vel is None else vel) and back.effort.size == 0


def test_unusable_bytes_raise_cdr_error() -> None:
    data = serialize_message(make_joint_state(0, ["a"], [1.0]))
    with pytest.raises(CdrError, match="not little-endian"):
        decode_joint_state(b"\x00\x00" + data[2:])  # big-endian encapsulation
    with pytest.raises(CdrError):
        decode_joint_state(data[:-16])  # truncated inside the positions
    with pytest.raises(CdrError):
        decode_laser_scan(data[:12])
    with pytest.raises(CdrError, match="3 poses run past the end"):
        decode_pose_array(encode_point_array(0, "m", np.ones((3, 2)))[:-8])


def test_header_and_doubles_after_it_match_rclpy_serialization() -> None:
    odom = Odometry()
    odom.header.stamp.sec, odom.header.stamp.nanosec = 7, 250
    odom.header.frame_id, odom.child_frame_id = "map", "base_link"
    odom.pose.pose.position.x, odom.pose.pose.position.y = 1.5, -2.25
    odom.twist.twist.linear.x = -0.7
    data = serialize_message(odom)
    assert decode_header(data) == CdrHeader(7, 250, "map")
    assert doubles_after_header(data, 2, strings=1) == (1.5, -2.25)
    assert doubles_after_header(data, 1, strings=1, skip=7 + 36) == (-0.7,)
    vec = Vector3Stamped()
    vec.header.frame_id = "base_link_with_a_longer_name"
    vec.vector.x, vec.vector.y, vec.vector.z = 3.0, 4.0, 5.0
    assert doubles_after_header(serialize_message(vec), 3) == (3.0, 4.0, 5.0)
    with pytest.raises(CdrError, match="no 3 doubles"):
        doubles_after_header(data[:40], 3, strings=1)


def _rosbags_tf_message(transforms: list[StampedTransform]) -> Any:
    """rosbags' own TFMessage of planar transforms (no tf2_msgs needed)."""
    t = STORE.types
    return t["tf2_msgs/msg/TFMessage"](transforms=[
        t["geometry_msgs/msg/TransformStamped"](
            header=t["std_msgs/msg/Header"](
                stamp=t["builtin_interfaces/msg/Time"](sec=tr.stamp_ns // 10**9,
                                                       nanosec=tr.stamp_ns % 10**9),
                frame_id=tr.parent),
            child_frame_id=tr.child,
            transform=t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](x=tr.pose[0], y=tr.pose[1], z=0.0),
                rotation=t["geometry_msgs/msg/Quaternion"](*yaw_to_quaternion(tr.pose[2]))))
        for tr in transforms])


TF_CASES = [
    [StampedTransform(12 * 10**9 + 123, "map", "odom", (1.0, -2.0, 0.3)),
     StampedTransform(5, "odom", "base_link", (0.1, 0.2, -3.0))],  # odd-length frame names
    [StampedTransform(0, "base_link", "laser", (0.45, 0.05, math.pi))],
    [],
]


@pytest.mark.parametrize("transforms", TF_CASES)
def test_tf_message_encoder_equals_rosbags_and_decodes_back(
        transforms: list[StampedTransform]) -> None:
    data = encode_tf_message(transforms)
    ref = _rosbags_tf_message(transforms)
    assert data == bytes(STORE.serialize_cdr(ref, "tf2_msgs/msg/TFMessage"))
    back = decode_tf_message(data)
    assert [(t.stamp_ns, t.parent, t.child) for t in back] == [
        (t.stamp_ns, t.parent, t.child) for t in transforms]
    for got, want in zip(back, transforms, strict=True):
        assert np.allclose(got.pose[:2], want.pose[:2], atol=0.0)
        assert math.cos(got.pose[2] - want.pose[2]) == pytest.approx(1.0, abs=1e-15)


@pytest.mark.skipif(not tf_message_available(), reason="needs tf2_msgs (make build makes it)")
def test_tf_message_decoder_reads_rclpy_serialization() -> None:
    from tf2_msgs.msg import TFMessage

    transforms = TF_CASES[0]
    raw = serialize_message(make_tf_message(transforms))  # padding may be uninitialized
    assert len(raw) == len(encode_tf_message(transforms))
    assert decode_tf_message(raw) == decode_tf_message(encode_tf_message(transforms))
    back = tf_message_to_planar(deserialize_message(encode_tf_message(transforms), TFMessage))
    assert back == decode_tf_message(encode_tf_message(transforms))
    with pytest.raises(CdrError, match="bad TFMessage"):
        decode_tf_message(raw[:-20])


@pytest.mark.parametrize("frame", [FRAME_MAP, "odom", "a_frame_of_odd_length"])
@pytest.mark.parametrize("n", [0, 1, 2, 5])
def test_path_encoder_equals_rosbags_on_path_from_poses(frame: str, n: int) -> None:
    rng = np.random.default_rng(n)
    poses = np.column_stack([rng.uniform(-10, 10, (n, 2)), rng.uniform(-math.pi, math.pi, n)])
    stamps = 1_700_000_000_000_000_000 + np.arange(n) * 20 * MS + 7
    msg = path_from_poses(9 * MS, frame, [make_pose_stamped(int(t), frame, p)
                                          for t, p in zip(stamps, poses, strict=True)])
    data = encode_path(9 * MS, frame, stamps, poses)
    assert data == rosbags_cdr(msg)
    back = deserialize_message(data, Path)
    assert len(back.poses) == n and all(p.header.frame_id == frame for p in back.poses)


def test_path_encoder_refuses_mismatched_lengths() -> None:
    with pytest.raises(CdrError, match="2 stamps for 3 poses"):
        encode_path(0, "map", [1, 2], np.zeros((3, 3)))


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("stamp", STAMPS)
def test_pose_stamped_encoder_equals_the_message_of_make_pose_stamped(frame: str,
                                                                       stamp: int) -> None:
    for pose in ([1.5, -0.25, 2.9], (0.0, 0.0, 0.0), np.array([-1e3, 7.125, -math.pi])):
        assert_serialization_of(encode_pose_stamped(stamp, frame, pose),
                                make_pose_stamped(stamp, frame, pose))


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("stamp", STAMPS)
def test_twist_stamped_and_vector3_stamped_encoders_equal_the_old_messages(frame: str,
                                                                           stamp: int) -> None:
    for v, w in ((0.0, 0.0), (0.45, -0.2), (-1.25, 3.5e-9)):
        assert_serialization_of(encode_twist_stamped(stamp, frame, v, w),
                                make_twist_stamped(stamp, frame, v, w))
    for xyz in ([0.0, 0.0, 0.0], (0.01, -0.02, 0.3), np.array([1e-12, 5.0, -math.pi])):
        assert_serialization_of(encode_vector3_stamped(stamp, frame, xyz),
                                make_vector3_stamped(stamp, frame, xyz))


def test_twist_encoder_equals_make_twist() -> None:
    for v, w in ((0.0, 0.0), (0.45, -0.2), (np.float64(-1.25), np.float64(2.0))):
        assert_serialization_of(encode_twist(v, w), make_twist(v, w))


def _shapes(n: int, seed: int = 0) -> LandmarkShapes:
    rng = np.random.default_rng(seed)
    sigma = rng.uniform(0.001, 0.02, n)
    sigma[::2] = np.inf  # unbounded
    return LandmarkShapes(rng.uniform(-20.0, 20.0, (n, 2)), rng.uniform(0.03, 0.08, n), sigma,
                          rng.uniform(0.0, 0.03, n), np.where(sigma > 1, np.inf, 0.1),
                          rng.integers(1, 40, n))


@pytest.mark.parametrize("frame", ["laser", "odd", "", "agv7/" + "very_long_frame_" * 6])
@pytest.mark.parametrize("n", [0, 1, 3, 12])
def test_point_cloud_encoder_equals_make_landmark_shape_cloud(frame: str, n: int) -> None:
    shapes = _shapes(n, seed=n)
    for stamp in (1_234_567_890, 0):
        msg = make_landmark_shape_cloud(make_header(stamp, frame), shapes)
        data = encode_point_cloud(stamp, frame, landmark_shape_records(shapes))
        assert_serialization_of(data, msg)
        # a (sec, nanosec) stamp is taken verbatim (the scan's header)
        assert encode_point_cloud((stamp // 10**9, stamp % 10**9), frame,
                                  landmark_shape_records(shapes)) == data
        back = landmark_shapes_from_cloud(deserialize_message(data, type(msg)))
        assert back.beams.tolist() == list(shapes.beams)
        assert np.array_equal(back.diameter_sigma_m, shapes.diameter_sigma_m.astype(np.float32))


def test_point_cloud_encoder_refuses_fields_without_a_point_field_type() -> None:
    with pytest.raises(CdrError, match="no PointField datatype"):
        encode_point_cloud(0, "laser", np.zeros(2, dtype=[("x", "<f4"), ("v", ">f8")]))
    with pytest.raises(CdrError, match="no PointField datatype"):
        encode_point_cloud(0, "laser", np.zeros(2, dtype=[("xy", "<f4", (2,))]))


def _odometry(stamp: int, frame: str, child: str, seed: int) -> Odometry:
    """An Odometry with every field set (3-D pose, full covariances): what other publishers
    may send, beyond what ``make_odometry`` fills."""
    rng = np.random.default_rng(seed)
    msg = Odometry(header=make_header(stamp, frame), child_frame_id=child)
    p = msg.pose.pose
    p.position.x, p.position.y, p.position.z = rng.normal(0.0, 10.0, 3).tolist()
    q = rng.normal(size=4)
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = (
        q / np.linalg.norm(q)).tolist()
    msg.pose.covariance = rng.normal(size=36).tolist()
    t = msg.twist.twist
    t.linear.x, t.linear.y, t.linear.z = rng.normal(size=3).tolist()
    t.angular.x, t.angular.y, t.angular.z = rng.normal(size=3).tolist()
    msg.twist.covariance = rng.normal(size=36).tolist()
    return msg


def _same_planar(got: Any, want: Any) -> None:
    assert got.stamp_ns == want.stamp_ns
    assert np.array_equal(got.pose, want.pose) and got.pose.shape == (3,)
    assert np.array_equal(got.covariance, want.covariance) and got.covariance.shape == (3, 3)
    assert (got.linear_velocity, got.angular_velocity) == (want.linear_velocity,
                                                          want.angular_velocity)


@pytest.mark.parametrize("frame, child", [(FRAME_MAP, FRAME_BASE_LINK), ("odd", "a"),
                                          ("", "agv7/" + "very_long_frame_" * 6)])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_planar_odometry_decoder_equals_odometry_to_planar(frame: str, child: str,
                                                           seed: int) -> None:
    msg = _odometry(1_700_000_000_000_000_000 + seed, frame, child, seed)
    got = decode_planar_odometry(serialize_message(msg))  # rclpy's bytes: garbage padding
    assert got.header == CdrHeader(msg.header.stamp.sec, msg.header.stamp.nanosec, frame)
    assert got.child_frame_id == child
    _same_planar(got, odometry_to_planar(msg))
    _same_planar(cdr_planar_odometry(msg), got)  # the rclpy fallback's view
    assert cdr_planar_odometry(msg).header == got.header


def test_planar_odometry_round_trip_through_the_encoder() -> None:
    cov = np.array([[1e-4, 2e-5, -3e-6], [2e-5, 4e-4, 5e-6], [-3e-6, 5e-6, 1e-3]])
    for stamp, frame, child, pose, v, w in (
            (1_700_000_000_123_456_789, FRAME_MAP, FRAME_BASE_LINK, [1.5, -0.25, 2.9], 0.45, -0.2),
            (0, "m", "odd_child", [0.0, 0.0, 0.0], 0.0, 0.0),
            (5, "", "", [-3.0, 1e3, -3.1], -1.0, 2.0)):
        got = decode_planar_odometry(encode_planar_odometry(stamp, frame, child, pose, cov, v, w))
        assert (got.stamp_ns, got.header.frame_id, got.child_frame_id) == (stamp, frame, child)
        assert np.array_equal(got.covariance, cov) and (got.linear_velocity,
                                                        got.angular_velocity) == (v, w)
        assert np.allclose(got.pose[:2], pose[:2], rtol=0, atol=0)
        assert got.pose[2] == pytest.approx(pose[2], abs=1e-15)
        _same_planar(got, odometry_to_planar(make_odometry(stamp, frame, child, pose, cov, v, w)))


def test_planar_odometry_decoder_refuses_short_or_foreign_bytes() -> None:
    data = serialize_message(_odometry(7, FRAME_MAP, FRAME_BASE_LINK, 0))
    with pytest.raises(CdrError, match="bad Odometry"):
        decode_planar_odometry(data[:-8])  # the twist covariance cut short
    with pytest.raises(CdrError, match="not little-endian"):
        decode_planar_odometry(b"\x00\x00" + data[2:])
    with pytest.raises(CdrError):
        decode_planar_odometry(data[:30])  # inside the child frame id


def test_rclpy_fallback_views_equal_the_decoders() -> None:
    """``cdr_*`` of a message (what a raw subscription falls back to) equals the decoder's
    reading of the message's bytes."""
    scan = make_scan(3 * MS + 17, "odd", np.linspace(0.1, 20.0, BEAMS), -math.pi / 2,
                     LASER_RESOLUTION_RAD, LASER_MIN_RANGE_M, LASER_MAX_RANGE_M, scan_time=0.04)
    scan.intensities = [float(v) for v in range(BEAMS)]
    data = serialize_message(scan)
    # the fallback sees rclpy's message of the bytes (float32 fields rounded)
    got, want = cdr_laser_scan(deserialize_message(data, LaserScan)), decode_laser_scan(data)
    assert got.header == want.header and got[1:8] == want[1:8]
    assert np.array_equal(got.ranges, want.ranges) and np.array_equal(got.intensities,
                                                                      want.intensities)
    js = make_joint_state(1_700_000_000_000_000_123, ["left", "right_wheel"], [1.5, -2.0],
                          [0.25, 3.0])
    js.effort = [1.0, 2.0]
    got_js, want_js = cdr_joint_state(js), decode_joint_state(serialize_message(js))
    assert got_js.header == want_js.header and got_js.name == want_js.name
    for f in ("position", "velocity", "effort"):
        assert np.array_equal(getattr(got_js, f), getattr(want_js, f)), f
    for pts in (np.zeros((0, 2)), np.array([[1.0, -2.0], [3.5, 0.25]])):
        pa = make_landmark_array(make_header(42 * MS, FRAME_LASER), pts)
        if len(pts):
            pa.poses[0].position.z = 0.5
        got_pa, want_pa = cdr_pose_array(pa), decode_pose_array(serialize_message(pa))
        assert got_pa.header == want_pa.header
        assert np.array_equal(got_pa.poses, want_pa.poses) and got_pa.poses.shape == (len(pts), 7)
        assert np.array_equal(cdr_pose_array(deserialize_message(serialize_message(pa),
                                                                 PoseArray)).poses, got_pa.poses)
