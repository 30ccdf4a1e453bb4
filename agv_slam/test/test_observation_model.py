"""The observation model (Eq. 8): hand values, Jacobians against finite differences, the
inverse, and what is observable."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agv_slam.observation_model import (
    MIN_RANGE_M,
    detections_to_map,
    laser_in_map,
    predict_range_bearing,
    range_bearing_from_points,
    valid_detections,
)

MOUNT = (0.3, 0.05, 0.1)  # laser 30 cm ahead, 5 cm left, yawed 0.1 rad
POSE = np.array([1.0, -2.0, 0.7])
LANDMARKS = np.array([[3.0, 1.0], [-1.0, -4.0], [1.2, -1.8], [6.0, -2.0]])


def test_a_landmark_straight_ahead_of_an_unmounted_laser_is_at_its_distance_and_bearing_zero(
        ) -> None:
    zhat, HR, HL = predict_range_bearing(np.array([0.0, 0.0, 0.0]), np.array([[2.0, 0.0]]),
                                         (0.0, 0.0, 0.0))
    assert zhat[0] == pytest.approx([2.0, 0.0])
    # hand-derived: ∂r/∂L = (1, 0), ∂b/∂L = (0, 1/r); ∂b/∂θ = −1; ∂r/∂X = −1
    assert HL[0] == pytest.approx(np.array([[1.0, 0.0], [0.0, 0.5]]))
    assert HR[0] == pytest.approx(np.array([[-1.0, 0.0, 0.0], [0.0, -0.5, -1.0]]))


def test_the_laser_position_is_the_mount_rotated_by_the_heading() -> None:
    sx, sy, dsx, dsy, yaw = laser_in_map(POSE, MOUNT)
    c, s = math.cos(POSE[2]), math.sin(POSE[2])
    assert (sx, sy) == pytest.approx((1.0 + 0.3 * c - 0.05 * s, -2.0 + 0.3 * s + 0.05 * c))
    assert (dsx, dsy) == pytest.approx((-(0.3 * s + 0.05 * c), 0.3 * c - 0.05 * s))
    assert yaw == pytest.approx(0.8)


def test_jacobians_match_central_finite_differences() -> None:
    zhat, HR, HL = predict_range_bearing(POSE, LANDMARKS, MOUNT)
    eps = 1e-6
    for k in range(3):
        d = np.zeros(3)
        d[k] = eps
        zp = predict_range_bearing(POSE + d, LANDMARKS, MOUNT)[0]
        zm = predict_range_bearing(POSE - d, LANDMARKS, MOUNT)[0]
        fd = (zp - zm) / (2 * eps)
        fd[:, 1] = (fd[:, 1] + math.pi / eps) % (2 * math.pi / eps) - math.pi / eps
        assert np.allclose(HR[:, :, k], fd, atol=1e-6)
    for k in range(2):
        d = np.zeros((LANDMARKS.shape[0], 2))
        d[:, k] = eps
        fd = (predict_range_bearing(POSE, LANDMARKS + d, MOUNT)[0]
              - predict_range_bearing(POSE, LANDMARKS - d, MOUNT)[0]) / (2 * eps)
        assert np.allclose(HL[:, :, k], fd, atol=1e-6)


def test_detections_to_map_inverts_the_model_and_points_give_range_bearing() -> None:
    zhat = predict_range_bearing(POSE, LANDMARKS, MOUNT)[0]
    assert np.allclose(detections_to_map(POSE, zhat, MOUNT), LANDMARKS, atol=1e-12)
    rb = range_bearing_from_points([[3.0, 4.0], [0.0, -2.0]])
    assert rb == pytest.approx(np.array([[5.0, math.atan2(4, 3)], [2.0, -math.pi / 2]]))


def test_a_landmark_at_the_laser_keeps_finite_jacobians_and_reports_its_true_range() -> None:
    sx, sy = laser_in_map(POSE, MOUNT)[:2]
    zhat, HR, HL = predict_range_bearing(POSE, np.array([[sx, sy + 1e-5]]), MOUNT)
    assert zhat[0, 0] == pytest.approx(1e-5) and zhat[0, 0] < MIN_RANGE_M
    assert np.all(np.isfinite(HR)) and np.all(np.isfinite(HL))
    assert np.max(np.abs(HL)) <= 1.0 / MIN_RANGE_M + 1e-9


def test_valid_detections_drop_non_finite_and_too_near_rows_and_wrap_bearings() -> None:
    z = np.array([[2.0, 3.5], [np.nan, 0.0], [5e-4, 0.1], [1.0, -0.2], [np.inf, 0.0]])
    zz, refused = valid_detections(z)
    assert refused == 3
    assert zz == pytest.approx(np.array([[2.0, 3.5 - 2 * math.pi], [1.0, -0.2]]))
    z_before = z.copy()
    zz[0, 0] = 99.0
    assert np.array_equal(z, z_before, equal_nan=True)  # a new array, the input untouched
