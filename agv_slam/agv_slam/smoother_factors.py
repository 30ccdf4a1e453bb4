"""The factors of ``estimator: smoother`` (:mod:`agv_slam.smoother`): the paper's models as
GTSAM factors, and the keys they connect.

Eq. (7) as a ``BetweenFactorPose2`` (the motion since the last key with the EKF's covariance
moved into gtsam's tangent space), a pose prior (the first key, or a re-seated robot), Eq.
(8) as a Huber-robust ``BearingRangeFactor2D`` (the laser mount composed into the
measurement), and landmark priors (a loaded map, a rebuilt graph, a removed landmark).
Design notes: ``docs/design.md`` (smoother.py: the smoothing back end).
"""

from __future__ import annotations

import gtsam
import numpy as np
import numpy.typing as npt

from agv_slam.motion_model import RobotBlock
from agv_slam.smoother_association import (
    between_covariance,
    block_cov,
    laser_to_body,
    tangent_to_map,
)

FloatArray = npt.NDArray[np.float64]

#: Huber threshold of the range-bearing factors in whitened units: 95 % efficiency on
#: Gaussian inliers (the textbook value), linear beyond (a wrong pairing pulls with a
#: bounded force until the re-check takes it back). MRCLAM: docs/design.md.
HUBER_K = 1.345


def pose_key(k: int) -> int:
    """The key of the k-th robot pose (one per detection set)."""
    return int(gtsam.symbol("x", k))


def landmark_key(i: int) -> int:
    """The key of landmark id ``i``."""
    return int(gtsam.symbol("l", i))


def between_factor(prev: int, key: int, rel: RobotBlock) -> gtsam.NonlinearFactor:
    """Eq. (7) from pose ``prev`` to ``key``: the motion ``rel`` integrated since ``prev``
    (pose and covariance in its frame) as a Gaussian between factor."""
    return gtsam.BetweenFactorPose2(prev, key, gtsam.Pose2(rel[0], rel[1], rel[2]),
                                    gtsam.noiseModel.Gaussian.Covariance(between_covariance(rel)))


def pose_prior(key: int, head: RobotBlock) -> gtsam.NonlinearFactor:
    """A prior on pose ``key`` at the robot block ``head`` (map coordinates), its
    covariance moved into the pose's tangent space."""
    G = tangent_to_map(float(head[2]))
    cov = G.T @ block_cov(head) @ G
    return gtsam.PriorFactorPose2(key, gtsam.Pose2(head[0], head[1], head[2]),
                                  gtsam.noiseModel.Gaussian.Covariance(
                                      0.5 * (cov + cov.T) + 1e-12 * np.eye(3)))


def bearing_range_factor(key: int, landmark: int, z: FloatArray,
                         mount: tuple[float, float, float], R: FloatArray
                         ) -> gtsam.NonlinearFactor:
    """Eq. (8): the laser's (range, bearing) ``z`` of landmark id ``landmark`` from pose
    ``key``, as a robust ``BearingRangeFactor2D`` on the robot pose (mount composed)."""
    zb, cov = laser_to_body(z.reshape(1, 2), mount, R)
    # gtsam's BearingRange error is (bearing, range): the covariance in that order
    noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(HUBER_K),
                                           gtsam.noiseModel.Gaussian.Covariance(
                                               cov[0][::-1, ::-1].copy()))
    return gtsam.BearingRangeFactor2D(key, landmark_key(landmark), gtsam.Rot2(float(zb[0, 1])),
                                      float(zb[0, 0]), noise)


def landmark_prior(landmark: int, xy: FloatArray, cov: FloatArray) -> gtsam.NonlinearFactor:
    """A Gaussian prior on landmark id ``landmark`` at ``xy`` with 2×2 ``cov``."""
    return gtsam.PriorFactorPoint2(landmark_key(landmark), gtsam.Point2(float(xy[0]),
                                                                        float(xy[1])),
                                   gtsam.noiseModel.Gaussian.Covariance(cov))
