"""The motion model of the paper's EKF (Eq. 7), with and without odometry calibration.

The robot block of a filter (its pose and covariance, and with ``calibrate_odometry`` the
three scale factors) predicted from wheel-encoder increments (Δφ_R, Δφ_L) [rad]: the arc of
Eq. (1)-(2) (:func:`agv_msgs_py.diff_drive.arc_terms`), its Jacobians and the wheel noise
``Q = diag(k|Δφ_R| + f², k|Δφ_L| + f²)``. Pure numpy; every estimator (the EKF, the
compressed EKF, the localizer) and the pipeline's published estimate use these functions,
so the same increments give the same bits everywhere. Derivations: ``docs/design.md``
(## Estimation).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from agv_msgs_py.diff_drive import arc_terms
from agv_msgs_py.geometry import wrap_angle

if TYPE_CHECKING:
    from agv_msgs_py.robot_description import RobotDescription
    from agv_slam.slam_config import NoiseConfig

FloatArray = npt.NDArray[np.float64]


def wheel_increment_variance(d_phi: float, var_per_rad: float, floor_rad: float) -> float:
    """Variance of a wheel-angle increment [rad²]: ``var_per_rad·|Δφ| + floor²``."""
    return var_per_rad * abs(d_phi) + floor_rad * floor_rad


#: Robot block of the filter as plain floats: (X, Y, θ, P00, P01, P02, P11, P12, P22).
RobotBlock = tuple[float, float, float, float, float, float, float, float, float]


def predict_robot_block(b: RobotBlock, d_phi_r: float, d_phi_l: float, wheel_radius_m: float,
                        half_separation_m: float, var_per_rad: float, floor_rad: float
                        ) -> tuple[RobotBlock, float, float]:
    """Eq. (7) on the robot block in plain floats: ``x_v += Δx_v``, ``P_RR ← A P Aᵀ + W Q Wᵀ``.

    Returns the new block and ``(A02, A12)``, the only non-identity entries of ``A_x``
    (``P_RL ← A_x P_RL`` adds ``A02·P_θL`` to row X and ``A12·P_θL`` to row Y). Only the
    upper triangle is computed, so the result is exactly symmetric. :meth:`EkfSlam.predict`
    and the pipeline's published estimate both use this function: identical bits.
    """
    X, Y, th, p00, p01, p02, p11, p12, p22 = b
    dx, dy, dth, w00, w01, w10, w11, w20, w21 = arc_terms(
        th, d_phi_r, d_phi_l, wheel_radius_m, half_separation_m)
    floor2 = floor_rad * floor_rad
    qr = var_per_rad * abs(d_phi_r) + floor2
    ql = var_per_rad * abs(d_phi_l) + floor2
    a02, a12 = -dy, dx
    c02 = p02 + a02 * p22
    c12 = p12 + a12 * p22
    v0r, v0l = w00 * qr, w01 * ql
    v1r, v1l = w10 * qr, w11 * ql
    new = (X + dx, Y + dy, wrap_angle(th + dth),
           p00 + a02 * p02 + a02 * c02 + (v0r * w00 + v0l * w01),
           p01 + a02 * p12 + a12 * c02 + (v0r * w10 + v0l * w11),
           c02 + (v0r * w20 + v0l * w21),
           p11 + a12 * p12 + a12 * c12 + (v1r * w10 + v1l * w11),
           c12 + (v1r * w20 + v1l * w21),
           p22 + (w20 * qr * w20 + w21 * ql * w21))
    return new, a02, a12


#: Offsets of the odometry scale factors in the state (``calibrate_odometry``).
SCALE_LEFT, SCALE_RIGHT, SCALE_SEPARATION = 3, 4, 5
#: Columns of the state before the landmarks: the pose, with calibration the scales too.
ROBOT_STATES, CALIBRATED_STATES = 3, 6


@dataclass(frozen=True)
class CalibratedBlock:
    """The robot block of a filter with ``calibrate_odometry``: (X, Y, θ, k_L, k_R, k_s)
    and their 6×6 covariance (copies)."""

    x: FloatArray  # (6,)
    P: FloatArray  # (6, 6)


def calibrated_arc(theta: float, scales: tuple[float, float, float], d_phi_r: float,
                   d_phi_l: float, wheel_radius_m: float, half_separation_m: float
                   ) -> tuple[float, float, float, FloatArray, FloatArray]:
    """The arc of wheel increments under scale factors ``(k_L, k_R, k_s)`` of the nominal
    radius r and half separation s, and its Jacobians (derivation: docs/design.md).

    The wheels roll ``u_R = k_R r Δφ_R``, ``u_L = k_L r Δφ_L`` on a half track
    ``s_e = k_s s``: :func:`arc_terms` of a unit wheel on ``(u_R, u_L)`` gives the arc and
    ``W_u = ∂Δx_v/∂(u_R, u_L)``. Returns (ΔX, ΔY, Δθ, W, B) with
    ``W = ∂Δx_v/∂(Δφ_R, Δφ_L) = W_u diag(k_R r, k_L r)`` (3×2) and
    ``B = ∂Δx_v/∂(k_L, k_R, k_s) = [W_u,L r Δφ_L | W_u,R r Δφ_R | −s Δθ (W_u,R − W_u,L)]``
    (3×3).
    """
    kl, kr, ks = scales
    rr, rl = kr * wheel_radius_m, kl * wheel_radius_m
    dx, dy, dth, w00, w01, w10, w11, w20, w21 = arc_terms(
        theta, rr * d_phi_r, rl * d_phi_l, 1.0, ks * half_separation_m)
    wu_r = np.array((w00, w10, w20))
    wu_l = np.array((w01, w11, w21))
    W = np.column_stack((wu_r * rr, wu_l * rl))
    B = np.column_stack((wu_l * (wheel_radius_m * d_phi_l), wu_r * (wheel_radius_m * d_phi_r),
                         (-half_separation_m * dth) * (wu_r - wu_l)))
    return dx, dy, dth, W, B


def predict_calibrated_block(b: CalibratedBlock, d_phi_r: float, d_phi_l: float,
                             wheel_radius_m: float, half_separation_m: float,
                             var_per_rad: float, floor_rad: float, walk_var_per_m: float
                             ) -> tuple[CalibratedBlock, FloatArray]:
    """Eq. (7) on the calibrated robot block: ``x_v += Δx_v(θ, k)``, ``k`` constant, and
    ``P ← F P Fᵀ + G Q Gᵀ + diag(0, 0, 0, q_k I)`` with ``F = [[A_x, B], [0, I]]``,
    ``G = [W; 0]`` and the random walk ``q_k = walk_var_per_m · (|u_R| + |u_L|)/2``.

    Returns the new block and ``F``'s top three rows ``[A_x | B]`` (the landmark cross
    terms: ``P_vL ← F P_vL``). :meth:`EkfSlam.predict` and the pipeline's published
    estimate both use this function: identical bits.
    """
    x = b.x
    scales = (float(x[3]), float(x[4]), float(x[5]))
    dx, dy, dth, W, B = calibrated_arc(float(x[2]), scales, d_phi_r, d_phi_l, wheel_radius_m,
                                       half_separation_m)
    floor2 = floor_rad * floor_rad
    q = np.array((var_per_rad * abs(d_phi_r) + floor2, var_per_rad * abs(d_phi_l) + floor2))
    F = np.eye(CALIBRATED_STATES)
    F[0, 2], F[1, 2] = -dy, dx
    F[:3, 3:] = B
    P = F @ b.P @ F.T
    P[:3, :3] += (W * q) @ W.T
    walk = walk_var_per_m * 0.5 * (abs(scales[1] * wheel_radius_m * d_phi_r)
                                   + abs(scales[0] * wheel_radius_m * d_phi_l))
    P[3:, 3:] += walk * np.eye(3)
    xn = x.copy()
    xn[0] += dx
    xn[1] += dy
    xn[2] = wrap_angle(float(x[2]) + dth)
    return CalibratedBlock(xn, 0.5 * (P + P.T)), F[:3]


#: A robot block of either layout.
Block = RobotBlock | CalibratedBlock


def block_pose(b: Block) -> FloatArray:
    """(X, Y, θ) of a robot block."""
    if isinstance(b, CalibratedBlock):
        return b.x[:3].copy()
    return np.array(b[:3])


def block_covariance(b: Block) -> FloatArray:
    """The symmetric 3×3 P_RR of a robot block."""
    if isinstance(b, CalibratedBlock):
        return b.P[:3, :3].copy()
    return np.array(((b[3], b[4], b[5]), (b[4], b[6], b[7]), (b[5], b[7], b[8])))


def dead_reckon(pose: tuple[float, float, float], d_phi_r: float, d_phi_l: float, steps: int,
                wheel_radius_m: float, half_separation_m: float,
                scales: FloatArray | None = None) -> tuple[float, float, float]:
    """The mean of Eq. (7) without corrections: ``pose`` moved by ``steps`` equal arcs of
    (Δφ_R, Δφ_L) [rad] each (the filter's sub-steps). ``scales`` (left radius, right radius,
    separation) give the calibrated geometry (Eq. 1 as a unit wheel)."""
    r, s = wheel_radius_m, half_separation_m
    if scales is not None:
        d_phi_r, d_phi_l, s = d_phi_r * r * scales[1], d_phi_l * r * scales[0], s * scales[2]
        r = 1.0
    x, y, th = pose
    for _ in range(steps):
        dx, dy, dth = arc_terms(th, d_phi_r, d_phi_l, r, s)[:3]
        x, y, th = x + dx, y + dy, wrap_angle(th + dth)
    return x, y, th


@dataclass(frozen=True)
class WheelMotion:
    """Eq. (7) with one filter's geometry and wheel noise: what every estimator predicts
    with (the EKF, the compressed EKF's active filter, the localizer, the smoother's head)."""

    wheel_radius_m: float
    half_separation_m: float
    var_per_rad: float  # wheel-angle variance per radian turned [rad²/rad]
    floor_rad: float  # the increment noise floor [rad]
    walk_var_per_m: float  # the scale factors' random walk (calibrate_odometry) [1/m]

    @classmethod
    def of(cls, robot: RobotDescription, noise: NoiseConfig) -> WheelMotion:
        """The model of a configuration's ``robot`` and ``noise`` sections."""
        return cls(robot.wheel_radius_m, robot.half_separation_m, noise.wheel_var_per_rad,
                   noise.wheel_floor_rad, noise.calibration_random_walk_sigma ** 2)

    def plain(self, b: RobotBlock, d_phi_r: float, d_phi_l: float
              ) -> tuple[RobotBlock, float, float]:
        """:func:`predict_robot_block` with this model."""
        return predict_robot_block(b, d_phi_r, d_phi_l, self.wheel_radius_m,
                                   self.half_separation_m, self.var_per_rad, self.floor_rad)

    def calibrated(self, b: CalibratedBlock, d_phi_r: float, d_phi_l: float
                   ) -> tuple[CalibratedBlock, FloatArray]:
        """:func:`predict_calibrated_block` with this model."""
        return predict_calibrated_block(b, d_phi_r, d_phi_l, self.wheel_radius_m,
                                        self.half_separation_m, self.var_per_rad,
                                        self.floor_rad, self.walk_var_per_m)

    def block(self, b: Block, d_phi_r: float, d_phi_l: float) -> Block:
        """The robot block of either layout after the increments [rad]."""
        if isinstance(b, CalibratedBlock):
            return self.calibrated(b, d_phi_r, d_phi_l)[0]
        return self.plain(b, d_phi_r, d_phi_l)[0]

    def wheel_noise(self, d_phi_r: float, d_phi_l: float) -> FloatArray:
        """Diagonal of Q (Eq. 7) for the increments: variances of (Δφ_r, Δφ_l) [rad²]."""
        return np.array([wheel_increment_variance(d_phi_r, self.var_per_rad, self.floor_rad),
                         wheel_increment_variance(d_phi_l, self.var_per_rad, self.floor_rad)])

    def propagate(self, b: Block, increments: Iterable[tuple[float, float]]
                  ) -> tuple[FloatArray, FloatArray]:
        """The pose and 3×3 covariance of robot block ``b`` after wheel increments [rad]:
        bit for bit the robot marginal :meth:`agv_slam.ekf.EkfSlam.predict` would give
        (prediction never involves the landmarks)."""
        for d_r, d_l in increments:
            b = self.block(b, d_r, d_l)
        return block_pose(b), block_covariance(b)
