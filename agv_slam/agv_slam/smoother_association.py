"""The numpy side of ``estimator: smoother`` (:mod:`agv_slam.smoother`): the covariance
bookkeeping between the smoother's tangent spaces and the EKF's map coordinates, the
stacked pair model JCBB decides on, and the post-fit residual test that takes a pairing back.

Pure numpy, no gtsam and no rclpy. The association itself is the one path of every
estimator, :func:`agv_slam.association.associate_scan` (JCBB, nearest neighbour), fed with
the observation model of Eq. (8) (:func:`agv_slam.observation_model.predict_range_bearing`)
at the smoothed estimate and its joint marginal covariance. Design notes: ``docs/design.md``
(smoother.py: the smoothing back end).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from agv_msgs_py.geometry import wrap_angles
from agv_slam.association import predicted_visible
from agv_slam.gaussian_update import PairSystem
from agv_slam.landmark_lifecycle import LandmarkLife
from agv_slam.motion_model import RobotBlock
from agv_slam.observation_model import detections_to_map, laser_in_map
from agv_slam.slam_config import SlamConfig

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

#: The relative-motion covariance of a between factor is floored at these variances
#: ([m²], [m²], [rad²]): two scans at one wheel state (no increment in between) would
#: otherwise give a singular noise model. (1e-4 m, 1e-4 rad)²: below a wheel-floor step.
BETWEEN_VARIANCE_FLOOR = (1e-8, 1e-8, 1e-8)


def rotation(theta: float) -> FloatArray:
    """2×2 rotation by ``theta`` [rad]."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array(((c, -s), (s, c)))


def tangent_to_map(theta: float) -> FloatArray:
    """``G`` with ``δ(X, Y, θ) = G δξ`` for a Pose2 at heading ``theta`` perturbed in its
    local tangent space ``δξ`` (gtsam's convention: body-frame x, y, then θ)."""
    G = np.eye(3)
    G[:2, :2] = rotation(theta)
    return G


def block_of(pose: FloatArray, cov: FloatArray) -> RobotBlock:
    """(X, Y, θ) and a 3×3 covariance as the EKF's plain robot block (upper triangle)."""
    c = 0.5 * (cov + cov.T)
    return (float(pose[0]), float(pose[1]), float(pose[2]), float(c[0, 0]), float(c[0, 1]),
            float(c[0, 2]), float(c[1, 1]), float(c[1, 2]), float(c[2, 2]))


def block_cov(b: RobotBlock) -> FloatArray:
    """The symmetric 3×3 covariance of a plain robot block."""
    return np.array(((b[3], b[4], b[5]), (b[4], b[6], b[7]), (b[5], b[7], b[8])))


def between_covariance(rel: RobotBlock) -> FloatArray:
    """Covariance of a between factor in gtsam's tangent space at its end pose.

    ``rel`` is the motion since the last key, integrated with the EKF's Eq. (7) from
    (0, 0, 0) with zero covariance: pose and covariance in the key's frame. The end pose
    perturbed locally moves by ``G(Δθ) δξ`` there, so ``Σ_ξ = G⁻¹ Σ G⁻ᵀ`` (floored:
    :data:`BETWEEN_VARIANCE_FLOOR`)."""
    Gi = tangent_to_map(rel[2]).T  # G is orthogonal
    cov = Gi @ block_cov(rel) @ Gi.T
    cov = 0.5 * (cov + cov.T)
    cov[np.diag_indices(3)] += BETWEEN_VARIANCE_FLOOR
    return cov


def composed_cross(key_pose: FloatArray, pose: FloatArray) -> FloatArray:
    """∂(current pose)/∂(key pose) in map coordinates when the current pose is the key
    moved by a fixed body-frame motion: ``[[1, 0, −ΔY], [0, 1, ΔX], [0, 0, 1]]`` (Eq. 7's
    ``A_x`` over the whole motion since the key)."""
    J = np.eye(3)
    J[0, 2] = -(pose[1] - key_pose[1])
    J[1, 2] = pose[0] - key_pose[0]
    return J


def laser_to_body(z: FloatArray, mount: tuple[float, float, float], R: FloatArray
                  ) -> tuple[FloatArray, FloatArray]:
    """(k, 2) laser (range, bearing) → the same points' (range, bearing) from base_link and
    their 2×2 covariances (k, 2, 2), to first order (``J R Jᵀ``): the laser mount of Eq. (8)
    composed into the measurement, so that gtsam's ``BearingRangeFactor2D`` on the robot
    pose models it (the Python wrapper has no ``body_P_sensor``)."""
    mx, my, myaw = mount
    r, b = z[:, 0], z[:, 1]
    phi = b + myaw
    px, py = mx + r * np.cos(phi), my + r * np.sin(phi)
    rb = np.hypot(px, py)
    out = np.column_stack((rb, np.arctan2(py, px)))
    # ∂p/∂(r, b) = R(yaw) [[cos b, −r sin b], [sin b, r cos b]] = [[cos φ, −r sin φ], ...]
    E = np.empty((z.shape[0], 2, 2))
    E[:, 0, 0], E[:, 0, 1] = np.cos(phi), -r * np.sin(phi)
    E[:, 1, 0], E[:, 1, 1] = np.sin(phi), r * np.cos(phi)
    D = np.empty((z.shape[0], 2, 2))
    q = rb * rb
    D[:, 0, 0], D[:, 0, 1] = px / rb, py / rb
    D[:, 1, 0], D[:, 1, 1] = -py / q, px / q
    J = D @ E
    cov = J @ R @ J.transpose(0, 2, 1)
    return out, 0.5 * (cov + cov.transpose(0, 2, 1))


def innovation_covariances(P: FloatArray, HR: FloatArray, HL: FloatArray, R: FloatArray
                           ) -> FloatArray:
    """``S_j = H_j P_jj H_jᵀ + R`` for every landmark j of a (3 + 2n)² covariance ``P``
    over (X, Y, θ, landmarks) in map coordinates (the EKF's layout)."""
    n = HL.shape[0]
    cols = np.empty((n, 5), dtype=np.intp)
    cols[:, :3] = (0, 1, 2)
    cols[:, 3] = 3 + 2 * np.arange(n)
    cols[:, 4] = cols[:, 3] + 1
    Pjj = P[cols[:, :, None], cols[:, None, :]]
    H = np.concatenate((HR, HL), axis=2)
    S = H @ Pjj @ H.transpose(0, 2, 1)
    S = 0.5 * (S + S.transpose(0, 2, 1))
    return S + R


def pair_system(z: FloatArray, pairs: IntArray, zhat: FloatArray, HR: FloatArray,
                HL: FloatArray, P: FloatArray, R: FloatArray) -> PairSystem:
    """The stacked model of (detection, landmark) ``pairs`` at the smoothed estimate: the
    EKF's :meth:`agv_slam.ekf.EkfSlam.pair_system` on the joint marginal ``P`` (robot then
    landmarks, map coordinates); ``S`` is the joint innovation covariance JCBB gates on."""
    M = pairs.shape[0]
    det, lm = pairs[:, 0], pairs[:, 1]
    uniq, t = np.unique(lm, return_inverse=True)
    cols = np.concatenate((np.arange(3), (3 + 2 * uniq[:, None] + (0, 1)).reshape(-1)))
    H = np.zeros((2 * M, cols.size))
    H[:, :3] = HR[lm].reshape(2 * M, 3)
    for p in range(M):
        H[2 * p:2 * p + 2, 3 + 2 * t[p]:5 + 2 * t[p]] = HL[lm[p]]
    HP = H @ P[cols, :]
    S = HP[:, cols] @ H.T
    S = 0.5 * (S + S.T)
    S += np.kron(np.eye(M), R)
    nu = z[det] - zhat[lm]
    nu[:, 1] = np.remainder(nu[:, 1] + math.pi, 2.0 * math.pi) - math.pi
    return PairSystem(pairs, cols, H, HP, nu.reshape(-1), S)


def residual_d2(z: FloatArray, zhat: FloatArray, R: FloatArray) -> FloatArray:
    """Post-fit squared Mahalanobis residuals ``(z − ẑ)ᵀ R⁻¹ (z − ẑ)`` of (k, 2) range-bearing
    measurements against their predictions at the smoothed estimate (bearings wrapped).

    A correct pairing's post-fit residual has a covariance below R (the estimate absorbed
    part of it), so against the χ²(2) gate this test is conservative; a wrong pairing held
    off by the robust kernel leaves its residual in full."""
    nu = z - zhat
    nu[:, 1] = wrap_angles(nu[:, 1])
    Ri = np.linalg.inv(R)
    return np.einsum("ki,ij,kj->k", nu, Ri, nu)


def predict_pairs(poses: FloatArray, points: FloatArray, mount: tuple[float, float, float]
                  ) -> FloatArray:
    """Eq. (8) row by row: the (range, bearing) of ``points[k]`` (k, 2) seen by the laser
    of the robot at ``poses[k]`` (k, 3) (vectorized over the window's measurements)."""
    mx, my, myaw = mount
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    dx = points[:, 0] - (poses[:, 0] + c * mx - s * my)
    dy = points[:, 1] - (poses[:, 1] + s * mx + c * my)
    return np.column_stack((np.hypot(dx, dy),
                            wrap_angles(np.arctan2(dy, dx) - poses[:, 2] - myaw)))


def confirm_candidates(life: LandmarkLife, c: SlamConfig, xy: FloatArray, zz: FloatArray,
                       new: tuple[int, ...], pose: FloatArray, stamp_s: float,
                       allow_new: bool, ambiguous: int, refused: int
                       ) -> tuple[list[tuple[int, FloatArray, float]], int, int, int]:
    """The tentative list of :mod:`agv_slam.landmark_lifecycle` for the unpaired detections
    ``new`` of ``zz`` seen from ``pose`` (as the EKF's ``observe_scan``; ``xy`` the map):
    returns the confirmed ones (detection, map point, log-odds) and the ambiguous,
    tentative and refused counts."""
    out: list[tuple[int, FloatArray, float]] = []
    if new and not allow_new:
        return out, ambiguous, 0, refused + len(new)
    sighted: dict[int, int] = {}
    if new:
        rows, close = life.sight_candidates(
            detections_to_map(pose, zz[list(new)], c.robot.laser_mount_pose), xy, stamp_s)
        sighted = {t_idx: new[k] for t_idx, k in rows.items()}
        ambiguous += close
    if not allow_new:
        return out, ambiguous, len(sighted), refused
    sx, sy, _, _, yaw = laser_in_map(pose, c.robot.laser_mount_pose)
    life.look_at_tentatives(np.array((sx, sy, yaw)), set(sighted), stamp_s,
                            c.landmarks.half_fov_rad)
    added = set()
    for t_idx in sorted(sighted):
        if not life.confirmed(t_idx):
            continue
        if xy.shape[0] + len(out) >= c.landmarks.max_count:
            refused += 1
            continue
        i = sighted[t_idx]
        pt = detections_to_map(pose, zz[i:i + 1], c.robot.laser_mount_pose)[0]
        out.append((i, pt, float(life.tentatives.log_odds[t_idx])))
        added.add(t_idx)
    if added:
        life.tentatives.keep([t for t in range(len(life.tentatives)) if t not in added])
    return out, ambiguous, len(sighted), refused


def key_joint_to_current(C: FloatArray, key_pose: FloatArray, pose: FloatArray) -> FloatArray:
    """The joint marginal ``C`` of the last key (gtsam tangent space) and landmarks (map),
    as the joint of the current ``pose`` and those landmarks in map coordinates: the key's
    block rotated into the map (``G``), then moved by the motion since (``A_x`` of Eq. 7
    over it). The pose block is left for the caller (the propagated robot block)."""
    T = np.eye(C.shape[0])
    T[:3, :3] = composed_cross(key_pose, pose) @ tangent_to_map(float(key_pose[2]))
    P = T @ C @ T.T
    P[:3, :3] = 0.0
    return P


def match_nis(z: FloatArray, zhat: FloatArray, S: FloatArray,
              matches: tuple[tuple[int, int], ...]) -> tuple[float, ...]:
    """``νᵀ S⁻¹ ν`` of each (detection, landmark) match (bearings wrapped): the NIS the
    consistency monitor tests, as the EKF reports it."""
    out = []
    for i, j in matches:
        nu = z[i] - zhat[j]
        nu[1] = math.remainder(float(nu[1]), 2.0 * math.pi)
        out.append(float(nu @ np.linalg.solve(S[j], nu)))
    return tuple(out)


def record_looks(life: LandmarkLife, c: SlamConfig, zhat: FloatArray, updated: list[int],
                 stamp_s: float) -> tuple[int, int, float, bool]:
    """One scan's looks at the map (predicted ``zhat`` of every landmark; ``updated`` the
    matched ones) for the existence evidence, as the EKF's ``observe_scan``: returns the
    established landmarks predicted visible (matched counted in), how many matched, their
    map evidence (``EvidenceModel.map_match_evidence``), and whether one predicted visible
    was missed."""
    n = zhat.shape[0]
    if not n:
        return 0, 0, 0.0, False
    lm = c.landmarks
    visible = predicted_visible(zhat, lm.max_range_m, lm.half_fov_rad, lm.occlusion_radius_m,
                                lm.min_range_m)
    seen, matched, evidence = life.established_looks(visible, updated, zhat[:, 0])
    missed = life.record_scan(visible, updated, zhat[:, 0], stamp_s)
    return seen, matched, evidence, missed
