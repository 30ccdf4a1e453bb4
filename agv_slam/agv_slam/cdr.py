"""Deterministic CDR encoding of the messages ``slam_offline`` writes (Odometry, PoseArray).

``rclpy.serialization.serialize_message`` leaves CDR alignment padding uninitialized
(e.g. the bytes after ``child_frame_id``), so the same message serializes to different
bytes from run to run. ``slam_offline`` promises byte-identical output, so it encodes
its outputs here — plain little-endian XCDR1, as Fast-CDR writes it, with zero padding —
and hands the bytes to ``McapWriter.write_serialized``. The tests check that rclpy
deserializes them to the original message and that they equal rclpy's bytes outside
the padding.
"""

from __future__ import annotations

import struct

from geometry_msgs.msg import Pose, PoseArray
from nav_msgs.msg import Odometry
from std_msgs.msg import Header

_ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR little-endian


class _Buf:
    def __init__(self) -> None:
        self.b = bytearray()

    def align(self, n: int) -> None:
        pad = -len(self.b) % n
        if pad:
            self.b += b"\x00" * pad

    def u32(self, v: int) -> None:
        self.align(4)
        self.b += struct.pack("<I", v)

    def string(self, s: str) -> None:
        data = s.encode("utf-8") + b"\x00"
        self.u32(len(data))
        self.b += data

    def doubles(self, vals: object) -> None:
        self.align(8)
        seq = list(vals)  # type: ignore[call-overload]
        self.b += struct.pack(f"<{len(seq)}d", *seq)

    def header(self, h: Header) -> None:
        self.align(4)
        self.b += struct.pack("<iI", h.stamp.sec, h.stamp.nanosec)
        self.string(h.frame_id)

    def pose(self, p: Pose) -> None:
        q, o = p.position, p.orientation
        self.doubles((q.x, q.y, q.z, o.x, o.y, o.z, o.w))


def encode_odometry(msg: Odometry) -> bytes:
    """CDR bytes of a nav_msgs/Odometry with zeroed padding."""
    w = _Buf()
    w.header(msg.header)
    w.string(msg.child_frame_id)
    w.pose(msg.pose.pose)
    w.doubles(msg.pose.covariance)
    t = msg.twist.twist
    w.doubles((t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z))
    w.doubles(msg.twist.covariance)
    return _ENCAPSULATION + bytes(w.b)


def encode_pose_array(msg: PoseArray) -> bytes:
    """CDR bytes of a geometry_msgs/PoseArray with zeroed padding."""
    w = _Buf()
    w.header(msg.header)
    w.u32(len(msg.poses))
    for p in msg.poses:
        w.pose(p)
    return _ENCAPSULATION + bytes(w.b)
