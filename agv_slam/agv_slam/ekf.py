"""EKF-SLAM with point (pole) landmarks, paper Sec. 2.3, Eq. (7)-(8): pure numpy, no rclpy.

Design notes: ``docs/design.md`` (agv_slam/agv_slam/ekf.py).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from agv_msgs_py.diff_drive import arc_jacobians, arc_terms
from agv_msgs_py.geometry import wrap_angle, wrap_angles
from agv_slam.association import (
    Association,
    TentativeLandmarks,
    associate_joint,
    associate_nearest_neighbour,
    compatible_pairs,
    gate_probability,
    mahalanobis_table,
    predicted_visible,
)
from agv_slam.chi2 import chi2_quantile_even_dof
from agv_slam.errors import AgvSlamError
from agv_slam.slam_config import SlamConfig

FloatArray = npt.NDArray[np.float64]

#: Landmarks closer than this to the laser cannot be observed (range-bearing singular) [m].
_MIN_RANGE_M = 1e-3
#: Offsets of a landmark's two state columns; the robot's columns.
_PAIR = np.array((0, 1), dtype=np.intp)
#: The per-landmark visibility records (int64 arrays of EkfSlam, one slot per landmark):
#: scans predicted visible, matched, consecutive visible misses; the first two within
#: landmark_near_range_m, and the stamp of the first scan within it [ns].
_RECORD_NAMES = ("_visible", "_matched", "_missed", "_near_visible", "_near_matched",
                 "_near_first_ns")
_ROBOT = np.array((0, 1, 2), dtype=np.intp)


class SlamError(AgvSlamError):
    """An EKF-SLAM operation failed; ``context`` holds the values involved."""

    def __init__(self, message: str, **context: Any) -> None:
        detail = ", ".join(f"{k}={v!r}" for k, v in context.items())
        super().__init__(f"{message} ({detail})" if detail else message)
        self.context = context


@dataclass(frozen=True)
class ObservationReport:
    """What :meth:`EkfSlam.observe` did with one set of detections."""

    n_detections: int
    updated: tuple[int, ...]  # landmark index per applied update
    initialized: tuple[int, ...]  # landmark indices added to the state
    tentative: int  # detections that fed the tentative list
    ambiguous: int  # detections discarded (between gate and new threshold, or too close)
    refused: int  # invalid detections (non-finite, too close) or state full
    nis: tuple[float, ...]  # normalized innovation squared of each update
    #: detections individually compatible with a landmark but not in the jointly compatible
    #: set, or dropped when the gate was re-checked at the update (outliers near a landmark)
    rejected: int = 0
    deleted: int = 0  # landmarks deleted for failing their visibility record
    merged: int = 0  # landmarks merged into another one (converged closer than the separation)
    association: str = "nn"  # Association.method
    #: established landmarks (matched in ≥ ``match_established_min`` scans before this one)
    #: predicted visible at the prior estimate (in range and field of view, not occluded;
    #: the matched ones counted in), and how many of them this scan matched — the monitor's
    #: starvation test (ghosts mapped after a kidnap are matched, the old map is not)
    established_visible: int = 0
    established_matched: int = 0
    clutter: int = 0  # new candidates where a landmark was deleted as clutter (not mapped)


@dataclass(frozen=True)
class PairSystem:
    """Stacked observation model of (detection, landmark) pairs (see :meth:`EkfSlam.pair_system`)."""

    pairs: npt.NDArray[np.intp]  # (M, 2) detection, landmark
    cols: npt.NDArray[np.intp]  # state columns the stacked Jacobian touches
    H: FloatArray  # (2M, cols.size)
    HP: FloatArray  # (2M, d) = H P (the full stacked Jacobian times P)
    nu: FloatArray  # (2M,) innovations, bearings wrapped
    S: FloatArray  # (2M, 2M) joint innovation covariance (R on the diagonal blocks)
    _all: list[tuple[FloatArray, FloatArray]] = field(default_factory=list, repr=False)

    def whitened(self, rows: list[int]
                 ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """``S``, ``H P``, ``ν`` of the pairs ``rows``, ``L⁻¹`` (S = L Lᵀ) and ``w = L⁻¹ ν``
        (those of all pairs computed once). Raises ``np.linalg.LinAlgError`` if S is not
        positive definite."""
        if rows == list(range(self.pairs.shape[0])):
            if not self._all:
                Linv = np.linalg.inv(np.linalg.cholesky(self.S))
                self._all.append((Linv, Linv @ self.nu))
            Linv, w = self._all[0]
            return self.S, self.HP, self.nu, Linv, w
        r2 = (2 * np.asarray(rows, dtype=np.intp)[:, None] + _PAIR).reshape(-1)
        S, nu = self.S[np.ix_(r2, r2)], self.nu[r2]
        Linv = np.linalg.inv(np.linalg.cholesky(S))
        return S, self.HP[r2], nu, Linv, Linv @ nu

    def is_perfect_matching(self) -> bool:
        """Every detection and every landmark in at most one pair."""
        M = self.pairs.shape[0]
        return (len(set(self.pairs[:, 0].tolist())) == M
                and len(set(self.pairs[:, 1].tolist())) == M)


def range_bearing_from_points(points_xy: npt.ArrayLike) -> FloatArray:
    """(N, 2) laser-frame points → (N, 2) (range [m], bearing [rad])."""
    p = np.asarray(points_xy, dtype=float).reshape(-1, 2)
    return np.column_stack([np.hypot(p[:, 0], p[:, 1]), np.arctan2(p[:, 1], p[:, 0])])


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


class EkfSlam:
    """EKF-SLAM state, prediction (Eq. 7-8), range-bearing update and association."""

    def __init__(self, config: SlamConfig) -> None:
        self._cfg = config
        self._cap = min(config.initial_landmark_capacity, config.max_landmarks)
        #: first landmark column: after the pose (and the odometry scale factors)
        self._o = CALIBRATED_STATES if config.calibrate_odometry else ROBOT_STATES
        size = self._o + 2 * self._cap
        self._x = np.zeros(size)
        self._P = np.zeros((size, size))
        self._scratch = np.empty((size, size))  # reused by update(): no per-update allocation
        # Per landmark: scans predicted visible, scans matched, consecutive visible misses.
        self._visible = np.zeros(self._cap, dtype=np.int64)
        self._matched = np.zeros(self._cap, dtype=np.int64)
        self._missed = np.zeros(self._cap, dtype=np.int64)
        # ... the same two counts within landmark_near_range_m
        self._near_visible = np.zeros(self._cap, dtype=np.int64)
        self._near_matched = np.zeros(self._cap, dtype=np.int64)
        # ... and the stamp of the first scan that predicted it visible that close [ns]
        # (0: none yet; a stamp of 0 is kept as 1 ns)
        self._near_first_ns = np.zeros(self._cap, dtype=np.int64)
        self._stamp_ns = 0  # the stamp of the scan being observed [ns]
        self._n = 0
        self._patterns: dict[tuple[int, float, float], tuple[
            npt.NDArray[np.intp], npt.NDArray[np.intp], FloatArray]] = {}
        self.tentatives = TentativeLandmarks(config.tentative_radius_m)
        #: (k, 3) places of deleted landmarks, with the near rule on: x, y [m] and the range
        #: [m] a new landmark there must be seen from closer than (0: never mapped again,
        #: clutter; else the range from the laser at which it was deleted)
        self._clutter = np.zeros((0, 3))
        self.reset()

    # --- configuration and state access ---------------------------------------------------
    @property
    def config(self) -> SlamConfig:
        return self._cfg

    def set_config(self, config: SlamConfig) -> None:
        """Swap noise/gate/geometry parameters; the state is kept (so its layout,
        ``calibrate_odometry``, cannot change)."""
        if config.calibrate_odometry != self._cfg.calibrate_odometry:
            raise SlamError("calibrate_odometry changes the state layout: build a new filter",
                            calibrate_odometry=config.calibrate_odometry)
        self._cfg = config
        self.tentatives.radius_m = config.tentative_radius_m

    @property
    def n_landmarks(self) -> int:
        return self._n

    @property
    def dim(self) -> int:
        return self._o + 2 * self._n

    @property
    def landmark_offset(self) -> int:
        """State column of the first landmark (3, or 6 with ``calibrate_odometry``)."""
        return self._o

    def odometry_scales(self) -> FloatArray | None:
        """Estimated (k_L, k_R, k_s): true left radius, right radius, separation over the
        nominal ``robot.*`` ones; None without ``calibrate_odometry`` (a copy)."""
        return self._x[3:6].copy() if self._o == CALIBRATED_STATES else None

    def odometry_scale_sigmas(self) -> FloatArray | None:
        """Standard deviations of :meth:`odometry_scales` (None without calibration)."""
        if self._o != CALIBRATED_STATES:
            return None
        return np.sqrt(np.diag(self._P[3:6, 3:6]))

    @property
    def capacity(self) -> int:
        """Landmark slots currently allocated."""
        return self._cap

    @property
    def x(self) -> FloatArray:
        """The state vector (a view: do not modify)."""
        return self._x[: self.dim]

    @property
    def P(self) -> FloatArray:
        """The covariance (a view: do not modify)."""
        d = self.dim
        return self._P[:d, :d]

    def pose(self) -> FloatArray:
        """Robot pose (X [m], Y [m], θ [rad]) in the map (a copy)."""
        return self._x[:3].copy()

    def pose_covariance(self) -> FloatArray:
        """3×3 covariance of the robot pose (a copy)."""
        return self._P[:3, :3].copy()

    def landmarks(self) -> FloatArray:
        """(n, 2) landmark positions in the map (a copy)."""
        return self._x[self._o: self.dim].reshape(-1, 2).copy()

    def landmark_covariances(self) -> FloatArray:
        """(n, 2, 2) marginal covariances of the landmarks (a copy)."""
        i = self._o + 2 * np.arange(self._n)
        P = self._P
        return np.stack([np.stack([P[i, i], P[i, i + 1]], -1),
                         np.stack([P[i + 1, i], P[i + 1, i + 1]], -1)], -2)

    def landmark_visibility(self) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64],
                                           npt.NDArray[np.int64]]:
        """Per landmark (copies): scans predicted visible, scans matched, consecutive misses."""
        n = self._n
        return self._visible[:n].copy(), self._matched[:n].copy(), self._missed[:n].copy()

    def reset(self, pose: npt.ArrayLike | None = None,
              covariance: npt.ArrayLike | None = None) -> None:
        """Empty map, robot at ``pose`` (default: the initial-pose parameters)."""
        c = self._cfg
        d = self.dim
        self._x[:d] = 0.0
        self._P[:d, :d] = 0.0
        self._n = 0
        for arr in self._records():
            arr[:] = 0
        self._clutter = np.zeros((0, 3))
        self.tentatives.clear()
        if pose is None:
            pose = (c.initial_x_m, c.initial_y_m, c.initial_yaw_rad)
        if covariance is None:
            covariance = np.diag([c.initial_sigma_xy_m ** 2, c.initial_sigma_xy_m ** 2,
                                  c.initial_sigma_yaw_rad ** 2])
        self._place_robot(pose, covariance, "initial")
        if self._o == CALIBRATED_STATES:
            self._x[3:6] = 1.0
            self._P[3:6, 3:6] = c.calibration_initial_sigma ** 2 * np.eye(3)

    def set_map(self, landmarks: npt.ArrayLike, covariance: npt.ArrayLike) -> None:
        """Replace the map: (n, 2) landmarks with their (2n, 2n) joint covariance,
        uncorrelated with the robot; visibility records start from zero."""
        lm = np.asarray(landmarks, dtype=float).reshape(-1, 2)
        n = lm.shape[0]
        cov = np.asarray(covariance, dtype=float).reshape(2 * n, 2 * n)
        if n > self._cfg.max_landmarks:
            raise SlamError("map larger than max_landmarks", n_landmarks=n,
                            max_landmarks=self._cfg.max_landmarks)
        self.marginalize_landmarks(range(self._n))
        while self._cap < n:
            self._grow()
        o = self._o
        d = o + 2 * n
        self._x[o:d] = lm.reshape(-1)
        self._P[o:d, :o] = 0.0
        self._P[:o, o:d] = 0.0
        self._P[o:d, o:d] = 0.5 * (cov + cov.T)
        self._visible[:n] = self._matched[:n] = self._missed[:n] = 0
        self._n = n

    def reseat_robot(self, pose: npt.ArrayLike, covariance: npt.ArrayLike) -> None:
        """Put the robot at ``pose`` with 3×3 ``covariance``, uncorrelated with the map and
        the odometry scales (a relocalization after a kidnap); the map is kept as it is."""
        self._place_robot(pose, covariance, "re-seated")

    def _place_robot(self, pose: npt.ArrayLike, covariance: npt.ArrayLike, what: str) -> None:
        """Robot state := ``pose`` (yaw wrapped), its block := ``covariance`` (symmetrized),
        its cross-covariances := 0."""
        p = np.asarray(pose, dtype=float).reshape(3)
        cov = np.asarray(covariance, dtype=float).reshape(3, 3)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(cov))):
            raise SlamError(f"{what} pose or covariance is not finite", pose=p.tolist())
        d = self.dim
        self._x[:3] = p
        self._x[2] = wrap_angle(p[2])
        self._P[:3, :d] = 0.0
        self._P[:d, :3] = 0.0
        self._P[:3, :3] = 0.5 * (cov + cov.T)

    # --- prediction (Eq. 7-8) ---------------------------------------------------------------
    def motion_jacobians(self, d_phi_r: float, d_phi_l: float
                         ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(Δx_v, A_x, W) of Eq. (7)-(8) at the current heading (see :func:`arc_jacobians`)."""
        return arc_jacobians(float(self._x[2]), d_phi_r, d_phi_l, self._cfg.robot.wheel_radius_m,
                             self._cfg.robot.half_separation_m)

    def wheel_noise(self, d_phi_r: float, d_phi_l: float) -> FloatArray:
        """Diagonal of Q (Eq. 7) for the increments: variances of (Δφ_r, Δφ_l) [rad²]."""
        c = self._cfg
        return np.array([
            wheel_increment_variance(d_phi_r, c.wheel_noise_var_per_rad, c.wheel_noise_floor_rad),
            wheel_increment_variance(d_phi_l, c.wheel_noise_var_per_rad, c.wheel_noise_floor_rad)])

    def robot_block(self) -> Block:
        """The robot pose and the upper triangle of P_RR as plain floats (see RobotBlock);
        with ``calibrate_odometry`` the pose, the scales and their 6×6 covariance."""
        if self._o == CALIBRATED_STATES:
            return CalibratedBlock(self._x[:6].copy(), self._P[:6, :6].copy())
        X, Y, th = self._x[:3].tolist()
        (p00, p01, p02), (_, p11, p12), (_, _, p22) = self._P[:3, :3].tolist()
        return (X, Y, th, p00, p01, p02, p11, p12, p22)

    def predict_block(self, b: Block, d_phi_r: float, d_phi_l: float) -> Block:
        """:func:`predict_robot_block` (or :func:`predict_calibrated_block`) with this
        filter's geometry and noise parameters: the robot block after the increments."""
        if isinstance(b, CalibratedBlock):
            return self._predict_calibrated(b, d_phi_r, d_phi_l)[0]
        return self._predict_plain(b, d_phi_r, d_phi_l)[0]

    def _predict_calibrated(self, b: CalibratedBlock, d_phi_r: float, d_phi_l: float
                            ) -> tuple[CalibratedBlock, FloatArray]:
        c = self._cfg
        return predict_calibrated_block(b, d_phi_r, d_phi_l, c.robot.wheel_radius_m,
                                        c.robot.half_separation_m, c.wheel_noise_var_per_rad,
                                        c.wheel_noise_floor_rad,
                                        c.calibration_random_walk_sigma ** 2)

    def _predict_plain(self, b: RobotBlock, d_phi_r: float, d_phi_l: float
                       ) -> tuple[RobotBlock, float, float]:
        c = self._cfg
        return predict_robot_block(b, d_phi_r, d_phi_l, c.robot.wheel_radius_m,
                                   c.robot.half_separation_m, c.wheel_noise_var_per_rad,
                                   c.wheel_noise_floor_rad)

    def predict(self, d_phi_r: float, d_phi_l: float) -> None:
        """Eq. (7): move the robot by wheel increments [rad]; O(n) in the landmark count."""
        if not (math.isfinite(d_phi_r) and math.isfinite(d_phi_l)):
            raise SlamError("non-finite wheel increment", d_phi_r=d_phi_r, d_phi_l=d_phi_l)
        if self._o == CALIBRATED_STATES:
            self._predict_with_scales(d_phi_r, d_phi_l)
            return
        X, Y, th = self._x[:3].tolist()
        (p00, p01, p02), (_, p11, p12), (_, _, p22) = self._P[:3, :3].tolist()
        b, a02, a12 = self._predict_plain((X, Y, th, p00, p01, p02, p11, p12, p22),
                                          d_phi_r, d_phi_l)
        X, Y, th, p00, p01, p02, p11, p12, p22 = b
        self._x[:3] = (X, Y, th)
        P = self._P
        P[:3, :3] = ((p00, p01, p02), (p01, p11, p12), (p02, p12, p22))
        d = self.dim
        if d > 3:
            # P_RL ← A_x P_RL: rows X and Y gain A02·P_θL and A12·P_θL; mirror to P_LR.
            row_th = P[2, 3:d]
            P[0, 3:d] += a02 * row_th
            P[1, 3:d] += a12 * row_th
            P[3:d, 0] = P[0, 3:d]
            P[3:d, 1] = P[1, 3:d]

    def _predict_with_scales(self, d_phi_r: float, d_phi_l: float) -> None:
        """:meth:`predict` of the calibrated layout: the 6×6 block, then ``P_vL ← F P_vL``
        (rows X, Y, θ gain ``A_x`` and ``B`` terms; the scale rows are unchanged)."""
        b, F = self._predict_calibrated(CalibratedBlock(self._x[:6], self._P[:6, :6]),
                                        d_phi_r, d_phi_l)
        P = self._P
        d = self.dim
        if d > CALIBRATED_STATES:
            rows = F @ P[:6, 6:d]
            P[:3, 6:d] = rows
            P[6:d, :3] = rows.T
        self._x[:6] = b.x
        P[:6, :6] = b.P

    def propagate_robot(self, increments: Iterable[tuple[float, float]]
                        ) -> tuple[FloatArray, FloatArray]:
        """Robot pose and 3×3 covariance after wheel increments, without changing the filter.

        Exactly (bit for bit) what :meth:`predict` would give for the robot marginal
        (prediction never involves the landmarks).
        """
        b = self.robot_block()
        for d_r, d_l in increments:
            b = self.predict_block(b, d_r, d_l)
        return block_pose(b), block_covariance(b)

    # --- observation model --------------------------------------------------------------
    def _sensor(self) -> tuple[float, float, float, float, float]:
        """Laser position (sx, sy) in the map, ∂(sx, sy)/∂θ, laser yaw in the map."""
        c = self._cfg
        X, Y, th = self._x[:3]
        ct, st = math.cos(th), math.sin(th)
        mx, my = c.robot.laser_mount_x_m, c.robot.laser_mount_y_m
        return (X + ct * mx - st * my, Y + st * mx + ct * my,
                -(st * mx + ct * my), ct * mx - st * my, th + c.robot.laser_mount_yaw_rad)

    def predicted_observations(self, indices: npt.ArrayLike | None = None
                               ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Predicted (range, bearing) and sparse Jacobians of landmarks (default: all).

        Returns ``zhat`` (k, 2), ``H_R`` (k, 2, 3) and ``H_L`` (k, 2, 2); ``H_R`` is
        ``[−H_L | h_θ]`` with ``h_θ = −H_L ∂S/∂θ − (0, 1)``.
        """
        idx = np.arange(self._n) if indices is None else np.asarray(indices, dtype=int)
        sx, sy, dsx, dsy, yaw = self._sensor()
        lx = self._x[self._o + 2 * idx]
        ly = self._x[self._o + 1 + 2 * idx]
        dx, dy = lx - sx, ly - sy
        q = dx * dx + dy * dy
        rng = np.sqrt(q)
        if np.any(rng < _MIN_RANGE_M):
            j = int(idx[np.argmin(rng)])
            raise SlamError("landmark coincides with the laser", landmark=j,
                            range_m=float(rng.min()))
        zhat = np.empty((idx.size, 2))
        zhat[:, 0] = rng
        zhat[:, 1] = wrap_angles(np.arctan2(dy, dx) - yaw)
        HL = np.empty((idx.size, 2, 2))
        HL[:, 0, 0], HL[:, 0, 1] = dx / rng, dy / rng
        HL[:, 1, 0], HL[:, 1, 1] = -dy / q, dx / q
        HR = np.empty((idx.size, 2, 3))
        HR[:, :, :2] = -HL
        # d = L − S, ∂d/∂θ = −∂S/∂θ; the bearing also loses θ directly.
        HR[:, :, 2] = -(HL[:, :, 0] * dsx + HL[:, :, 1] * dsy)
        HR[:, 1, 2] -= 1.0
        return zhat, HR, HL

    def measurement_covariance(self) -> FloatArray:
        """R = diag(σ_r², σ_b²)."""
        c = self._cfg
        return np.diag([c.range_sigma_m ** 2, c.bearing_sigma_rad ** 2])

    def innovation_covariances(self, HR: FloatArray, HL: FloatArray,
                               indices: npt.ArrayLike | None = None) -> FloatArray:
        """S_j = H_j P H_jᵀ + R for each landmark j, from the sparse blocks: O(n).

        ``H_j`` has five non-zero columns (robot X, Y, θ and landmark j), so
        ``S_j = [H_R | H_L] P_jj [H_R | H_L]ᵀ + R`` with ``P_jj`` the 5×5 block of P on
        those columns — gathered for all j at once, then two stacked 2×5 products.
        """
        idx = np.arange(self._n) if indices is None else np.asarray(indices, dtype=int)
        k = idx.size
        cols = np.empty((k, 5), dtype=np.intp)
        cols[:, :3] = (0, 1, 2)
        cols[:, 3] = self._o + 2 * idx
        cols[:, 4] = cols[:, 3] + 1
        Pjj = self._P[cols[:, :, None], cols[:, None, :]]  # (k, 5, 5)
        H = np.concatenate((HR, HL), axis=2)  # (k, 2, 5)
        S = H @ Pjj @ H.transpose(0, 2, 1)
        s01 = 0.5 * (S[:, 0, 1] + S[:, 1, 0])  # exactly symmetric
        S[:, 0, 1] = s01
        S[:, 1, 0] = s01
        S[:, 0, 0] += self._cfg.range_sigma_m ** 2
        S[:, 1, 1] += self._cfg.bearing_sigma_rad ** 2
        return S

    # --- update ----------------------------------------------------------------------------
    def update(self, j: int, z: npt.ArrayLike) -> float:
        """EKF update with one (range [m], bearing [rad]) of landmark ``j``; returns the NIS.

        ``H`` has five non-zero columns (robot X, Y, θ and the landmark), so ``H P`` is
        the 2×5 ``H`` times five rows of ``P`` (O(n)). With ``S = L Lᵀ`` (2×2 Cholesky)
        and ``Fᵀ = L⁻¹ H P``: ``K = F L⁻¹`` and the covariance downdate ``P ← P − F Fᵀ``;
        the Joseph form (``joseph_update``) adds ``E Eᵀ`` with ``E = (K S − PHᵀ) L⁻ᵀ``,
        which equals ``(I − KH) P (I − KH)ᵀ + K R Kᵀ`` exactly. Both are symmetric rank-2
        products, so ``P`` stays exactly symmetric without a symmetrization pass.
        """
        return self.update_gated(j, z, math.inf)[0]

    def update_gated(self, j: int, z: npt.ArrayLike, gate: float) -> tuple[float, bool]:
        """:meth:`update` only if the NIS at the current estimate is within ``gate``.

        Returns the NIS and whether the update was applied.
        """
        if not 0 <= j < self._n:
            raise SlamError("no such landmark", landmark=j, n_landmarks=self._n)
        if isinstance(z, np.ndarray) and z.shape == (2,):
            z_r, z_b = z.tolist()
        else:
            z_r, z_b = np.asarray(z, dtype=float).reshape(2).tolist()
        if not (math.isfinite(z_r) and math.isfinite(z_b)):
            raise SlamError("non-finite observation", landmark=j, z=(z_r, z_b))
        c = self._cfg
        a = self._o + 2 * j
        X, Y, th = self._x[:3].tolist()
        lx, ly = self._x[a:a + 2].tolist()
        ct, st = math.cos(th), math.sin(th)
        mx, my = c.robot.laser_mount_x_m, c.robot.laser_mount_y_m
        dx = lx - (X + ct * mx - st * my)  # landmark − laser position, in the map
        dy = ly - (Y + st * mx + ct * my)
        dsx, dsy = -(st * mx + ct * my), ct * mx - st * my  # ∂(laser position)/∂θ
        q = dx * dx + dy * dy
        rng = math.sqrt(q)
        if rng < _MIN_RANGE_M:
            raise SlamError("landmark coincides with the laser", landmark=j, range_m=rng)
        h00, h01, h10, h11 = dx / rng, dy / rng, -dy / q, dx / q  # H_L
        t0 = -(h00 * dsx + h01 * dsy)  # H_R = [−H_L | (t0, t1)]
        t1 = -(h10 * dsx + h11 * dsy) - 1.0
        cols = [0, 1, 2, a, a + 1]
        H = np.array(((-h00, -h01, t0, h00, h01), (-h10, -h11, t1, h10, h11)))
        d = self.dim
        rows = self._P[:d]  # whole buffer rows: contiguous, zero beyond column d
        HP = H @ rows.take(cols, axis=0)  # (2, size) = (P Hᵀ)ᵀ
        (s00, s01), (s10, s11) = (HP.take(cols, axis=1) @ H.T).tolist()
        s00 += c.range_sigma_m ** 2
        s11 += c.bearing_sigma_rad ** 2
        s01 = 0.5 * (s01 + s10)
        if not (s00 > 0.0 and math.isfinite(s00)):
            raise SlamError("innovation covariance not positive definite", landmark=j,
                            S=[[s00, s01], [s01, s11]])
        l11 = math.sqrt(s00)
        l21 = s01 / l11
        l22sq = s11 - l21 * l21
        if not (l22sq > 0.0 and math.isfinite(l22sq)):
            raise SlamError("innovation covariance not positive definite", landmark=j,
                            S=[[s00, s01], [s01, s11]])
        l22 = math.sqrt(l22sq)
        nu_r = z_r - rng
        nu_b = wrap_angle(z_b - (math.atan2(dy, dx) - th - c.robot.laser_mount_yaw_rad))
        w0 = nu_r / l11  # whitened innovation w = L⁻¹ ν: NIS = wᵀw
        w1 = (nu_b - l21 * w0) / l22
        nis = w0 * w0 + w1 * w1
        if not nis <= gate:
            return nis, False
        li = np.array(((1.0 / l11, 0.0), (-l21 / (l11 * l22), 1.0 / l22)))  # L⁻¹
        Ft = li @ HP  # (2, size) = Fᵀ = L⁻¹ H P
        self._x += np.array((w0, w1)) @ Ft  # K ν = F L⁻¹ ν = F w
        self._x[2] = wrap_angle(float(self._x[2]))
        scratch = self._scratch[:d]
        # (contiguous (d, 2) left factor: BLAS is ~1.6x faster than on the transposed view)
        if c.joseph_update:
            S = np.array(((s00, s01), (s01, s11)))
            Et = li @ (S @ (li.T @ Ft) - HP)  # Eᵀ = L⁻¹ (S Kᵀ − H P), Kᵀ = L⁻ᵀ Fᵀ
            np.matmul(np.ascontiguousarray(Et[:, :d].T), Et, out=scratch)
            rows += scratch
        np.matmul(np.ascontiguousarray(Ft[:, :d].T), Ft, out=scratch)
        rows -= scratch
        return nis, True

    # --- batched update -------------------------------------------------------------------
    def pair_system(self, z: FloatArray, pairs: npt.NDArray[np.intp], zhat: FloatArray,
                    HR: FloatArray, HL: FloatArray) -> PairSystem:
        """The stacked observation model of (detection, landmark) pairs at the estimate.

        ``zhat``, ``HR``, ``HL`` are :meth:`predicted_observations` of all landmarks. For
        M pairs: ``cols`` — robot X, Y, θ then the two columns of each distinct landmark
        of the pairs —, the stacked Jacobian ``H`` (2M × |cols|; every other column of
        the full one is zero), ``ν`` (2M,) = z − h(x̂) with the bearings wrapped, and
        ``S = H P_cc Hᵀ`` plus R on the diagonal 2×2 blocks: the joint innovation
        covariance of any subset of pairs with distinct detections (what JCBB and the
        batched update need).
        """
        M = pairs.shape[0]
        det, lm = pairs[:, 0], pairs[:, 1]
        if len(set(lm.tolist())) == M:  # distinct landmarks (batched update, most JCBB scans)
            uniq, t = lm, None
        else:
            uniq, t = np.unique(lm, return_inverse=True)
        cols = np.concatenate((_ROBOT, (self._o + 2 * uniq[:, None] + _PAIR).reshape(-1)))
        H = np.zeros((2 * M, cols.size))
        H[:, :3] = HR[lm].reshape(2 * M, 3)
        ri, ci, rdiag = self._stack_pattern(M)
        # H[2p + r, 3 + 2 t_p + c] = HL[lm_p, r, c]
        H[ri, ci if t is None else ci + 2 * np.repeat(t - np.arange(M), 4)] = HL[lm].reshape(-1)
        HP = H @ self._P[cols, : self.dim]  # (2M, d): the rows of P the update needs
        S = HP[:, cols] @ H.T
        S = 0.5 * (S + S.T)
        S.ravel()[:: 2 * M + 1] += rdiag
        nu = z[det] - zhat[lm]
        nu[:, 1] = np.remainder(nu[:, 1] + math.pi, 2.0 * math.pi) - math.pi  # [−π, π)
        return PairSystem(pairs, cols, H, HP, nu.reshape(-1), S)

    def _stack_pattern(self, M: int) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp],
                                              FloatArray]:
        """Rows and columns of the H_L entries of M stacked pairs with distinct landmarks,
        and diag(R) stacked M times (cached per M)."""
        c = self._cfg
        key = (M, c.range_sigma_m, c.bearing_sigma_rad)
        pat = self._patterns.get(key)
        if pat is None:
            p = np.repeat(np.arange(M), 4)
            r = np.tile((0, 0, 1, 1), M)
            col = np.tile((0, 1, 0, 1), M)
            pat = (2 * p + r, 3 + 2 * p + col,
                   np.tile((c.range_sigma_m ** 2, c.bearing_sigma_rad ** 2), M))
            self._patterns[key] = pat
        return pat

    def _apply_whitened(self, HP: FloatArray, S: FloatArray, Linv: FloatArray, w: FloatArray
                        ) -> None:
        """``x += K ν`` and ``P ← P − F Fᵀ`` (+ ``E Eᵀ``, Joseph) with ``Fᵀ = L⁻¹ H P``.

        The stacked form of :meth:`update`: ``H P`` (q × d, from the few rows of P the
        sparse H touches) and one symmetric rank-q product over P (q = rows of H).
        """
        d = self.dim
        P = self._P
        Ft = Linv @ HP
        self._x[:d] += w @ Ft
        self._x[2] = wrap_angle(float(self._x[2]))
        buf = self._scratch.reshape(-1)[: d * d].reshape(d, d)  # contiguous d × d
        # np.dot of a matrix's transpose with itself is BLAS syrk: one triangle computed
        # and mirrored, so F Fᵀ (and P) stays exactly symmetric (a rank-q gemm is not).
        if self._cfg.joseph_update:
            Et = Linv @ (S @ (Linv.T @ Ft) - HP)  # Eᵀ = L⁻¹ (S Kᵀ − H P)
            np.dot(Et.T, Et, out=buf)
            P[:d, :d] += buf
        np.dot(Ft.T, Ft, out=buf)
        P[:d, :d] -= buf

    def update_pairs(self, system: PairSystem, rows: Iterable[int] | None = None,
                     joint_probability: float | None = None
                     ) -> tuple[tuple[int, ...], tuple[float, ...]]:
        """One stacked EKF update with the pairs ``rows`` of ``system`` (default: all).

        The pairs must have distinct detections and distinct landmarks. ``S = L Lᵀ``,
        ``w = L⁻¹ ν``, ``K = F L⁻¹`` with ``Fᵀ = L⁻¹ H P``: ``x += F w``, ``P ← P − F Fᵀ``
        (Joseph: ``+ E Eᵀ``), all linearized at the estimate the system was built at.
        With ``joint_probability`` the joint NIS ``|w|²`` must be below the χ²(2k)
        quantile: while it is not, the pair with the largest individual NIS is dropped.
        Returns the pairs applied and the NIS of each, ``|w|²`` split per pair (their
        sum is the joint NIS; for a linear model each is the NIS the sequential update
        in this order would have).
        """
        keep = list(range(system.pairs.shape[0])) if rows is None else list(rows)
        while keep:
            k = len(keep)
            try:
                S, HP, nu, Linv, w = system.whitened(keep)
            except np.linalg.LinAlgError as exc:
                raise SlamError("innovation covariance not positive definite",
                                pairs=[tuple(system.pairs[q].tolist()) for q in keep]) from exc
            if joint_probability is None or float(w @ w) <= chi2_quantile_even_dof(
                    joint_probability, 2 * k):
                break
            t = np.arange(k)
            blocks = S.reshape(k, 2, k, 2)[t, :, t, :]  # (k, 2, 2) individual S
            nu2 = nu.reshape(k, 2)
            individual = np.einsum("ki,ki->k", nu2, np.linalg.solve(blocks, nu2[..., None])[..., 0])
            del keep[int(np.argmax(individual))]
        if not keep:
            return (), ()
        self._apply_whitened(HP, S, Linv, w)
        nis = (w.reshape(-1, 2) ** 2).sum(axis=1)
        return tuple(keep), tuple(nis.tolist())

    def update_batch(self, landmarks: npt.ArrayLike, z: npt.ArrayLike,
                     joint_probability: float | None = None
                     ) -> tuple[tuple[int, ...], tuple[float, ...]]:
        """One EKF update with k observations (range [m], bearing [rad]) of distinct landmarks.

        The stacked form of k :meth:`update` calls, all linearized at the current
        estimate (see :meth:`update_pairs`, which this is on the pairs (t, landmarks[t])).
        Returns the positions (into the inputs) applied and the NIS of each.
        """
        js = np.asarray(landmarks, dtype=np.intp).reshape(-1)
        zz = np.asarray(z, dtype=float).reshape(-1, 2)
        if js.size != zz.shape[0]:
            raise SlamError("landmarks and observations differ in number",
                            landmarks=js.size, observations=zz.shape[0])
        if not js.size:
            return (), ()
        if js.min() < 0 or js.max() >= self._n:
            raise SlamError("no such landmark", landmarks=js.tolist(), n_landmarks=self._n)
        if len(set(js.tolist())) != js.size:
            raise SlamError("a landmark observed twice in one update", landmarks=js.tolist())
        if not np.all(np.isfinite(zz)):
            raise SlamError("non-finite observation", z=zz.tolist())
        zz[:, 1] = wrap_angles(zz[:, 1])
        zhat, HR, HL = self.predicted_observations()
        pairs = np.column_stack([np.arange(js.size), js]).astype(np.intp)
        return self.update_pairs(self.pair_system(zz, pairs, zhat, HR, HL), None,
                                 joint_probability)

    # --- landmark initialization -------------------------------------------------------------
    def _grow(self) -> None:
        new_cap = min(2 * self._cap, self._cfg.max_landmarks)
        d = self.dim
        size = self._o + 2 * new_cap
        x = np.zeros(size)
        P = np.zeros((size, size))
        x[:d] = self._x[:d]
        P[:d, :d] = self._P[:d, :d]
        self._x, self._P, self._cap = x, P, new_cap
        self._scratch = np.empty((size, size))
        for name in _RECORD_NAMES:
            grown = np.zeros(new_cap, dtype=np.int64)
            grown[: self._n] = getattr(self, name)[: self._n]
            setattr(self, name, grown)

    def add_landmark(self, z: npt.ArrayLike) -> int:
        """Initialize a landmark from one (range, bearing) at the current estimate; its index."""
        zz = np.asarray(z, dtype=float).reshape(2)
        if not (np.all(np.isfinite(zz)) and zz[0] >= _MIN_RANGE_M):
            raise SlamError("invalid observation for a new landmark", z=zz.tolist())
        if self._n >= self._cfg.max_landmarks:
            raise SlamError("landmark state is full", max_landmarks=self._cfg.max_landmarks)
        if self._n >= self._cap:
            self._grow()
        rng, brg = zz
        sx, sy, dsx, dsy, yaw = self._sensor()
        phi = yaw + brg
        cp, sp = math.cos(phi), math.sin(phi)
        G_R = np.array([[1.0, 0.0, dsx - rng * sp], [0.0, 1.0, dsy + rng * cp]])
        G_z = np.array([[cp, -rng * sp], [sp, rng * cp]])
        d = self.dim
        a = d
        P = self._P
        p_lx = G_R @ P[:3, :d]  # (2, d): cross terms with robot and every landmark
        pll = G_R @ P[:3, :3] @ G_R.T + G_z @ self.measurement_covariance() @ G_z.T
        self._x[a] = sx + rng * cp
        self._x[a + 1] = sy + rng * sp
        P[a:a + 2, :d] = p_lx
        P[:d, a:a + 2] = p_lx.T
        P[a:a + 2, a:a + 2] = 0.5 * (pll + pll.T)
        self._visible[self._n] = self._matched[self._n] = 1  # seen in the scan that adds it
        self._missed[self._n] = self._near_visible[self._n] = self._near_matched[self._n] = 0
        self._near_first_ns[self._n] = 0
        self._n += 1
        return self._n - 1

    # --- map management ------------------------------------------------------------------
    def marginalize_landmarks(self, indices: Iterable[int]) -> None:
        """Delete landmarks: their rows/columns leave x and P (exact Gaussian marginal).

        The remaining landmarks keep their order (indices above a deleted one shift down).
        """
        drop = sorted({int(j) for j in indices})
        if not drop:
            return
        if drop[0] < 0 or drop[-1] >= self._n:
            raise SlamError("no such landmark", landmarks=drop, n_landmarks=self._n)
        d = self.dim
        keep_lm = np.setdiff1d(np.arange(self._n), drop)
        keep = np.concatenate([np.arange(self._o),
                               (self._o + 2 * keep_lm[:, None] + (0, 1)).reshape(-1)])
        e = keep.size
        self._x[:e] = self._x[keep]
        self._x[e:d] = 0.0
        P = self._P
        P[:e, :e] = P[np.ix_(keep, keep)]
        P[e:d, :d] = 0.0
        P[:e, e:d] = 0.0
        for arr in self._records():
            arr[: keep_lm.size] = arr[keep_lm]
            arr[keep_lm.size: self._n] = 0
        self._n = int(keep_lm.size)

    def fuse_landmarks(self, keep: int, drop: int) -> float:
        """Merge landmark ``drop`` into ``keep``: the exact update ``L_keep − L_drop = 0``
        (a noise-free linear observation, ``H = [I, −I]`` on the two landmarks), then
        ``drop`` is marginalized. Returns that observation's NIS (both are one point if
        it is χ²(2) distributed). ``keep``'s visibility record absorbs ``drop``'s.
        """
        if keep == drop or not (0 <= keep < self._n and 0 <= drop < self._n):
            raise SlamError("cannot fuse these landmarks", keep=keep, drop=drop,
                            n_landmarks=self._n)
        a, b = self._o + 2 * keep, self._o + 2 * drop
        cols = np.array((a, a + 1, b, b + 1), dtype=np.intp)
        H = np.array(((1.0, 0.0, -1.0, 0.0), (0.0, 1.0, 0.0, -1.0)))
        nu = self._x[b:b + 2] - self._x[a:a + 2]  # 0 − (L_keep − L_drop)
        HP = H @ self._P[cols, : self.dim]
        S = HP[:, cols] @ H.T
        S = 0.5 * (S + S.T)
        try:
            Linv = np.linalg.inv(np.linalg.cholesky(S))
        except np.linalg.LinAlgError:
            nis = 0.0  # already perfectly correlated and equal in distribution: just drop
        else:
            w = Linv @ nu
            nis = float(w @ w)
            self._apply_whitened(HP, S, Linv, w)
        v = max(self._visible[keep], self._visible[drop])
        self._matched[keep] = min(v, self._matched[keep] + self._matched[drop])
        self._visible[keep] = v
        self._missed[keep] = min(self._missed[keep], self._missed[drop])
        nv = max(self._near_visible[keep], self._near_visible[drop])
        self._near_matched[keep] = min(nv, self._near_matched[keep] + self._near_matched[drop])
        self._near_visible[keep] = nv
        firsts = [int(f) for f in (self._near_first_ns[keep], self._near_first_ns[drop]) if f]
        self._near_first_ns[keep] = min(firsts) if firsts else 0
        self.marginalize_landmarks([drop])
        return nis

    def _record_visibility(self, visible: npt.NDArray[np.bool_], matched: list[int],
                           near: npt.NDArray[np.bool_] | None = None) -> bool:
        """Count one scan in the landmarks' visibility records (matched counts as visible;
        ``near``: predicted within ``landmark_near_range_m``); True if a landmark predicted
        visible was not matched (only then can one fail)."""
        n = visible.size
        vis = visible.copy()
        vis[matched] = True
        self._visible[:n] += vis
        self._matched[matched] += 1
        self._missed[:n] += vis
        self._missed[matched] = 0
        if near is not None:
            near_vis = near & vis
            self._near_visible[:n] += near_vis
            self._near_matched[matched] += near_vis[matched]
            first = self._near_first_ns[:n]
            first[near_vis & (first == 0)] = max(self._stamp_ns, 1)
        return int(np.count_nonzero(vis)) > len(matched)

    def _near_failing(self, min_visible: int | None = None) -> npt.NDArray[np.bool_]:
        """Per landmark: fails ``landmark_min_near_match_ratio`` (seen close, rarely matched)
        once predicted visible that close in ``min_visible`` scans (default
        ``landmark_min_visible``, and then also ``landmark_near_min_span_s`` after the first
        of them)."""
        c, n = self._cfg, self._n
        nv = self._near_visible[:n]
        if c.landmark_min_near_match_ratio <= 0.0:
            return np.zeros(n, dtype=bool)
        judged = nv >= (c.landmark_min_visible if min_visible is None else min_visible)
        if min_visible is None and c.landmark_near_min_span_s > 0.0:
            first = self._near_first_ns[:n]
            judged &= (first > 0) & (self._stamp_ns - first
                                     >= round(c.landmark_near_min_span_s * 1e9))
        return judged & (self._near_matched[:n] < c.landmark_min_near_match_ratio * nv)

    def _records(self) -> tuple[npt.NDArray[np.int64], ...]:
        """The per-landmark visibility records (views, in ``_RECORD_NAMES`` order)."""
        return tuple(getattr(self, name) for name in _RECORD_NAMES)

    def _remember_clutter(self, deleted: list[int]) -> None:
        """Keep where landmarks about to be deleted were, with the near rule on. Near evidence
        below the near match ratio (whichever rule deletes them) marks clutter: no new
        landmark is made within ``tentative_radius_m`` of it (the detector would take it for
        a rod again from afar). Any other deletion marks a suspect place: a new landmark
        there must be seen from closer than the laser was when it was deleted, evidence
        better than what condemned it (the hard hall deleted a 15 cm post by the match
        ratio 2.6 m from the laser, before its near record began, and mapped it again from
        4.8 m; far rods deleted at 7 m are mapped again as the robot comes closer). At most
        ``max_landmarks`` places, the oldest forgotten first."""
        c = self._cfg
        if not deleted or c.landmark_near_range_m <= 0.0 or c.landmark_min_near_match_ratio <= 0.0:
            return
        bad = self._near_failing(min_visible=1)
        idx = np.asarray(deleted, dtype=np.intp)
        pts = self._x[self._o + 2 * idx[:, None] + _PAIR]
        sx, sy = self._sensor()[:2]
        closer_than = np.where(bad[idx], 0.0, np.hypot(pts[:, 0] - sx, pts[:, 1] - sy))
        self._clutter = np.vstack((self._clutter, np.column_stack((pts, closer_than))))[
            -c.max_landmarks:]

    def clutter_places(self) -> FloatArray:
        """(k, 2) map positions of landmarks deleted as clutter (a copy)."""
        return self._clutter[self._clutter[:, 2] <= 0.0, :2].copy()

    def suspect_places(self) -> FloatArray:
        """(k, 3) landmarks deleted by another rule: x, y and the range from the laser at
        the deletion, which a new landmark there must be seen from closer than (a copy)."""
        return self._clutter[self._clutter[:, 2] > 0.0].copy()

    def place_memory(self) -> FloatArray:
        """(k, 3) clutter and suspect places: x, y and the range a new landmark there must
        be seen from closer than, 0 for clutter (a copy, for the compressed filter)."""
        return self._clutter.copy()

    def _refused_place(self, point: FloatArray, range_m: float) -> bool:
        """A new candidate at ``point`` seen from ``range_m`` is not mapped: within
        ``tentative_radius_m`` of a place it is not seen closer to than required."""
        mem = self._clutter
        if not mem.shape[0]:
            return False
        close = np.hypot(mem[:, 0] - point[0], mem[:, 1] - point[1]) < self._cfg.tentative_radius_m
        return bool(np.any(close & (range_m >= mem[:, 2])))

    def failing_landmarks(self) -> list[int]:
        """Landmarks whose visibility record fails (see ``landmark_min_match_ratio``,
        ``landmark_max_missed`` and ``landmark_min_near_match_ratio``): ghosts, outlier-born
        landmarks, objects that moved, clutter the detector took for a rod from afar."""
        c = self._cfg
        n = self._n
        vis, hit, miss = self._visible[:n], self._matched[:n], self._missed[:n]
        bad = (vis >= c.landmark_min_visible) & (hit < c.landmark_min_match_ratio * vis)
        if c.landmark_max_missed > 0:
            bad |= miss >= c.landmark_max_missed
        bad |= self._near_failing()
        return np.flatnonzero(bad).tolist()

    def merge_converged(self, candidates: Iterable[int]) -> int:
        """Merge landmarks closer than ``min_landmark_separation_m`` to one of ``candidates``.

        Of a pair, the landmark matched more often is kept. If the fusion's NIS exceeds
        ``new_landmark_chi2`` the two are distinct points closer than the sensor can tell
        apart: the other one is deleted without fusing. Returns the landmarks removed.
        """
        sep = self._cfg.min_landmark_separation_m
        if sep <= 0.0 or self._n < 2:
            return 0
        cand = sorted({int(j) for j in candidates})
        if not cand:
            return 0
        L = self._x[self._o: self.dim].reshape(-1, 2)
        diff = L[cand][:, None, :] - L[None, :, :]
        close = np.einsum("knc,knc->kn", diff, diff) < sep * sep
        if int(np.count_nonzero(close)) <= len(cand):  # only each candidate itself
            return 0
        cur = {j: j for j in cand}  # original → current index (−1: gone)
        removed = 0
        for u in sorted(cur):
            cu = cur[u]
            if cu < 0 or self._n < 2:
                continue
            lms = self.landmarks()
            dist = np.hypot(*(lms - lms[cu]).T)
            dist[cu] = np.inf
            near = int(np.argmin(dist))
            if dist[near] >= sep:
                continue
            keep, drop = (cu, near) if self._matched[cu] >= self._matched[near] else (near, cu)
            a, b = self._o + 2 * keep, self._o + 2 * drop
            nu = self._x[b:b + 2] - self._x[a:a + 2]
            Pd = (self._P[a:a + 2, a:a + 2] + self._P[b:b + 2, b:b + 2]
                  - self._P[a:a + 2, b:b + 2] - self._P[b:b + 2, a:a + 2])
            try:
                nis = float(nu @ np.linalg.solve(Pd, nu))
            except np.linalg.LinAlgError:
                nis = 0.0
            if nis <= self._cfg.new_landmark_chi2:
                self.fuse_landmarks(keep, drop)
            else:
                self.marginalize_landmarks([drop])
            removed += 1
            for v, cv in cur.items():
                cur[v] = -1 if cv == drop else (cv - 1 if cv > drop else cv)
        return removed

    def _tentative_static(self, index: int) -> bool:
        """A tentative seen over ``tentative_min_span_s`` whose sightings do not drift faster
        than ``tentative_max_speed_m_s`` (a moving object's do)."""
        c = self._cfg
        if c.tentative_min_span_s <= 0.0 and c.tentative_max_speed_m_s <= 0.0:
            return True
        span, speed = self.tentatives.span_and_speed(index)
        return span >= c.tentative_min_span_s and (
            c.tentative_max_speed_m_s <= 0.0 or speed <= c.tentative_max_speed_m_s)

    def observation_to_map(self, z: FloatArray) -> FloatArray:
        """(k, 2) (range, bearing) → (k, 2) map points at the current estimate."""
        sx, sy, _, _, yaw = self._sensor()
        phi = yaw + z[:, 1]
        return np.column_stack([sx + z[:, 0] * np.cos(phi), sy + z[:, 0] * np.sin(phi)])

    # --- one set of detections ---------------------------------------------------------------
    def associate_with_predictions(self, z: FloatArray
                                   ) -> tuple[Association, FloatArray, PairSystem | None]:
        """One-to-one association of (m, 2) observations at the current estimate (method
        ``association_method``), the predicted (range, bearing) of every landmark and the
        stacked model of the matches (JCBB: of all individually compatible pairs).

        JCBB runs over the individually compatible pairs (d² below the gate); with more
        than ``jcbb_max_pairs`` of them the scene is too large and nearest neighbour is
        used instead (method ``nn_fallback``; the batched update's joint gate still
        applies).
        """
        c = self._cfg
        gate, new = c.association_gate_chi2, c.new_landmark_chi2
        if self._n == 0:
            return (associate_nearest_neighbour(np.zeros((z.shape[0], 0)), gate, new),
                    np.zeros((0, 2)), None)
        zhat, HR, HL = self.predicted_observations()
        S = self.innovation_covariances(HR, HL)
        d2 = mahalanobis_table(z, zhat, S)
        pairs = compatible_pairs(d2, gate) if c.association_method == "jcbb" else None
        if pairs is None or pairs.shape[0] > c.jcbb_max_pairs:
            nn = associate_nearest_neighbour(d2, gate, new)
            if pairs is not None:
                nn = replace(nn, method="nn_fallback")
            if not (nn.matches and c.batch_update):
                return nn, zhat, None
            matched = np.array(nn.matches, dtype=np.intp)
            return nn, zhat, self.pair_system(z, matched, zhat, HR, HL)
        if not pairs.shape[0]:
            return associate_joint(d2, pairs, np.zeros((0, 2)), np.zeros((0, 0)), gate, new,
                                   c.jcbb_max_nodes), zhat, None
        system = self.pair_system(z, pairs, zhat, HR, HL)
        if system.is_perfect_matching():  # JCBB's answer if all pairs are jointly compatible
            M = pairs.shape[0]
            try:
                w = system.whitened(list(range(M)))[4]
            except np.linalg.LinAlgError:
                w = np.full(2 * M, np.inf)
            if float(w @ w) <= chi2_quantile_even_dof(gate_probability(gate), 2 * M):
                return associate_joint(d2, pairs, system.nu.reshape(-1, 2), system.S, gate,
                                       new, c.jcbb_max_nodes, chosen=list(range(M))), \
                    zhat, system
        assoc = associate_joint(d2, pairs, system.nu.reshape(-1, 2), system.S, gate, new,
                                c.jcbb_max_nodes, unique=c.jcbb_unique)
        return assoc, zhat, system

    def associate(self, z: FloatArray) -> Association:
        """:meth:`associate_with_predictions`, the association alone."""
        return self.associate_with_predictions(z)[0]

    def observe(self, z: npt.ArrayLike, stamp_s: float, allow_new: bool = True
                ) -> ObservationReport:
        """Associate, update and manage the map with one set of (range, bearing) detections.

        The matches are applied in one stacked update (``batch_update``; joint gate
        re-checked) or one at a time, each re-linearized and re-gated at the updated
        estimate. Every landmark's visibility record counts the scan (predicted visible
        at the prior estimate: in range, in the field of view, not occluded by a nearer
        landmark; matched). Then landmarks that converged closer than
        ``min_landmark_separation_m`` to an updated one are merged, and landmarks whose
        record fails are deleted (marginalized). New candidates go through the tentative
        list and enter the state after ``min_sightings`` sightings, initialized from the
        latest one. ``allow_new`` False (an inconsistent filter) freezes the map: no new
        landmarks (refused), no merges, no deletions.
        """
        c = self._cfg
        zz = np.asarray(z, dtype=float).reshape(-1, 2)
        valid = np.all(np.isfinite(zz), axis=1) & (zz[:, 0] >= _MIN_RANGE_M)
        refused = int(np.count_nonzero(~valid))
        zz = zz[valid]
        zz[:, 1] = wrap_angles(zz[:, 1])
        self.tentatives.expire(stamp_s, c.tentative_timeout_s)
        self._stamp_ns = round(stamp_s * 1e9)
        n0 = self._n
        assoc, zhat, system = self.associate_with_predictions(zz)
        visible = (predicted_visible(zhat, c.visibility_max_range_m, c.visibility_half_fov_rad,
                                     c.occlusion_radius_m, c.visibility_min_range_m)
                   if n0 else np.zeros(0, dtype=bool))
        rejected = len(assoc.rejected)
        updated: list[int] = []
        nis: list[float] = []
        if assoc.matches and c.batch_update and system is not None:
            rows = assoc.pairs if assoc.method.startswith("jcbb") else None
            kept, nis_kept = self.update_pairs(system, rows,
                                               gate_probability(c.association_gate_chi2))
            updated = [int(system.pairs[q, 1]) for q in kept]
            nis = list(nis_kept)
            rejected += len(assoc.matches) - len(kept)
        else:
            for i, j in assoc.matches:
                v, applied = self.update_gated(j, zz[i], c.association_gate_chi2)
                if applied:
                    updated.append(j)
                    nis.append(v)
                else:
                    rejected += 1
        established = self._matched[:n0] >= c.match_established_min
        est_seen = visible.copy()
        est_seen[updated] = True
        est_seen &= established
        est_matched = int(np.count_nonzero(established[updated])) if updated else 0
        near_mask = (zhat[:, 0] < c.landmark_near_range_m
                     if n0 and c.landmark_near_range_m > 0.0 else None)
        missed = bool(n0) and self._record_visibility(visible, updated, near_mask)
        if near_mask is not None and c.landmark_min_near_match_ratio > 0.0:
            # Clutter suspects (predicted within landmark_near_range_m, missed, matched there
            # in fewer than the near ratio so far: a table leg mapped from afar) are no
            # evidence that the filter is lost; the near rule judges them.
            suspect = near_mask & (self._near_matched[:n0]
                                   < c.landmark_min_near_match_ratio * self._near_visible[:n0])
            suspect[updated] = False
            est_seen &= ~suspect
        merged = deleted = 0
        if allow_new and self._n:
            merged = self.merge_converged(updated)
            if missed or merged:
                failing = self.failing_landmarks()
                self._remember_clutter(failing)
                self.marginalize_landmarks(failing)
                deleted = len(failing)
        ambiguous = len(assoc.ambiguous)
        initialized: list[int] = []
        tentative = clutter = 0
        if assoc.new and not allow_new:
            refused += len(assoc.new)
        elif assoc.new:
            cand = zz[list(assoc.new)]
            pts = self.observation_to_map(cand)
            lms = self.landmarks()
            seen: set[int] = set()
            for k in range(cand.shape[0]):
                near = lms.shape[0] and float(np.min(np.hypot(*(lms - pts[k]).T)))
                if lms.shape[0] and near < c.min_landmark_separation_m:
                    ambiguous += 1
                    continue
                if self._refused_place(pts[k], float(cand[k, 0])):
                    clutter += 1
                    continue
                t_idx, count = self.tentatives.sight(pts[k], stamp_s, exclude=seen)
                seen.add(t_idx)
                tentative += 1
                if (count >= c.min_sightings
                        and self.tentatives.span_s(t_idx) >= c.min_tentative_span_s
                        and self._tentative_static(t_idx)):
                    if self._n >= c.max_landmarks:
                        refused += 1
                        continue
                    self.tentatives.remove(t_idx)
                    seen = {s - 1 if s > t_idx else s for s in seen if s != t_idx}
                    initialized.append(self.add_landmark(cand[k]))
                    lms = self.landmarks()
        return ObservationReport(int(valid.size), tuple(updated), tuple(initialized), tentative,
                                 ambiguous, refused, tuple(nis), rejected, deleted, merged,
                                 assoc.method, clutter=clutter,
                                 established_visible=int(np.count_nonzero(est_seen)),
                                 established_matched=est_matched)
