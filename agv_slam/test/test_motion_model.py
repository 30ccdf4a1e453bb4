"""The motion model (Eq. 7): the robot block's prediction against the textbook EKF with
finite-difference Jacobians, and the calibrated block at unit scales."""

from __future__ import annotations

import numpy as np
import pytest

from agv_msgs_py.diff_drive import arc_terms
from agv_slam.motion_model import (
    CalibratedBlock,
    block_covariance,
    block_pose,
    predict_calibrated_block,
    predict_robot_block,
    wheel_increment_variance,
)

R_M, S_M = 0.1, 0.25  # wheel radius, half separation [m]
VAR, FLOOR = 2e-4, 1e-3  # wheel noise: variance per rad turned [rad], floor [rad]
P0 = np.array([[0.04, 0.01, 0.002], [0.01, 0.09, -0.003], [0.002, -0.003, 0.01]])
X0 = np.array([1.0, 2.0, 0.4])


def _block(x: np.ndarray, P: np.ndarray) -> tuple[float, ...]:
    return (*x.tolist(), P[0, 0], P[0, 1], P[0, 2], P[1, 1], P[1, 2], P[2, 2])


def _step(x: np.ndarray, d_r: float, d_l: float) -> np.ndarray:
    dx, dy, dth = arc_terms(float(x[2]), d_r, d_l, R_M, S_M)[:3]
    return x + np.array([dx, dy, dth])


@pytest.mark.parametrize(("d_r", "d_l"), [(0.3, 0.3), (0.4, 0.1), (-0.2, 0.2), (0.0, 0.05)])
def test_the_robot_block_is_the_textbook_prediction_with_finite_difference_jacobians(
        d_r: float, d_l: float) -> None:
    new, a02, a12 = predict_robot_block(_block(X0, P0), d_r, d_l, R_M, S_M, VAR, FLOOR)
    eps = 1e-7
    A = np.column_stack([(_step(X0 + e, d_r, d_l) - _step(X0 - e, d_r, d_l)) / (2 * eps)
                         for e in np.eye(3) * eps])
    W = np.column_stack([(_step(X0, d_r + eps, d_l) - _step(X0, d_r - eps, d_l)) / (2 * eps),
                         (_step(X0, d_r, d_l + eps) - _step(X0, d_r, d_l - eps)) / (2 * eps)])
    Q = np.diag([wheel_increment_variance(d_r, VAR, FLOOR),
                 wheel_increment_variance(d_l, VAR, FLOOR)])
    assert (a02, a12) == pytest.approx((A[0, 2], A[1, 2]), abs=1e-7)
    assert block_pose(new) == pytest.approx(_step(X0, d_r, d_l), abs=1e-12)
    P = block_covariance(new)
    assert np.allclose(P, A @ P0 @ A.T + W @ Q @ W.T, atol=1e-8)
    assert np.array_equal(P, P.T) and np.all(np.linalg.eigvalsh(P) > 0)


def test_the_wheel_noise_is_the_floor_at_rest_and_grows_with_the_angle_turned() -> None:
    assert wheel_increment_variance(0.0, VAR, FLOOR) == pytest.approx(FLOOR ** 2)
    assert wheel_increment_variance(-2.0, VAR, FLOOR) == pytest.approx(2 * VAR + FLOOR ** 2)


def test_the_calibrated_block_at_unit_scales_without_a_walk_is_the_plain_one() -> None:
    P6 = np.zeros((6, 6))
    P6[:3, :3] = P0
    cal = CalibratedBlock(np.array([*X0, 1.0, 1.0, 1.0]), P6)
    new_cal, F = predict_calibrated_block(cal, 0.4, 0.1, R_M, S_M, VAR, FLOOR, 0.0)
    new, _, _ = predict_robot_block(_block(X0, P0), 0.4, 0.1, R_M, S_M, VAR, FLOOR)
    assert block_pose(new_cal) == pytest.approx(block_pose(new), abs=1e-12)
    assert np.allclose(block_covariance(new_cal), block_covariance(new), atol=1e-14)
    assert np.array_equal(new_cal.x[3:], [1.0, 1.0, 1.0]) and F.shape == (3, 6)
