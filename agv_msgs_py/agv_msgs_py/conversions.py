"""Message ↔ numpy conversions: the only place that knows message layouts.

Nodes call these functions and never index into a message's arrays themselves.
Arrays are float64 unless stated; angles in radians, lengths in metres, stamps as
``builtin_interfaces/Time`` ↔ int nanoseconds or float seconds.
"""

from __future__ import annotations

import array
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import (
    Point,
    Pose,
    PoseArray,
    PoseStamped,
    TransformStamped,
    Twist,
    TwistStamped,
    Vector3Stamped,
)
from nav_msgs.msg import Odometry, Path
from sensor_msgs.msg import JointState, LaserScan, PointCloud2, PointField
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from agv_interfaces.action import FollowPath
from agv_msgs_py.cdr import (
    CdrHeader,
    CdrJointState,
    CdrLaserScan,
    CdrPlanarOdometry,
    CdrPoseArray,
)
from agv_msgs_py.diagnostics import TaskStatus
from agv_msgs_py.errors import AgvMsgsError
from agv_msgs_py.geometry import covariance_ellipse, quaternion_to_yaw, yaw_to_quaternion
from agv_msgs_py.tf import StampedTransform
from agv_msgs_py.urdf import Transform3D

try:  # a ROS install's, or the one `make build` generates from third_party/tf2_msgs
    from tf2_msgs.msg import TFMessage
except ImportError:  # no tf2_msgs: nothing can be published on /tf (bags still get it)
    TFMessage = None

FloatArray = npt.NDArray[np.float64]

#: Indices of (x, y, yaw) in the 6×6 (x, y, z, roll, pitch, yaw) covariance.
_POSE2D_IDX = (0, 1, 5)


class ConversionError(AgvMsgsError, ValueError):
    """A message cannot be converted (missing joint, inconsistent arrays …)."""


# --- time --------------------------------------------------------------------------
def stamp_to_ns(stamp: Time | CdrHeader) -> int:
    """``builtin_interfaces/Time`` (or a header read from CDR) → int nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def stamp_to_sec(stamp: Time) -> float:
    """``builtin_interfaces/Time`` → float seconds."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    """Int nanoseconds → ``builtin_interfaces/Time`` (negative clamps to 0)."""
    ns = max(int(ns), 0)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def sec_to_stamp(t: float) -> Time:
    """Float seconds → ``builtin_interfaces/Time``."""
    return ns_to_stamp(int(round(t * 1e9)))


def make_header(stamp: Time | int, frame_id: str) -> Header:
    """Header from a Time or int nanoseconds."""
    if isinstance(stamp, int):
        stamp = ns_to_stamp(stamp)
    return Header(stamp=stamp, frame_id=frame_id)


def cdr_header(header: Header) -> CdrHeader:
    """std_msgs/Header → :class:`~agv_msgs_py.cdr.CdrHeader` (stamp verbatim)."""
    return CdrHeader(int(header.stamp.sec), int(header.stamp.nanosec), header.frame_id)


# --- poses ---------------------------------------------------------------------------
def pose2d_to_pose(x: float, y: float, yaw: float) -> Pose:
    """Planar pose → ``geometry_msgs/Pose`` (z = 0)."""
    p = Pose()
    p.position.x, p.position.y, p.position.z = float(x), float(y), 0.0
    qx, qy, qz, qw = yaw_to_quaternion(float(yaw))
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = qx, qy, qz, qw
    return p


def pose_to_pose2d(pose: Pose) -> FloatArray:
    """``geometry_msgs/Pose`` → array (x, y, yaw)."""
    q = pose.orientation
    return np.array([pose.position.x, pose.position.y, quaternion_to_yaw(q.x, q.y, q.z, q.w)])


def make_pose_stamped(stamp: Time | int, frame_id: str, pose2d: npt.ArrayLike) -> PoseStamped:
    """PoseStamped from (x, y, yaw)."""
    x, y, yaw = np.asarray(pose2d, dtype=float)
    return PoseStamped(header=make_header(stamp, frame_id), pose=pose2d_to_pose(x, y, yaw))


def covariance3_to_6x6(cov3: npt.ArrayLike, unused_variance: float = 0.0) -> list[float]:
    """3×3 (x, y, yaw) covariance → row-major 6×6 list (z, roll, pitch get ``unused_variance``)."""
    c3 = np.asarray(cov3, dtype=float).reshape(3, 3)
    c6 = np.zeros((6, 6))
    for i in (2, 3, 4):
        c6[i, i] = unused_variance
    idx = np.array(_POSE2D_IDX)
    c6[np.ix_(idx, idx)] = c3
    return c6.reshape(-1).tolist()


def covariance6x6_to_3(cov36: Sequence[float] | npt.ArrayLike) -> FloatArray:
    """Row-major 6×6 covariance → 3×3 (x, y, yaw) block."""
    c6 = np.asarray(cov36, dtype=float).reshape(6, 6)
    idx = np.array(_POSE2D_IDX)
    return c6[np.ix_(idx, idx)].copy()


def make_odometry(
    stamp: Time | int,
    frame_id: str,
    child_frame_id: str,
    pose2d: npt.ArrayLike,
    cov3: npt.ArrayLike | None = None,
    linear_velocity: float = 0.0,
    angular_velocity: float = 0.0,
    twist_cov2: npt.ArrayLike | None = None,
) -> Odometry:
    """Planar Odometry: pose (x, y, yaw) + 3×3 covariance, twist (v [m/s], ω [rad/s]).

    ``twist_cov2`` is the 2×2 covariance of (v, ω), placed at (vx, vx), (vx, wz) …
    """
    x, y, yaw = np.asarray(pose2d, dtype=float)
    msg = Odometry(header=make_header(stamp, frame_id), child_frame_id=child_frame_id)
    msg.pose.pose = pose2d_to_pose(x, y, yaw)
    if cov3 is not None:
        msg.pose.covariance = covariance3_to_6x6(cov3)
    msg.twist.twist.linear.x = float(linear_velocity)
    msg.twist.twist.angular.z = float(angular_velocity)
    if twist_cov2 is not None:
        t2 = np.asarray(twist_cov2, dtype=float).reshape(2, 2)
        t6 = np.zeros((6, 6))
        t6[np.ix_([0, 5], [0, 5])] = t2
        msg.twist.covariance = t6.reshape(-1).tolist()
    return msg


@dataclass(frozen=True)
class PlanarOdometry:
    """Planar view of an Odometry message."""

    stamp_ns: int
    pose: FloatArray  # (x [m], y [m], yaw [rad])
    covariance: FloatArray  # 3×3 over (x, y, yaw)
    linear_velocity: float  # [m/s]
    angular_velocity: float  # [rad/s]


def odometry_to_planar(msg: Odometry) -> PlanarOdometry:
    """Odometry → :class:`PlanarOdometry` (pose, 3×3 covariance, v, ω)."""
    return PlanarOdometry(
        stamp_ns=stamp_to_ns(msg.header.stamp),
        pose=pose_to_pose2d(msg.pose.pose),
        covariance=covariance6x6_to_3(msg.pose.covariance),
        linear_velocity=float(msg.twist.twist.linear.x),
        angular_velocity=float(msg.twist.twist.angular.z),
    )


def cdr_planar_odometry(msg: Odometry) -> CdrPlanarOdometry:
    """Odometry → what ``agv_msgs_py.cdr.decode_planar_odometry`` reads from its bytes (the
    rclpy fallback of a raw /slam/odom subscription)."""
    planar = odometry_to_planar(msg)
    return CdrPlanarOdometry(cdr_header(msg.header), msg.child_frame_id, planar.pose,
                             planar.covariance, planar.linear_velocity, planar.angular_velocity)


def make_path(stamp: Time | int, frame_id: str, poses2d: npt.ArrayLike,
              stamps_ns: Sequence[int] | None = None) -> Path:
    """nav_msgs/Path from an (N, 3) array of (x, y, yaw)."""
    arr = np.asarray(poses2d, dtype=float).reshape(-1, 3)
    header = make_header(stamp, frame_id)
    path = Path(header=header)
    path.poses = [
        make_pose_stamped(header.stamp if stamps_ns is None else int(stamps_ns[i]), frame_id, p)
        for i, p in enumerate(arr)
    ]
    return path


def path_from_poses(stamp: Time | int, frame_id: str, poses: Sequence[PoseStamped]) -> Path:
    """nav_msgs/Path from already-built PoseStamped messages (no per-pose rebuild).

    A publisher of a long planar path encodes it from arrays instead
    (``agv_msgs_py.cdr.encode_path``, byte-identical to this message's serialization).
    """
    path = Path(header=make_header(stamp, frame_id))
    path.poses = list(poses)
    return path


def path_to_array(msg: Path) -> FloatArray:
    """nav_msgs/Path → (N, 3) array of (x, y, yaw)."""
    if not msg.poses:
        return np.zeros((0, 3))
    return np.array([pose_to_pose2d(p.pose) for p in msg.poses])


# --- transforms ------------------------------------------------------------------------
def make_transform_stamped(t: StampedTransform) -> TransformStamped:
    """geometry_msgs/TransformStamped of a planar transform (z = 0, rotation about z)."""
    msg = TransformStamped(header=make_header(int(t.stamp_ns), t.parent), child_frame_id=t.child)
    x, y, yaw = t.pose
    msg.transform.translation.x, msg.transform.translation.y = float(x), float(y)
    r = msg.transform.rotation
    r.x, r.y, r.z, r.w = yaw_to_quaternion(float(yaw))
    return msg


# --- follow_path action (agv_interfaces/action/FollowPath) ---------------------------
def make_follow_path_goal(path: Path, cruise_speed_m_s: float = 0.0) -> FollowPath.Goal:
    """A ``follow_path`` goal: ``path`` at ``cruise_speed_m_s`` [m/s] (0: the tracker's)."""
    return FollowPath.Goal(path=path, cruise_speed_m_s=float(cruise_speed_m_s))


def make_follow_path_feedback(distance_remaining_m: float, distance_to_goal_m: float,
                              tracking_error: Sequence[float], state: str,
                              cause: str) -> FollowPath.Feedback:
    """``FollowPath.Feedback``: distances [m], (e1 [m], e2 [m], e3 [rad]), tracker state."""
    fb = FollowPath.Feedback(distance_remaining_m=float(distance_remaining_m),
                             distance_to_goal_m=float(distance_to_goal_m),
                             state=state, cause=cause)
    fb.tracking_error.x, fb.tracking_error.y, fb.tracking_error.z = (
        float(v) for v in tracking_error[:3])
    return fb


def make_follow_path_result(code: int, reason: str,
                            distance_to_goal_m: float) -> FollowPath.Result:
    """``FollowPath.Result``: ``code`` one of its constants (REACHED, CANCELED, ...)."""
    return FollowPath.Result(code=int(code), reason=reason,
                             distance_to_goal_m=float(distance_to_goal_m))


def make_transform_stamped_3d(stamp: Time | int, t: Transform3D) -> TransformStamped:
    """geometry_msgs/TransformStamped of a URDF joint's transform (:mod:`agv_msgs_py.urdf`)."""
    msg = TransformStamped(header=make_header(stamp, t.parent), child_frame_id=t.child)
    tr, r = msg.transform.translation, msg.transform.rotation
    tr.x, tr.y, tr.z = (float(v) for v in t.translation)
    r.x, r.y, r.z, r.w = (float(v) for v in t.rotation)
    return msg


def make_tf_message_3d(stamp: Time | int, transforms: Sequence[Transform3D]):  # type: ignore[no-untyped-def]
    """tf2_msgs/TFMessage of URDF joint transforms, all at ``stamp``."""
    return _tf_message([make_transform_stamped_3d(stamp, t) for t in transforms])


def transform_stamped_to_planar(msg: TransformStamped) -> StampedTransform:
    """geometry_msgs/TransformStamped → planar :class:`StampedTransform` (x, y, yaw; z,
    roll and pitch are dropped)."""
    tr, q = msg.transform.translation, msg.transform.rotation
    return StampedTransform(stamp_to_ns(msg.header.stamp), msg.header.frame_id,
                            msg.child_frame_id,
                            (float(tr.x), float(tr.y), quaternion_to_yaw(q.x, q.y, q.z, q.w)))


def tf_message_available() -> bool:
    """Whether tf2_msgs/TFMessage can be built here (tf2_msgs importable)."""
    return TFMessage is not None


def _tf_message(transforms: list[TransformStamped]):  # type: ignore[no-untyped-def]
    """tf2_msgs/TFMessage of ``transforms``; ConversionError without tf2_msgs."""
    if TFMessage is None:
        raise ConversionError("tf2_msgs is not importable: source a ROS install or run "
                              "`make build` (it generates third_party/tf2_msgs)")
    return TFMessage(transforms=transforms)


def make_tf_message(transforms: Sequence[StampedTransform]):  # type: ignore[no-untyped-def]
    """tf2_msgs/TFMessage of planar transforms; ConversionError without tf2_msgs."""
    return _tf_message([make_transform_stamped(t) for t in transforms])


def tf_message_to_planar(msg) -> list[StampedTransform]:  # type: ignore[no-untyped-def]
    """tf2_msgs/TFMessage → its transforms as :class:`StampedTransform`."""
    return [transform_stamped_to_planar(t) for t in msg.transforms]


# --- velocity commands -----------------------------------------------------------------
def make_twist(linear_velocity: float, angular_velocity: float) -> Twist:
    """Twist with linear.x = v [m/s], angular.z = ω [rad/s]."""
    t = Twist()
    t.linear.x = float(linear_velocity)
    t.angular.z = float(angular_velocity)
    return t


def make_twist_stamped(stamp: Time | int, frame_id: str, linear_velocity: float,
                       angular_velocity: float) -> TwistStamped:
    """TwistStamped (as Jazzy's diff_drive_controller takes it)."""
    return TwistStamped(header=make_header(stamp, frame_id),
                        twist=make_twist(linear_velocity, angular_velocity))


def twist_to_unicycle(msg: Twist | TwistStamped) -> tuple[float, float]:
    """Twist or TwistStamped → (v [m/s], ω [rad/s]); other components are ignored."""
    t = msg.twist if isinstance(msg, TwistStamped) else msg
    return float(t.linear.x), float(t.angular.z)


def make_vector3_stamped(stamp: Time | int, frame_id: str, xyz: npt.ArrayLike) -> Vector3Stamped:
    """Vector3Stamped from three floats (used for /tracking_error: e1, e2, e3)."""
    x, y, z = np.asarray(xyz, dtype=float)
    m = Vector3Stamped(header=make_header(stamp, frame_id))
    m.vector.x, m.vector.y, m.vector.z = float(x), float(y), float(z)
    return m


# --- laser scans -----------------------------------------------------------------------
def scan_ranges(msg: LaserScan) -> npt.NDArray[np.float32]:
    """Zero-copy float32 view of ``msg.ranges`` (rclpy stores it as ``array.array('f')``).

    The view shares memory with the message: do not modify it.
    """
    r = msg.ranges
    if isinstance(r, array.array):
        return np.frombuffer(r, dtype=np.float32)
    return np.asarray(r, dtype=np.float32)


def cdr_laser_scan(msg: LaserScan) -> CdrLaserScan:
    """LaserScan → what ``agv_msgs_py.cdr.decode_laser_scan`` reads from its bytes (the
    rclpy fallback of a raw /scan subscription; ranges stay a view of the message's)."""
    return CdrLaserScan(cdr_header(msg.header), float(msg.angle_min), float(msg.angle_max),
                        float(msg.angle_increment), float(msg.time_increment),
                        float(msg.scan_time), float(msg.range_min), float(msg.range_max),
                        scan_ranges(msg), np.asarray(msg.intensities, dtype=np.float32))


def scan_angles(msg: LaserScan) -> FloatArray:
    """Beam angles [rad] in the scan frame: angle_min + i · angle_increment."""
    n = len(msg.ranges)
    return msg.angle_min + msg.angle_increment * np.arange(n, dtype=np.float64)


def expected_beam_count(angle_min: float, angle_max: float, angle_increment: float) -> int:
    """Number of beams a scan with these angles should carry (inclusive ends)."""
    if not (angle_increment > 0.0) or not math.isfinite(angle_increment):
        raise ConversionError(f"angle_increment must be finite and > 0, got {angle_increment}")
    return int(round((angle_max - angle_min) / angle_increment)) + 1


def float32_array(values: npt.ArrayLike) -> array.array:
    """numpy → ``array.array('f')`` with one memcpy (no Python list)."""
    out = array.array("f")
    out.frombytes(np.ascontiguousarray(values, dtype=np.float32).tobytes())
    return out


def float64_array(values: npt.ArrayLike) -> array.array:
    """numpy → ``array.array('d')`` with one memcpy (no Python list)."""
    out = array.array("d")
    out.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
    return out


def make_scan(
    stamp: Time | int,
    frame_id: str,
    ranges: npt.ArrayLike,
    angle_min: float,
    angle_increment: float,
    range_min: float,
    range_max: float,
    scan_time: float = 0.0,
    time_increment: float = 0.0,
) -> LaserScan:
    """LaserScan from a numpy range array (+inf = no return, REP 117)."""
    r = np.asarray(ranges)
    msg = LaserScan(header=make_header(stamp, frame_id))
    msg.angle_min = float(angle_min)
    msg.angle_increment = float(angle_increment)
    msg.angle_max = float(angle_min + angle_increment * (r.size - 1))
    msg.range_min = float(range_min)
    msg.range_max = float(range_max)
    msg.scan_time = float(scan_time)
    msg.time_increment = float(time_increment)
    msg.ranges = float32_array(r)
    return msg


# --- joint states ----------------------------------------------------------------------
@dataclass(frozen=True)
class WheelState:
    """Left/right wheel angles [rad] and rates [rad/s] (rates NaN if absent)."""

    stamp_ns: int
    left_position: float
    right_position: float
    left_velocity: float
    right_velocity: float


def wheel_state_from(stamp_ns: int, names: Sequence[str],
                     positions: Sequence[float] | FloatArray,
                     velocities: Sequence[float] | FloatArray, left_joint: str,
                     right_joint: str) -> WheelState:
    """Pick the two wheel joints out of a JointState's arrays by name.

    Raises :class:`ConversionError` when a joint is missing or the position array
    is shorter than the names. Rates are NaN when ``velocities`` does not cover them.
    """
    names = list(names)
    try:
        il, ir = names.index(left_joint), names.index(right_joint)
    except ValueError:
        raise ConversionError(
            f"joint_states lacks '{left_joint}' or '{right_joint}' (has {names})") from None
    if len(positions) < len(names) or max(il, ir) >= len(positions):
        raise ConversionError(
            f"joint_states has {len(names)} names but {len(positions)} positions")
    has_vel = len(velocities) > max(il, ir)
    return WheelState(
        stamp_ns=int(stamp_ns),
        left_position=float(positions[il]),
        right_position=float(positions[ir]),
        left_velocity=float(velocities[il]) if has_vel else math.nan,
        right_velocity=float(velocities[ir]) if has_vel else math.nan,
    )


def wheel_state(msg: JointState, left_joint: str, right_joint: str) -> WheelState:
    """:func:`wheel_state_from` on a JointState message (``ekf_slam`` and ``slam_offline``)."""
    return wheel_state_from(stamp_to_ns(msg.header.stamp), msg.name, msg.position,
                            msg.velocity, left_joint, right_joint)


def cdr_joint_state(msg: JointState) -> CdrJointState:
    """JointState → what ``agv_msgs_py.cdr.decode_joint_state`` reads from its bytes (the
    rclpy fallback of a raw /joint_states subscription)."""
    return CdrJointState(cdr_header(msg.header), list(msg.name),
                         np.asarray(msg.position, dtype=float),
                         np.asarray(msg.velocity, dtype=float),
                         np.asarray(msg.effort, dtype=float))


def make_joint_state(stamp: Time | int, names: Sequence[str], positions: npt.ArrayLike,
                     velocities: npt.ArrayLike | None = None) -> JointState:
    """JointState (frame_id empty, as joint_state_broadcaster publishes)."""
    msg = JointState(header=make_header(stamp, ""))
    msg.name = list(names)
    msg.position = float64_array(positions)
    if velocities is not None:
        msg.velocity = float64_array(velocities)
    return msg


# --- landmarks -------------------------------------------------------------------------
def make_landmark_array(header: Header, points_xy: npt.ArrayLike) -> PoseArray:
    """PoseArray of landmark centres (identity orientation) with the given header.

    Convention: detections on /landmarks carry the scan's header (laser frame,
    scan stamp); one pose per rod, position = rod centre in that frame.
    """
    pts = np.asarray(points_xy, dtype=float).reshape(-1, 2)
    msg = PoseArray(header=header)
    poses = []
    for x, y in pts:
        p = Pose()
        p.position.x, p.position.y = float(x), float(y)
        p.orientation.w = 1.0
        poses.append(p)
    msg.poses = poses
    return msg


def landmark_array_to_points(msg: PoseArray) -> FloatArray:
    """PoseArray → (N, 2) array of landmark positions in ``msg.header.frame_id``."""
    if not msg.poses:
        return np.zeros((0, 2))
    return np.array([[p.position.x, p.position.y] for p in msg.poses], dtype=float)


def cdr_pose_array(msg: PoseArray) -> CdrPoseArray:
    """PoseArray → what ``agv_msgs_py.cdr.decode_pose_array`` reads from its bytes (the
    rclpy fallback of a raw /landmarks subscription): (N, 7) x y z qx qy qz qw."""
    poses = np.array([[p.position.x, p.position.y, p.position.z, p.orientation.x,
                       p.orientation.y, p.orientation.z, p.orientation.w] for p in msg.poses],
                     dtype=float).reshape(-1, 7)
    return CdrPoseArray(cdr_header(msg.header), poses)


#: Point fields of a landmark shape cloud (/landmarks/shape), one point per /landmarks
#: pose, in its order: the rod centre in the scan frame (x, y; z = 0), the diameter
#: estimate, its standard deviation and the hard bounds from the beams [m] (float32;
#: sigma and max are +inf when unbounded), the number of beams on the rod (uint32).
LANDMARK_SHAPE_FIELDS: tuple[tuple[str, str], ...] = (
    ("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("diameter", "<f4"), ("diameter_sigma", "<f4"),
    ("diameter_min", "<f4"), ("diameter_max", "<f4"), ("beams", "<u4"))
_POINT_FIELD_TYPES = {"<f4": PointField.FLOAT32, "<u4": PointField.UINT32}
_SHAPE_DTYPE = np.dtype(list(LANDMARK_SHAPE_FIELDS))


@dataclass(frozen=True)
class LandmarkShapes:
    """The arrays of a landmark shape cloud (see :data:`LANDMARK_SHAPE_FIELDS`)."""

    points: FloatArray  # (N, 2) rod centres [m]
    diameter_m: FloatArray  # (N,)
    diameter_sigma_m: FloatArray  # (N,)
    diameter_min_m: FloatArray  # (N,)
    diameter_max_m: FloatArray  # (N,)
    beams: npt.NDArray[np.int64]  # (N,)


def landmark_shape_records(shapes: LandmarkShapes) -> np.ndarray:
    """The points of a landmark shape cloud: one record of :data:`LANDMARK_SHAPE_FIELDS` per
    rod (z = 0). ``agv_msgs_py.cdr.encode_point_cloud`` of them is the bytes of
    :func:`make_landmark_shape_cloud`."""
    pts = np.asarray(shapes.points, dtype=float).reshape(-1, 2)
    data = np.zeros(pts.shape[0], dtype=_SHAPE_DTYPE)
    data["x"], data["y"] = pts[:, 0], pts[:, 1]
    data["diameter"] = shapes.diameter_m
    data["diameter_sigma"] = shapes.diameter_sigma_m
    data["diameter_min"] = shapes.diameter_min_m
    data["diameter_max"] = shapes.diameter_max_m
    data["beams"] = shapes.beams
    return data


def make_landmark_shape_cloud(header: Header, shapes: LandmarkShapes) -> PointCloud2:
    """PointCloud2 (height 1, little-endian, fields :data:`LANDMARK_SHAPE_FIELDS`)."""
    data = landmark_shape_records(shapes)
    msg = PointCloud2(header=header, height=1, width=int(data.shape[0]), is_bigendian=False,
                      point_step=_SHAPE_DTYPE.itemsize, is_dense=True)
    msg.row_step = msg.point_step * msg.width
    msg.fields = [PointField(name=name, offset=_SHAPE_DTYPE.fields[name][1],
                             datatype=_POINT_FIELD_TYPES[fmt], count=1)
                  for name, fmt in LANDMARK_SHAPE_FIELDS]
    msg.data = data.tobytes()
    return msg


def landmark_shapes_from_cloud(msg: PointCloud2) -> LandmarkShapes:
    """A landmark shape cloud → its arrays; :class:`ConversionError` when a field is
    missing or of another type, the cloud is big-endian or its data is short."""
    fields = {f.name: f for f in msg.fields}
    names, formats, offsets = [], [], []
    for name, fmt in LANDMARK_SHAPE_FIELDS:
        f = fields.get(name)
        if f is None or f.datatype != _POINT_FIELD_TYPES[fmt] or f.count != 1:
            raise ConversionError(f"landmark shape cloud: no {fmt} field '{name}'")
        names.append(name)
        formats.append(fmt)
        offsets.append(f.offset)
    n = int(msg.width) * int(msg.height)
    if msg.is_bigendian or len(msg.data) < n * int(msg.point_step):
        raise ConversionError("landmark shape cloud: big-endian or shorter data than "
                              f"{n} points of {msg.point_step} bytes")
    dt = np.dtype({"names": names, "formats": formats, "offsets": offsets,
                   "itemsize": int(msg.point_step)})
    a = np.frombuffer(bytes(msg.data), dtype=dt, count=n)
    return LandmarkShapes(np.column_stack([a["x"], a["y"]]).astype(float),
                          a["diameter"].astype(float), a["diameter_sigma"].astype(float),
                          a["diameter_min"].astype(float), a["diameter_max"].astype(float),
                          a["beams"].astype(np.int64))


# --- visualization ---------------------------------------------------------------------
def _color(r: float, g: float, b: float, a: float = 1.0) -> ColorRGBA:
    return ColorRGBA(r=float(r), g=float(g), b=float(b), a=float(a))


def make_landmark_markers(
    stamp: Time | int,
    frame_id: str,
    points_xy: npt.ArrayLike,
    covariances: npt.ArrayLike | None = None,
    n_sigma: float = 2.0,
    namespace: str = "landmarks",
    rod_diameter_m: float = 0.05,
) -> MarkerArray:
    """MarkerArray: a cylinder per landmark and (with covariances) its n-σ ellipse.

    Starts with a DELETEALL marker so landmarks that vanished disappear in RViz/Foxglove.
    """
    pts = np.asarray(points_xy, dtype=float).reshape(-1, 2)
    header = make_header(stamp, frame_id)
    out = MarkerArray()
    clear = Marker(header=header, ns=namespace, action=Marker.DELETEALL)
    markers = [clear]
    covs = None if covariances is None else np.asarray(covariances, dtype=float).reshape(-1, 2, 2)
    for i, (x, y) in enumerate(pts):
        rod = Marker(header=header, ns=namespace, id=2 * i, type=Marker.CYLINDER, action=Marker.ADD)
        rod.pose = pose2d_to_pose(x, y, 0.0)
        rod.pose.position.z = 0.4
        rod.scale.x = rod.scale.y = float(rod_diameter_m)
        rod.scale.z = 0.8
        rod.color = _color(0.2, 0.4, 1.0)
        markers.append(rod)
        if covs is not None:
            a, b, ang = covariance_ellipse(covs[i], n_sigma)
            ell = Marker(header=header, ns=namespace + "_cov", id=2 * i + 1,
                         type=Marker.CYLINDER, action=Marker.ADD)
            ell.pose = pose2d_to_pose(x, y, ang)
            ell.scale.x = max(2.0 * a, 1e-3)
            ell.scale.y = max(2.0 * b, 1e-3)
            ell.scale.z = 0.01
            ell.color = _color(1.0, 0.6, 0.0, 0.5)
            markers.append(ell)
    out.markers = markers
    return out


def make_segment_marker(
    stamp: Time | int,
    frame_id: str,
    segments: npt.ArrayLike,
    namespace: str = "walls",
    marker_id: int = 0,
    width_m: float = 0.05,
    height_m: float = 0.0,
) -> Marker:
    """LINE_LIST marker of (M, 4) segments (x1, y1, x2, y2) [m], e.g. walls and boxes."""
    segs = np.asarray(segments, dtype=float).reshape(-1, 4)
    m = Marker(header=make_header(stamp, frame_id), ns=namespace, id=int(marker_id),
               type=Marker.LINE_LIST, action=Marker.ADD)
    m.pose.orientation.w = 1.0
    m.scale.x = float(width_m)
    m.color = _color(0.6, 0.6, 0.6)
    pts = []
    for x1, y1, x2, y2 in segs:
        for x, y in ((x1, y1), (x2, y2)):
            p = Point()
            p.x, p.y, p.z = float(x), float(y), float(height_m)
            pts.append(p)
    m.points = pts
    return m


def make_footprint_marker(stamp: Time | int, frame_id: str, length_m: float, width_m: float,
                          height_m: float, namespace: str = "footprint") -> Marker:
    """The AGV body as a translucent box centred on ``frame_id`` (base_link, on the axle),
    frame-locked so that viewers move it with the frame's TF."""
    m = Marker(header=make_header(stamp, frame_id), ns=namespace, id=0, type=Marker.CUBE,
               action=Marker.ADD, frame_locked=True)
    m.pose = pose2d_to_pose(0.0, 0.0, 0.0)
    m.pose.position.z = 0.5 * float(height_m)
    m.scale.x, m.scale.y, m.scale.z = float(length_m), float(width_m), float(height_m)
    m.color = _color(0.1, 0.7, 0.3, 0.4)
    return m


# --- health -------------------------------------------------------------------------------
def make_diagnostic_status(level: int, name: str, message: str, hardware_id: str = "",
                           values: dict[str, object] | None = None) -> DiagnosticStatus:
    """diagnostic_msgs/DiagnosticStatus (level 0 OK, 1 WARN, 2 ERROR, 3 STALE); values as text."""
    return DiagnosticStatus(level=bytes([int(level)]), name=name, message=message,
                            hardware_id=hardware_id,
                            values=[KeyValue(key=str(k), value=str(v))
                                    for k, v in (values or {}).items()])


def make_diagnostic_array(stamp_ns: int, statuses: Sequence[TaskStatus],
                          hardware_id: str) -> DiagnosticArray:
    """diagnostic_msgs/DiagnosticArray of a node's task statuses (one hardware_id)."""
    return DiagnosticArray(header=make_header(stamp_ns, ""), status=[
        make_diagnostic_status(int(st.level), st.name, st.message, hardware_id, st.values)
        for st in statuses])


def diagnostic_level(msg: DiagnosticStatus) -> int:
    """The level of a DiagnosticStatus as an int (rclpy holds the byte as bytes)."""
    level = msg.level
    return level[0] if isinstance(level, (bytes, bytearray)) else int(level)


def diagnostic_values(msg: DiagnosticStatus) -> dict[str, str]:
    """The key/value pairs of a DiagnosticStatus."""
    return {kv.key: kv.value for kv in msg.values}
