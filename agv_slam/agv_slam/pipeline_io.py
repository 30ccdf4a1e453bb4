"""What the SLAM pipeline hands out: estimates, counters, the map-publishing rule, the
frames of its inputs and outputs (no rclpy; ``ekf_slam`` and ``slam_offline`` share them).

Design notes: ``docs/design.md`` (agv_slam/agv_slam/slam_pipeline.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from agv_msgs_py.tf import StampedTransform, odometry_transforms
from agv_msgs_py.urdf import laser_link
from agv_slam.errors import AgvSlamError
from agv_slam.slam_config import SlamConfig

if TYPE_CHECKING:
    from agv_slam.map_maintenance import ObservationReport
    from agv_slam.slam_pipeline import SlamPipeline

FloatArray = npt.NDArray[np.float64]

#: Keys of the odometry scale factors (left radius, right radius, separation) in the
#: /slam/status values and in metrics.json; ``<key>_sigma`` is the standard deviation.
ODOMETRY_SCALE_KEYS = ("odometry_scale_left_radius", "odometry_scale_right_radius",
                       "odometry_scale_separation")

class FrameError(AgvSlamError, ValueError):
    """Detections in a frame the pipeline cannot place (not the laser, not base_link)."""


def detections_in_laser_frame(points: npt.ArrayLike, frame_id: str, config: SlamConfig
                              ) -> FloatArray:
    """(N, 2) detections in ``frame_id`` → laser frame (the frame policy of ``ekf_slam``).

    The laser frame (or any frame when ``robot.laser_frame`` is '') passes through;
    base_link points are moved by the inverse laser mount pose; anything else raises
    FrameError.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    robot = config.robot
    if not robot.laser_frame or frame_id == robot.laser_frame_id:
        return pts
    if frame_id == robot.base_frame:
        yaw = robot.laser_mount_yaw_rad
        c, s = math.cos(yaw), math.sin(yaw)
        d = pts - (robot.laser_mount_x_m, robot.laser_mount_y_m)
        return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])
    raise FrameError(f"landmarks in frame '{frame_id}', expected '{robot.laser_frame_id}' or "
                     f"'{robot.base_frame}' (set robot.laser_frame, '' accepts any)")


def laser_mount_transform(config: SlamConfig, stamp_ns: int = 0) -> StampedTransform:
    """``base_link → laser`` of the ``laser_mount_*`` parameters (the /tf_static edge)."""
    robot = config.robot
    return StampedTransform(int(stamp_ns), robot.base_frame, laser_link(robot),
                            robot.laser_mount_pose)


def estimate_transforms(est: PoseEstimate, config: SlamConfig) -> list[StampedTransform]:
    """/tf of an estimate: ``map → odom`` (future-dated by ``transform_tolerance_s``) and
    ``odom → base_link`` (:func:`agv_msgs_py.tf.odometry_transforms`)."""
    robot = config.robot
    return odometry_transforms(est.stamp_ns, est.pose, est.odom_pose,
                               round(config.timing.transform_tolerance_s * 1e9), robot.map_frame,
                               robot.odom_frame, robot.base_frame)


@dataclass(frozen=True)
class PoseEstimate:
    """Robot estimate at a wheel-state stamp."""

    stamp_ns: int
    pose: FloatArray  # (X [m], Y [m], θ [rad]) in map
    covariance: FloatArray  # 3×3 over (X, Y, θ)
    linear_velocity: float  # [m/s]
    angular_velocity: float  # [rad/s]
    #: Dead reckoning at the same stamp: base_link in odom (the pose at the first wheel
    #: state, or after a reset, is the odom origin) [m, m, rad].
    odom_pose: FloatArray = field(default_factory=lambda: np.zeros(3))


@dataclass
class PipelineStats:
    """Counters of everything the timing policy did (reported by node and offline tool)."""

    wheel_states: int = 0
    detections: int = 0
    detections_applied: int = 0
    observations_updated: int = 0
    landmarks_initialized: int = 0
    late_detections: int = 0
    late_wheel_states: int = 0
    duplicate_stamps: int = 0
    encoder_resyncs: int = 0
    resets: int = 0
    nonfinite: int = 0
    gap_substeps: int = 0
    ambiguous: int = 0
    rejected: int = 0  # outliers near a landmark (jointly incompatible, re-checked gate)
    landmarks_deleted: int = 0  # retired: existence evidence below the threshold
    landmarks_merged: int = 0  # converged onto another landmark
    errors: int = 0
    dropped_pending: int = 0
    estimates_held: int = 0  # wheel-state estimates that waited for an expected detection
    held_superseded: int = 0  # ... of which the next wheel state came first (not published)
    lost_declared: int = 0  # mapping filters declared lost (starved): a relocalization began
    recoveries: int = 0  # lost mapping filters re-seated by relocalizing on their own map
    revised: int = 0  # pairings taken back (estimator smoother: post-fit residual off the gate)

    def count_report(self, rep: ObservationReport) -> None:
        """Add an applied detection's :class:`ObservationReport` to the counters."""
        self.detections_applied += 1
        self.observations_updated += len(rep.updated)
        self.landmarks_initialized += len(rep.initialized)
        self.ambiguous += rep.ambiguous
        self.rejected += rep.rejected
        self.landmarks_deleted += rep.deleted
        self.landmarks_merged += rep.merged
        self.revised += rep.revised


class MapPublishGate:
    """When to publish the landmark map: on change, at most every ``period_s`` of stamps.

    A new (or reset) landmark set is published at once. Stamp-based, so the node and
    ``slam_offline`` publish the same map messages.
    """

    def __init__(self, period_s: float) -> None:
        self.period_ns = round(period_s * 1e9)
        self._version = -1
        self._n = -1
        self._stamp = 0

    def due(self, pipe: SlamPipeline) -> bool:
        """True (and remembered as published) if ``pipe``'s map should be published now."""
        if pipe.map_version == self._version:
            return False
        n, t = pipe.ekf.n_landmarks, pipe.map_stamp_ns
        if n == self._n and self._stamp <= t < self._stamp + self.period_ns:
            return False
        self._version, self._n, self._stamp = pipe.map_version, n, t
        return True
