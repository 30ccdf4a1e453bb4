"""RawReader: the fast decoder for its bytes, rclpy's deserialize_message for the rest (counted,
warned about), None for bytes neither reads."""

from __future__ import annotations

import numpy as np
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from rosbags.typesys import Stores, get_typestore

from agv_msgs_py.cdr import CdrPlanarOdometry, decode_planar_odometry
from agv_msgs_py.conversions import cdr_planar_odometry, make_odometry
from agv_msgs_py.raw_topics import RawReader

STORE = get_typestore(Stores.ROS2_JAZZY)


class _Warner:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def warn(self, cause: str, message: str) -> None:
        self.lines.append((cause, message))


def _reader(warner: _Warner) -> RawReader[CdrPlanarOdometry]:
    return RawReader(warner, "/slam/odom", Odometry, decode_planar_odometry,  # type: ignore[arg-type]
                     cdr_planar_odometry)


def test_fast_path_takes_the_bytes_and_warns_nothing() -> None:
    w = _Warner()
    read = _reader(w)
    msg = make_odometry(7_000_000_123, "map", "base_link", [1.0, 2.0, 0.5], np.eye(3), 0.3, -0.1)
    got = read(serialize_message(msg))
    assert got is not None and got.stamp_ns == 7_000_000_123 and got.linear_velocity == 0.3
    assert (read.fallbacks, read.undecodable, w.lines) == (0, 0, [])


def test_big_endian_bytes_go_through_rclpy_with_the_same_result() -> None:
    w = _Warner()
    read = _reader(w)
    msg = make_odometry(7_000_000_123, "map", "base_link", [1.0, 2.0, 0.5], np.eye(3), 0.3, -0.1)
    ros = STORE.deserialize_cdr(serialize_message(msg), "nav_msgs/msg/Odometry")
    big = bytes(STORE.serialize_cdr(ros, "nav_msgs/msg/Odometry", little_endian=False))
    assert big[1] == 0  # CDR_BE: the fast decoder refuses it
    got, want = read(big), read(serialize_message(msg))
    assert got is not None and want is not None
    assert got.header == want.header and np.array_equal(got.pose, want.pose)
    assert np.array_equal(got.covariance, want.covariance)
    assert read.fallbacks == 1 and read.undecodable == 0
    assert w.lines[0][0] == "cdr_fallback /slam/odom" and "decoded with rclpy" in w.lines[0][1]


def test_bytes_neither_reads_are_dropped_not_raised() -> None:
    w = _Warner()
    read = _reader(w)
    assert read(b"\x00\x07garbage") is None
    assert read.fallbacks == 1 and read.undecodable == 1
    assert [c for c, _ in w.lines] == ["cdr_fallback /slam/odom", "undecodable /slam/odom"]
