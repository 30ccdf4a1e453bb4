"""The CDR codec: zero-padded encoders for slam_offline's outputs, fast decoders for its inputs.

Little-endian XCDR1 as Fast-DDS / rosbag2 write it. Bytes the decoders do not handle raise
:class:`CdrError` (the caller falls back to rclpy). Why hand code and not rosbags or rclpy,
with the measurements (``bench/bench_codec.py``): ``docs/bag_io.md``.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from agv_msgs_py.errors import AgvMsgsError
from agv_msgs_py.geometry import quaternion_to_yaw, yaw_to_quaternion
from agv_msgs_py.tf import StampedTransform

FloatArray = npt.NDArray[np.float64]

_ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR little-endian
_BODY = 4  # bytes before the aligned body
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_F32x7 = struct.Struct("<7f")
_F64x7 = struct.Struct("<7d")
#: 6×6 row-major slots of the planar (x, y, yaw) covariance (agv_msgs_py.conversions).
_COV6_SLOTS = (0, 1, 5, 6, 7, 11, 30, 31, 35)


class CdrError(AgvMsgsError, ValueError):
    """Bytes that the fast decoders do not handle (the caller falls back to rclpy)."""


# --- encoding -------------------------------------------------------------------------
class _Buf:
    def __init__(self) -> None:
        self.b = bytearray()

    def align(self, n: int) -> None:
        pad = -len(self.b) % n
        if pad:
            self.b += b"\x00" * pad

    def u32(self, v: int) -> None:
        self.align(4)
        self.b += _U32.pack(v)

    def string(self, s: str) -> None:
        data = s.encode("utf-8") + b"\x00"
        self.u32(len(data))
        self.b += data

    def stamp(self, sec: int, nanosec: int) -> None:
        self.align(4)
        self.b += _STAMP.pack(sec, nanosec)


@functools.lru_cache(maxsize=256)
def _cdr_string(s: str) -> bytes:
    """A CDR string's length-prefixed bytes (u32 length incl. the NUL, data, NUL)."""
    data = s.encode("utf-8") + b"\x00"
    return _U32.pack(len(data)) + data


def _split_ns(stamp_ns: int) -> tuple[int, int]:
    """Int nanoseconds → (sec, nanosec), negative clamped to 0 (as ``ns_to_stamp``)."""
    ns = max(int(stamp_ns), 0)
    return ns // 1_000_000_000, ns % 1_000_000_000


class _Layout:
    """A fixed message layout as one ``struct`` format: what :class:`_Buf` would write,
    with the strings as constant fields and zero padding as pad bytes (``x``).

    For messages whose strings repeat (frame ids): one ``pack`` call per message, the
    strings passed as their :func:`_cdr_string` bytes.
    """

    def __init__(self) -> None:
        self.fmt = ["<"]
        self.size = 0

    def _add(self, code: str, nbytes: int) -> None:
        self.fmt.append(code)
        self.size += nbytes

    def align(self, n: int) -> None:
        pad = -self.size % n
        if pad:
            self._add(f"{pad}x", pad)

    def values(self, code: str, count: int) -> None:
        """``count`` variable numbers of one struct code (their size must be aligned)."""
        self._add(f"{count}{code}", struct.calcsize(f"<{code}") * count)

    def string(self, s: str) -> None:
        n = len(_cdr_string(s))
        self.align(4)
        self._add(f"{n}s", n)

    def stamped_frames(self, frame_id: str, child_frame_id: str) -> None:
        """A std_msgs/Header (stamp sec, nanosec; frame_id), a child frame id, then the
        alignment of the float64 fields that follow (Odometry, TransformStamped)."""
        self.align(4)
        self.values("i", 1)
        self.values("I", 1)
        self.string(frame_id)
        self.string(child_frame_id)
        self.align(8)

    def build(self) -> struct.Struct:
        return struct.Struct("".join(self.fmt))


_ZEROS36 = (0.0,) * 36


@functools.cache
def _odometry_struct(frame_id: str, child_frame_id: str) -> struct.Struct:
    lay = _Layout()
    lay.stamped_frames(frame_id, child_frame_id)
    lay.values("d", 85)
    return lay.build()


def encode_planar_odometry(stamp_ns: int, frame_id: str, child_frame_id: str,
                           pose2d: npt.ArrayLike, cov3: npt.ArrayLike, linear_velocity: float,
                           angular_velocity: float) -> bytes:
    """nav_msgs/Odometry bytes of ``make_odometry(...)`` without building the message.

    Planar pose (x [m], y [m], yaw [rad]) → position (x, y, 0) and the yaw quaternion;
    its 3×3 covariance in the (x, y, yaw) slots of the 6×6; twist (v, 0, 0, 0, 0, ω)
    with zero covariance — the conventions of ``agv_msgs_py.conversions.make_odometry``.
    """
    x, y, yaw = np.asarray(pose2d, dtype=float).reshape(3).tolist()
    c = np.asarray(cov3, dtype=float).reshape(9).tolist()
    sec, nsec = _split_ns(stamp_ns)
    return _ENCAPSULATION + _odometry_struct(frame_id, child_frame_id).pack(
        sec, nsec, _cdr_string(frame_id), _cdr_string(child_frame_id),
        x, y, 0.0, *yaw_to_quaternion(yaw),
        c[0], c[1], 0.0, 0.0, 0.0, c[2], c[3], c[4], 0.0, 0.0, 0.0, c[5],
        *_ZEROS36[:18], c[6], c[7], 0.0, 0.0, 0.0, c[8],
        float(linear_velocity), 0.0, 0.0, 0.0, 0.0, float(angular_velocity), *_ZEROS36)


def encode_point_array(stamp_ns: int | tuple[int, int], frame_id: str,
                       points_xy: npt.ArrayLike) -> bytes:
    """geometry_msgs/PoseArray bytes of ``make_landmark_array(header, points)``.

    One pose per point: position (x, y, 0), identity orientation. ``stamp_ns`` is int
    nanoseconds or a (sec, nanosec) pair taken verbatim from another header.
    """
    sec, nsec = _split_ns(stamp_ns) if isinstance(stamp_ns, int) else stamp_ns
    pts = np.asarray(points_xy, dtype=float).reshape(-1, 2)
    w = _Buf()
    w.stamp(sec, nsec)
    w.string(frame_id)
    w.u32(pts.shape[0])
    if pts.shape[0]:
        w.align(8)
    poses = np.zeros((pts.shape[0], 7))
    poses[:, :2] = pts
    poses[:, 6] = 1.0
    return _ENCAPSULATION + bytes(w.b) + poses.tobytes()


def encode_joint_state(stamp_ns: int, names: Sequence[str], positions: npt.ArrayLike,
                       velocities: npt.ArrayLike | None = None) -> bytes:
    """sensor_msgs/JointState bytes of ``make_joint_state(stamp_ns, names, ...)`` (empty
    frame_id, no efforts) with zeroed padding."""
    pos = np.asarray(positions, dtype="<f8").reshape(-1)
    vel = np.zeros(0) if velocities is None else np.asarray(velocities, dtype="<f8").reshape(-1)
    w = _Buf()
    w.stamp(*_split_ns(stamp_ns))
    w.string("")
    w.u32(len(names))
    for name in names:
        w.string(name)
    for arr in (pos, vel):
        w.u32(arr.size)
        if arr.size:
            w.align(8)
            w.b += arr.tobytes()
    w.u32(0)  # effort
    return _ENCAPSULATION + bytes(w.b)


@functools.cache
def _tf_struct(frames: tuple[tuple[str, str], ...]) -> struct.Struct:
    lay = _Layout()
    lay.values("I", 1)
    for parent, child in frames:
        lay.stamped_frames(parent, child)
        lay.values("d", 7)
    return lay.build()


def encode_tf_message(transforms: Sequence[StampedTransform]) -> bytes:
    """tf2_msgs/TFMessage bytes of planar transforms (``make_tf_message`` without tf2_msgs).

    Each TransformStamped: header (stamp, parent frame), child frame, translation
    (x, y, 0) and the yaw quaternion — the conventions of ``make_transform_stamped``.
    """
    args: list[object] = [len(transforms)]
    for t in transforms:
        x, y, yaw = t.pose
        args.extend((*_split_ns(t.stamp_ns), _cdr_string(t.parent), _cdr_string(t.child),
                     float(x), float(y), 0.0, *yaw_to_quaternion(float(yaw))))
    frames = tuple((t.parent, t.child) for t in transforms)
    return _ENCAPSULATION + _tf_struct(frames).pack(*args)


def _pose_stamped_dtype(start: int, frame_id: str) -> np.dtype:
    """The CDR layout of a geometry_msgs/PoseStamped with ``frame_id`` that starts at body
    offset ``start`` (mod 8): stamp, the frame string, padding, position and orientation."""
    frame = _cdr_string(frame_id)
    at = 8 + len(frame)
    pose_at = at + (-(start + at) % 8)
    return np.dtype({"names": ["sec", "nanosec", "frame", "pose"],
                     "formats": ["<i4", "<u4", f"S{len(frame)}", ("<f8", (7,))],
                     "offsets": [0, 4, 8, pose_at], "itemsize": pose_at + 56})


def encode_path(stamp_ns: int, frame_id: str, stamps_ns: npt.ArrayLike,
                poses2d: npt.ArrayLike) -> bytes:
    """nav_msgs/Path bytes of planar poses (``path_from_poses`` of ``make_pose_stamped``
    messages, each with ``frame_id``), built with numpy: O(n) copies, no message objects.

    ``stamps_ns`` (n,) int nanoseconds, ``poses2d`` (n, 3) x [m], y [m], yaw [rad].
    """
    poses = np.asarray(poses2d, dtype=float).reshape(-1, 3)
    stamps = np.maximum(np.asarray(stamps_ns, dtype=np.int64).reshape(-1), 0)
    n = poses.shape[0]
    if stamps.shape[0] != n:
        raise CdrError(f"encode_path: {stamps.shape[0]} stamps for {n} poses")
    w = _Buf()
    w.stamp(*_split_ns(stamp_ns))
    w.string(frame_id)
    w.u32(n)
    out = [_ENCAPSULATION, bytes(w.b)]
    start = len(w.b)
    # each element ends 8-aligned, so all but the first start at 0 (mod 8)
    for lo, hi in ((0, min(1, n)), (1, n)):
        if hi <= lo:
            continue
        elems = np.zeros(hi - lo, dtype=_pose_stamped_dtype(start, frame_id))
        elems["sec"], elems["nanosec"] = np.divmod(stamps[lo:hi], 1_000_000_000)
        elems["frame"] = _cdr_string(frame_id)
        half = 0.5 * poses[lo:hi, 2]
        elems["pose"][:, 0:2] = poses[lo:hi, 0:2]
        elems["pose"][:, 5] = np.sin(half)
        elems["pose"][:, 6] = np.cos(half)
        out.append(elems.tobytes())
        start = 0
    return b"".join(out)


@functools.cache
def _stamped_doubles_struct(frame_id: str, count: int) -> struct.Struct:
    """A std_msgs/Header with ``frame_id``, the alignment to 8, ``count`` float64."""
    lay = _Layout()
    lay.values("i", 1)
    lay.values("I", 1)
    lay.string(frame_id)
    lay.align(8)
    lay.values("d", count)
    return lay.build()


def _stamped_doubles(stamp_ns: int, frame_id: str, values: Sequence[float]) -> bytes:
    """Bytes of a message that is a header and float64 fields (PoseStamped, TwistStamped,
    Vector3Stamped): one ``pack`` call."""
    sec, nsec = _split_ns(stamp_ns)
    return _ENCAPSULATION + _stamped_doubles_struct(frame_id, len(values)).pack(
        sec, nsec, _cdr_string(frame_id), *values)


def encode_pose_stamped(stamp_ns: int, frame_id: str, pose2d: Sequence[float] | FloatArray) -> bytes:
    """geometry_msgs/PoseStamped bytes of ``make_pose_stamped(stamp_ns, frame_id, pose2d)``:
    position (x, y, 0) and the yaw quaternion of a planar pose (x [m], y [m], yaw [rad])."""
    x, y, yaw = (float(v) for v in pose2d)
    return _stamped_doubles(stamp_ns, frame_id, (x, y, 0.0, *yaw_to_quaternion(yaw)))


_TWIST = struct.Struct("<6d")


def encode_twist(linear_velocity: float, angular_velocity: float) -> bytes:
    """geometry_msgs/Twist bytes of ``make_twist(v, ω)``: linear.x = v [m/s], angular.z =
    ω [rad/s], the rest zero."""
    return _ENCAPSULATION + _TWIST.pack(float(linear_velocity), 0.0, 0.0, 0.0, 0.0,
                                        float(angular_velocity))


def encode_twist_stamped(stamp_ns: int, frame_id: str, linear_velocity: float,
                         angular_velocity: float) -> bytes:
    """geometry_msgs/TwistStamped bytes of ``make_twist_stamped(stamp_ns, frame_id, v, ω)``."""
    return _stamped_doubles(stamp_ns, frame_id, (float(linear_velocity), 0.0, 0.0, 0.0, 0.0,
                                                 float(angular_velocity)))


def encode_vector3_stamped(stamp_ns: int, frame_id: str, xyz: Sequence[float] | FloatArray) -> bytes:
    """geometry_msgs/Vector3Stamped bytes of ``make_vector3_stamped(stamp_ns, frame_id, xyz)``."""
    x, y, z = (float(v) for v in xyz)
    return _stamped_doubles(stamp_ns, frame_id, (x, y, z))


#: sensor_msgs/PointField datatype of each little-endian numpy field type.
_POINT_FIELD_DATATYPES = {"|i1": 1, "|u1": 2, "<i2": 3, "<u2": 4, "<i4": 5, "<u4": 6,
                          "<f4": 7, "<f8": 8}


@functools.cache
def _point_fields(dtype: np.dtype) -> bytes:
    """The ``fields`` sequence of a PointCloud2 of ``dtype`` records (each PointField: name,
    offset, datatype, count 1), from a 4-aligned position; it ends 4-aligned."""
    w = _Buf()
    names = dtype.names or ()
    w.u32(len(names))
    for name in names:
        ftype, offset = dtype.fields[name][:2]  # type: ignore[index]
        datatype = _POINT_FIELD_DATATYPES.get(ftype.str)
        if datatype is None:
            raise CdrError(f"point field '{name}' of type {ftype.str} has no PointField "
                           "datatype (little-endian scalars only)")
        w.string(name)
        w.u32(offset)
        w.b.append(datatype)
        w.u32(1)
    return bytes(w.b)


def encode_point_cloud(stamp_ns: int | tuple[int, int], frame_id: str,
                       points: np.ndarray, is_dense: bool = True) -> bytes:
    """sensor_msgs/PointCloud2 bytes of an unordered cloud (height 1, little-endian): one
    point per record of the structured array ``points``, a PointField per dtype field (its
    name, offset and type), ``point_step`` the record size — the layout of
    ``agv_msgs_py.conversions.make_landmark_shape_cloud``. ``stamp_ns`` as
    :func:`encode_point_array`.
    """
    sec, nsec = _split_ns(stamp_ns) if isinstance(stamp_ns, int) else stamp_ns
    recs = np.ascontiguousarray(points).reshape(-1)
    step, n = recs.dtype.itemsize, recs.shape[0]
    w = _Buf()
    w.stamp(sec, nsec)
    w.string(frame_id)
    w.u32(1)  # height
    w.u32(n)  # width
    w.b += _point_fields(recs.dtype)
    w.b.append(0)  # is_bigendian
    w.u32(step)
    w.u32(step * n)  # row_step
    w.u32(step * n)
    return b"".join((_ENCAPSULATION, bytes(w.b), recs.tobytes(), b"\x01" if is_dense else b"\x00"))


# --- decoding -------------------------------------------------------------------------
class CdrHeader(NamedTuple):
    """std_msgs/Header as read from CDR."""

    sec: int
    nanosec: int
    frame_id: str

    @property
    def stamp_ns(self) -> int:
        return self.sec * 1_000_000_000 + self.nanosec


class CdrJointState(NamedTuple):
    """sensor_msgs/JointState fields (arrays are read-only views of the bytes)."""

    header: CdrHeader
    name: list[str]
    position: FloatArray
    velocity: FloatArray
    effort: FloatArray


class CdrLaserScan(NamedTuple):
    """sensor_msgs/LaserScan fields (``ranges``/``intensities``: read-only float32 views)."""

    header: CdrHeader
    angle_min: float
    angle_max: float
    angle_increment: float
    time_increment: float
    scan_time: float
    range_min: float
    range_max: float
    ranges: npt.NDArray[np.float32]
    intensities: npt.NDArray[np.float32]


class CdrPoseArray(NamedTuple):
    """geometry_msgs/PoseArray: header and (N, 7) poses (x y z qx qy qz qw), a view."""

    header: CdrHeader
    poses: FloatArray

    def points_xy(self) -> FloatArray:
        """(N, 2) positions (a copy, like ``landmark_array_to_points``)."""
        return np.array(self.poses[:, :2], dtype=float)


class CdrPlanarOdometry(NamedTuple):
    """nav_msgs/Odometry read as a planar estimate (the fields of
    ``agv_msgs_py.conversions.PlanarOdometry``, with the header and the child frame)."""

    header: CdrHeader
    child_frame_id: str
    pose: FloatArray  # (x [m], y [m], yaw [rad])
    covariance: FloatArray  # 3×3 over (x, y, yaw)
    linear_velocity: float  # twist.linear.x [m/s]
    angular_velocity: float  # twist.angular.z [rad/s]

    @property
    def stamp_ns(self) -> int:
        return self.header.stamp_ns


def _check_encapsulation(data: bytes) -> None:
    if len(data) < 8 or data[0] != 0 or data[1] != 1:
        raise CdrError("not little-endian CDR (encapsulation "
                       f"{bytes(data[:2]).hex() or 'missing'})")


def _length(data: bytes, pos: int) -> tuple[int, int]:
    """The uint32 length of a string or sequence at the next 4-aligned position after
    ``pos``: (length, position after it)."""
    pos += -(pos - _BODY) % 4
    (n,) = _U32.unpack_from(data, pos)
    return n, pos + 4


def _string(data: bytes, pos: int) -> tuple[str, int]:
    n, pos = _length(data, pos)
    end = pos + n
    if n == 0 or end > len(data) or data[end - 1] != 0:
        raise CdrError(f"bad string at byte {pos - 4} (length {n})")
    return data[pos:end - 1].decode("utf-8"), end


def _header(data: bytes) -> tuple[CdrHeader, int]:
    try:
        sec, nsec = _STAMP.unpack_from(data, _BODY)
        frame, pos = _string(data, _BODY + 8)
    except (struct.error, UnicodeDecodeError) as exc:
        raise CdrError(f"bad header: {exc}") from None
    return CdrHeader(sec, nsec, frame), pos


def _array(data: bytes, pos: int, dtype: type, size: int) -> tuple[npt.NDArray, int]:
    """A sequence of ``size``-byte numbers at ``pos``: (read-only view, next position)."""
    n, pos = _length(data, pos)
    if n:
        pos += -(pos - _BODY) % size
    end = pos + n * size
    if end > len(data):
        raise CdrError(f"sequence of {n} runs past the end ({len(data)} bytes)")
    return np.frombuffer(data, dtype=dtype, count=n, offset=pos), end


def decode_joint_state(data: bytes) -> CdrJointState:
    """sensor_msgs/JointState from CDR bytes (raises CdrError on anything unexpected)."""
    _check_encapsulation(data)
    header, pos = _header(data)
    try:
        n, pos = _length(data, pos)
        if n > len(data):
            raise CdrError(f"{n} joint names in {len(data)} bytes")
        names = []
        for _ in range(n):
            s, pos = _string(data, pos)
            names.append(s)
        position, pos = _array(data, pos, np.float64, 8)
        velocity, pos = _array(data, pos, np.float64, 8)
        effort, _ = _array(data, pos, np.float64, 8)
    except (struct.error, UnicodeDecodeError) as exc:
        raise CdrError(f"bad JointState: {exc}") from None
    return CdrJointState(header, names, position, velocity, effort)


def decode_laser_scan(data: bytes) -> CdrLaserScan:
    """sensor_msgs/LaserScan from CDR bytes; ranges stay in the buffer (zero-copy)."""
    _check_encapsulation(data)
    header, pos = _header(data)
    try:
        pos += -(pos - _BODY) % 4
        f = _F32x7.unpack_from(data, pos)
        ranges, pos = _array(data, pos + 28, np.float32, 4)
        intensities, _ = _array(data, pos, np.float32, 4)
    except struct.error as exc:
        raise CdrError(f"bad LaserScan: {exc}") from None
    return CdrLaserScan(header, f[0], f[1], f[2], f[3], f[4], f[5], f[6], ranges, intensities)


def decode_pose_array(data: bytes) -> CdrPoseArray:
    """geometry_msgs/PoseArray from CDR bytes."""
    _check_encapsulation(data)
    header, pos = _header(data)
    try:
        n, pos = _length(data, pos)
        if n:
            pos += -(pos - _BODY) % 8
        if pos + 56 * n > len(data):
            raise CdrError(f"{n} poses run past the end ({len(data)} bytes)")
        poses = np.frombuffer(data, dtype=np.float64, count=7 * n, offset=pos).reshape(n, 7)
    except struct.error as exc:
        raise CdrError(f"bad PoseArray: {exc}") from None
    return CdrPoseArray(header, poses)



_ODOMETRY_DOUBLES = struct.Struct("<85d")  # pose 7, its covariance 36, twist 6, its covariance 36


def decode_planar_odometry(data: bytes) -> CdrPlanarOdometry:
    """nav_msgs/Odometry from CDR bytes → planar pose, its (x, y, yaw) covariance block and
    (v, ω), as ``agv_msgs_py.conversions.odometry_to_planar`` reads the message (z, roll,
    pitch and the twist covariance are dropped)."""
    _check_encapsulation(data)
    header, pos = _header(data)
    try:
        child, pos = _string(data, pos)
        pos += -(pos - _BODY) % 8
        d = _ODOMETRY_DOUBLES.unpack_from(data, pos)
    except (struct.error, UnicodeDecodeError) as exc:
        raise CdrError(f"bad Odometry: {exc}") from None
    cov = np.array([d[7 + i] for i in _COV6_SLOTS]).reshape(3, 3)
    return CdrPlanarOdometry(header, child,
                             np.array([d[0], d[1], quaternion_to_yaw(d[3], d[4], d[5], d[6])]),
                             cov, d[43], d[48])


def decode_header(data: bytes) -> CdrHeader:
    """The std_msgs/Header that starts a CDR message."""
    _check_encapsulation(data)
    return _header(data)[0]


def doubles_after_header(data: bytes, count: int, strings: int = 0,
                         skip: int = 0) -> tuple[float, ...]:
    """``count`` float64 after the header, ``strings`` more strings and ``skip`` float64.

    E.g. nav_msgs/Odometry: ``strings=1`` (child_frame_id), pose position at ``skip=0``,
    twist.linear.x at ``skip=7 + 36``; geometry_msgs/Vector3Stamped: ``strings=0``.
    """
    _check_encapsulation(data)
    _, pos = _header(data)
    try:
        for _ in range(strings):
            _, pos = _string(data, pos)
        pos += -(pos - _BODY) % 8 + 8 * skip
        return struct.unpack_from(f"<{count}d", data, pos)
    except (struct.error, UnicodeDecodeError) as exc:
        raise CdrError(f"no {count} doubles after the header at +{skip}: {exc}") from None


def decode_tf_message(data: bytes) -> list[StampedTransform]:
    """tf2_msgs/TFMessage from CDR bytes → planar transforms (z, roll, pitch dropped)."""
    _check_encapsulation(data)
    try:
        n, pos = _length(data, _BODY)
        if 4 * n > len(data):
            raise CdrError(f"{n} transforms in {len(data)} bytes")
        out = []
        for _ in range(n):
            pos += -(pos - _BODY) % 4
            sec, nsec = _STAMP.unpack_from(data, pos)
            parent, pos = _string(data, pos + 8)
            child, pos = _string(data, pos)
            pos += -(pos - _BODY) % 8
            x, y, _z, qx, qy, qz, qw = _F64x7.unpack_from(data, pos)
            pos += _F64x7.size
            out.append(StampedTransform(sec * 1_000_000_000 + nsec, parent, child,
                                        (x, y, quaternion_to_yaw(qx, qy, qz, qw))))
    except (struct.error, UnicodeDecodeError) as exc:
        raise CdrError(f"bad TFMessage: {exc}") from None
    return out
