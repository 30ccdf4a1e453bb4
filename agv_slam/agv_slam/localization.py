"""Localization on a fixed landmark map: a robot-only EKF (3 states), O(n) per update.

Pure numpy. The same motion model as :class:`agv_slam.ekf.EkfSlam` and the interface the
pipeline uses of it, so :class:`agv_slam.slam_pipeline.SlamPipeline` runs either. Without a
trusted start pose it relocalizes globally (:mod:`agv_slam.relocalization`) from the first
scans. A start pose (``initial_*``, ``/initialpose``) is tracked from at once when its
covariance lets the association resolve the map (:meth:`Localizer.trackable`); a wider one
is the prior of a global relocalization. Design notes: ``docs/maps.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from agv_msgs_py.geometry import wrap_angle, wrap_angles
from agv_slam.association import (
    associate_scan,
    gate_probability,
    joint_nis,
    predicted_visible,
)
from agv_slam.ekf import SlamError
from agv_slam.gaussian_update import Whitened, apply_whitened, jointly_gated
from agv_slam.landmark_evidence import EvidenceModel, OnMapEvidence
from agv_slam.map_file import LandmarkMap
from agv_slam.map_maintenance import ObservationReport
from agv_slam.motion_model import Block, CalibratedBlock, RobotBlock, WheelMotion
from agv_slam.observation_model import predict_range_bearing, valid_detections
from agv_slam.relocalization import (
    FIRST_SCAN_VOTES,
    MAX_VOTES_PER_SCAN,
    VOTES_PER_S,
    ConstellationMatcher,
    Relocalization,
    RelocalizationParams,
    RelocalizationSearch,
)
from agv_slam.slam_config import SlamConfig

FloatArray = npt.NDArray[np.float64]

#: Position / yaw standard deviation of a pose that is not known (relocalization pending).
UNKNOWN_SIGMA_XY_M = 100.0
UNKNOWN_SIGMA_YAW_RAD = math.pi


def relocalization_params(c: SlamConfig) -> RelocalizationParams:
    """The matcher's parameters from the ``ekf_slam`` config."""
    return RelocalizationParams(
        range_sigma_m=c.noise.range_sigma_m, bearing_sigma_rad=c.noise.bearing_sigma_rad,
        laser_mount=c.robot.laser_mount_pose, max_range_m=c.landmarks.max_range_m,
        half_fov_rad=c.landmarks.half_fov_rad, occlusion_radius_m=c.landmarks.occlusion_radius_m,
        min_inliers=c.map.relocalization_min_matches, probability=c.consistency.nis_probability,
        ambiguity_margin=c.map.relocalization_ambiguity_margin)


@dataclass(frozen=True)
class _StackedPairs:
    """The localizer's stacked model of (detection, landmark) pairs at the estimate ``P``
    (a PairModel for the association, whitenable for the joint gate and the update)."""

    H: FloatArray  # (2M, 3)
    nu: FloatArray  # (2M,)
    S: FloatArray  # (2M, 2M)
    P: FloatArray  # (3, 3) the robot covariance it was built at

    def joint_nis(self) -> float:
        try:
            return joint_nis(self.S, self.nu)[0]
        except np.linalg.LinAlgError:
            return math.inf

    def whitened(self, rows: list[int]) -> Whitened:
        r2 = (2 * np.asarray(rows, dtype=np.intp)[:, None] + (0, 1)).reshape(-1)
        S, nu = self.S[np.ix_(r2, r2)], self.nu[r2]
        Linv = np.linalg.inv(np.linalg.cholesky(S))
        return S, self.H[r2] @ self.P, nu, Linv, Linv @ nu


def relative_pose(a: FloatArray, b: FloatArray) -> FloatArray:
    """Pose ``b`` in the frame of pose ``a`` (both (x, y, θ) in one frame): ``a⁻¹ ⊕ b``."""
    c, s = math.cos(float(a[2])), math.sin(float(a[2]))
    dx, dy = float(b[0] - a[0]), float(b[1] - a[1])
    return np.array([c * dx + s * dy, -s * dx + c * dy, wrap_angle(float(b[2] - a[2]))])


def compose(a: FloatArray, d: FloatArray) -> FloatArray:
    """Pose ``a ⊕ d``: the motion ``d`` (in ``a``'s frame) applied at ``a``."""
    c, s = math.cos(float(a[2])), math.sin(float(a[2]))
    return np.array([float(a[0]) + c * float(d[0]) - s * float(d[1]),
                     float(a[1]) + s * float(d[0]) + c * float(d[1]),
                     wrap_angle(float(a[2] + d[2]))])


def smallest_spacing(landmarks: FloatArray, tree: Any) -> float:
    """The smallest distance between two landmarks of an (n, 2) map [m] (inf below 2);
    ``tree``: their k-d tree (scipy's cKDTree)."""
    if landmarks.shape[0] < 2:
        return math.inf
    d, _ = tree.query(landmarks, k=2)
    return float(np.min(d[:, 1]))


#: Maps above this many landmarks are indexed (k-d tree) so that tracking predicts only the
#: landmarks a scan can involve (:meth:`Localizer._near`); below, all of them (cheaper).
NEAR_INDEX_MIN_LANDMARKS = 64


class Localizer:
    """Robot pose (x, y, θ) and its 3×3 covariance against the landmarks of a fixed map."""

    def __init__(self, config: SlamConfig, landmark_map: LandmarkMap) -> None:
        self._cfg = config
        self._motion = WheelMotion.of(config.robot, config.noise)  # Eq. (7)
        self._index_map(landmark_map)
        self._x = np.zeros(3)
        self._P = np.zeros((3, 3))
        self._scratch = np.empty((3, 3))  # apply_whitened's buffer
        self.localized = False
        self.last_relocalization: Relocalization | None = None
        self.relocalizations = 0  # poses found globally
        #: (scans, seconds of stamps) from the first scan without a pose to the last
        #: relocalization's success
        self.relocalization_time: tuple[int, float] | None = None
        self._unknown_since: tuple[int, float] | None = None  # (scans seen, first stamp)
        self._candidate: FloatArray | None = None  # found, awaiting confirmation
        self._search: RelocalizationSearch | None = None  # a scan being matched
        self._search_stamp_s: float | None = None  # the previous scan's stamp while unknown
        self._search_credit = 0.0  # votes of budget carried to the next scan (< 0: a debt)
        self._search_odom = np.zeros(3)  # the (dead-reckoned) pose at that scan
        self._confirmed = 0
        self._evidence = EvidenceModel(config.landmarks)
        #: log-odds that the pose is on the map: at its lost threshold, relocalize
        self.on_map = OnMapEvidence(config.landmarks, config.consistency.look_interval_s)
        self._prior_mean = np.array([config.initial_x_m, config.initial_y_m,
                                     config.initial_yaw_rad])
        self._prior_cov: FloatArray | None = None
        self.reset()

    # --- the EkfSlam interface the pipeline uses -----------------------------------------------
    @property
    def config(self) -> SlamConfig:
        return self._cfg

    def set_config(self, config: SlamConfig) -> None:
        self._cfg = config
        self._motion = WheelMotion.of(config.robot, config.noise)
        self._matcher.params = relocalization_params(config)
        self._evidence = EvidenceModel(config.landmarks)
        self.on_map.look_interval_s = config.consistency.look_interval_s

    @property
    def n_landmarks(self) -> int:
        return int(self._L.shape[0])

    # --- the Estimator interface (agv_slam.estimator) ----------------------------------------
    @property
    def estimates_map(self) -> bool:
        return False

    def map_snapshot(self, stamp_ns: int, pose: FloatArray | None) -> LandmarkMap:
        """The fixed map as it was loaded (its own stamp and parameters), with ``pose``."""
        m = self.map
        return LandmarkMap(m.landmarks, m.covariance, m.frame_id, m.stamp_ns, m.parameters, pose)

    def load_map(self, landmark_map: LandmarkMap) -> None:
        """Localize on ``landmark_map`` from now on (the relocalization index rebuilt)."""
        if landmark_map is self.map:
            return
        self._index_map(landmark_map)

    def _index_map(self, landmark_map: LandmarkMap) -> None:
        """The map, its relocalization index and the k-d tree of :meth:`_near`."""
        self.map = landmark_map
        self._L = np.array(landmark_map.landmarks)
        self._Sigma = landmark_map.marginals()
        self._matcher = ConstellationMatcher(self._L, self._Sigma, relocalization_params(self._cfg))
        # the relocalization index's k-d tree serves the spacing and the near landmarks too
        self._spacing_m = smallest_spacing(self._L, self._matcher.tree)
        # trace bounds a 2x2 marginal's largest eigenvalue
        self._sigma_l_max = float(np.max(np.trace(self._Sigma, axis1=1, axis2=2))) \
            if self._L.shape[0] and self._cfg.map.landmark_covariance else 0.0
        self._tree = (self._matcher.tree if self._L.shape[0] > NEAR_INDEX_MIN_LANDMARKS
                      else None)

    def _near(self, z: FloatArray) -> npt.NDArray[np.intp] | None:
        """The landmarks a scan's association and visibility can involve (sorted), or None
        for all of them. A landmark paired with detection (r, b) has ``d² ≥ ν_r² / S_rr``
        (Cauchy-Schwarz) with ``S_rr ≤ tr(P)(1 + |m|²) + max tr Σ_j + σ_r²`` (``m``: the
        laser mount; ``|∂r/∂θ| ≤ |m|``), so within the gate (or the new-landmark threshold,
        which decides new against ambiguous) its predicted range is at most ``max r +
        √(T S_rr)``; the visible ones are within ``landmarks.max_range_m``; both from the
        laser, at most ``|m|`` from the robot. The same pairs, decisions and evidence as
        over the whole map."""
        if self._tree is None:
            return None
        c = self._cfg
        mx, my, _ = c.robot.laser_mount_pose
        m2 = mx * mx + my * my
        reach = c.landmarks.max_range_m
        if z.shape[0]:
            T = max(c.association.gate_chi2, c.association.new_landmark_chi2)
            s_rr = (float(np.trace(self._P)) * (1.0 + m2) + self._sigma_l_max
                    + c.noise.range_sigma_m ** 2)
            reach = max(reach, float(z[:, 0].max()) + math.sqrt(T * s_rr))
        idx = self._tree.query_ball_point(self._x[:2], reach + math.sqrt(m2) + 1e-6)
        if len(idx) == self._L.shape[0]:
            return None
        return np.array(sorted(idx), dtype=np.intp)

    def reseat_robot(self, pose: npt.ArrayLike, covariance: npt.ArrayLike) -> None:
        """:meth:`set_pose` (the map is fixed: nothing else to decorrelate)."""
        self.set_pose(pose, covariance)

    @property
    def x(self) -> FloatArray:
        return self._x

    @property
    def P(self) -> FloatArray:
        return self._P

    def pose(self) -> FloatArray:
        return self._x.copy()

    def pose_covariance(self) -> FloatArray:
        return self._P.copy()

    def landmarks(self) -> FloatArray:
        return self._L.copy()

    def landmark_covariances(self) -> FloatArray:
        return self._Sigma.copy()

    def reset(self, pose: npt.ArrayLike | None = None,
              covariance: npt.ArrayLike | None = None) -> None:
        """Robot at ``pose`` with ``covariance`` (default: ``initial_*``, ``initial_sigma_*``),
        as :meth:`set_pose` takes it; the map is kept."""
        c = self._cfg
        self._unknown_since = None
        self.set_pose(c.initial_pose() if pose is None else pose,
                      c.initial_covariance() if covariance is None else covariance)

    def trackable(self, covariance: npt.ArrayLike) -> bool:
        """Whether a pose this uncertain can be tracked from at once: a landmark at the
        sensor's range moves by σ_xy + r_max·σ_θ (σ_xy the position covariance's largest
        axis), and that, at the association gate (√gate_chi2 of it), stays under half the
        map's smallest landmark spacing, so each detection's gate holds its own landmark only.
        A wider pose is searched for (global relocalization) with it as the prior."""
        cov = np.asarray(covariance, dtype=float).reshape(3, 3)
        c = self._cfg
        sigma_xy = math.sqrt(max(float(np.linalg.eigvalsh(0.5 * (cov[:2, :2] + cov[:2, :2].T))[-1]), 0.0))
        sigma_yaw = math.sqrt(max(float(cov[2, 2]), 0.0))
        spread = math.sqrt(c.association.gate_chi2) * (sigma_xy + c.landmarks.max_range_m * sigma_yaw)
        return spread < 0.5 * self._spacing_m

    def set_pose(self, pose: npt.ArrayLike, covariance: npt.ArrayLike) -> bool:
        """A start pose (``/initialpose``, the parameters), always taken (True): tracked from
        at once if :meth:`trackable`, else the prior of a global relocalization (not
        localized until it has found and confirmed the pose)."""
        p = np.asarray(pose, dtype=float).reshape(3)
        cov = np.asarray(covariance, dtype=float).reshape(3, 3)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(cov))):
            raise SlamError("pose or covariance is not finite", pose=p.tolist())
        if not self.trackable(cov):
            self._prior_mean = p.copy()
            self._prior_mean[2] = wrap_angle(float(p[2]))
            self._prior_cov = 0.5 * (cov + cov.T)
            self.on_map.reset()
            self._set_unknown()
            return True
        self._x = p.copy()
        self._x[2] = wrap_angle(float(p[2]))
        self._P = 0.5 * (cov + cov.T)
        self.localized = True
        self._candidate, self._confirmed = None, 0
        self.on_map.reset()
        self._unknown_since = None
        self._search = None
        return True

    def _set_unknown(self) -> None:
        self._candidate, self._confirmed = None, 0
        self._search = None
        self._search_stamp_s = None
        self._search_credit = 0.0
        self._x = self._prior_mean.copy()
        self._P = np.diag([UNKNOWN_SIGMA_XY_M ** 2, UNKNOWN_SIGMA_XY_M ** 2,
                           UNKNOWN_SIGMA_YAW_RAD ** 2])
        self.localized = False

    def robot_block(self) -> RobotBlock:
        X, Y, th = self._x.tolist()
        (p00, p01, p02), (_, p11, p12), (_, _, p22) = self._P.tolist()
        return (X, Y, th, p00, p01, p02, p11, p12, p22)

    def predict_block(self, b: Block, d_phi_r: float, d_phi_l: float) -> RobotBlock:
        """The robot block after the increments (as :meth:`EkfSlam.predict_block`)."""
        if isinstance(b, CalibratedBlock):
            raise SlamError("localization estimates no odometry calibration states")
        return self._motion.plain(b, d_phi_r, d_phi_l)[0]

    def odometry_scales(self) -> None:
        """No odometry calibration in localization mode (the nominal geometry)."""
        return None

    def odometry_scale_sigmas(self) -> None:
        return None

    def predict(self, d_phi_r: float, d_phi_l: float) -> None:
        if not (math.isfinite(d_phi_r) and math.isfinite(d_phi_l)):
            raise SlamError("non-finite wheel increment", d_phi_r=d_phi_r, d_phi_l=d_phi_l)
        if not self.localized:  # the prior moves with the odometry
            px, py, pth = self._prior_mean.tolist()
            b: RobotBlock = (px, py, pth, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            self._prior_mean = np.array(self.predict_block(b, d_phi_r, d_phi_l)[:3])
        X, Y, th, p00, p01, p02, p11, p12, p22 = self.predict_block(
            self.robot_block(), d_phi_r, d_phi_l)
        self._x[:] = (X, Y, th)
        self._P[:] = ((p00, p01, p02), (p01, p11, p12), (p02, p12, p22))

    # --- observations -------------------------------------------------------------------------
    def _innovation(self, zhat: FloatArray, HR: FloatArray, HL: FloatArray,
                    near: npt.NDArray[np.intp] | None = None) -> tuple[FloatArray, FloatArray]:
        """Per landmark (of ``near``; None: all): S_j = H_R P H_Rᵀ + R (+ H_L Σ_j H_Lᵀ) and
        the landmark term alone."""
        c = self._cfg
        Sigma = self._Sigma if near is None else self._Sigma[near]
        land = (HL @ Sigma @ HL.transpose(0, 2, 1) if c.map.landmark_covariance
                else np.zeros((zhat.shape[0], 2, 2)))
        S = HR @ self._P @ HR.transpose(0, 2, 1) + land
        S[:, 0, 0] += c.noise.range_sigma_m ** 2
        S[:, 1, 1] += c.noise.bearing_sigma_rad ** 2
        return 0.5 * (S + S.transpose(0, 2, 1)), land

    def _pair_model(self, z: FloatArray, pairs: npt.NDArray[np.intp], zhat: FloatArray,
                    HR: FloatArray, land: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Stacked H (2M×3), ν (2M,) and joint S (2M×2M) of (detection, landmark) pairs:
        the robot term couples every pair; a landmark's own term couples pairs that share it."""
        c = self._cfg
        M = pairs.shape[0]
        det, lm = pairs[:, 0], pairs[:, 1]
        H = HR[lm].reshape(2 * M, 3)
        S = H @ self._P @ H.T
        same = lm[:, None] == lm[None, :]
        blocks = land[lm]  # (M, 2, 2)
        for p, q in np.argwhere(same).tolist():
            S[2 * p:2 * p + 2, 2 * q:2 * q + 2] += blocks[p]
        S.ravel()[:: 2 * M + 1] += np.tile((c.noise.range_sigma_m ** 2, c.noise.bearing_sigma_rad ** 2), M)
        nu = z[det] - zhat[lm]
        nu[:, 1] = wrap_angles(nu[:, 1])
        return H, nu.reshape(-1), 0.5 * (S + S.T)

    def _stacked(self, z: FloatArray, pairs: npt.NDArray[np.intp], zhat: FloatArray,
                 HR: FloatArray, land: FloatArray) -> _StackedPairs:
        return _StackedPairs(*self._pair_model(z, pairs, zhat, HR, land), self._P)

    def observe(self, z: npt.ArrayLike, stamp_s: float, allow_new: bool = True
                ) -> ObservationReport:
        """Relocalize (not localized yet) or track: associate with the fixed landmarks (JCBB
        or NN, as ``association_method``), one stacked update with the joint gate. Never adds,
        merges or deletes a landmark (``allow_new`` has no effect)."""
        c = self._cfg
        zz, refused = valid_detections(z)
        n_detections = zz.shape[0] + refused
        if not self.localized:
            n, t0 = self._unknown_since or (0, stamp_s)
            self._unknown_since = (n + 1, t0)
            if self._candidate is None:  # no pose at all: match the scan against the map
                self._relocalize(zz, stamp_s)
                self._note_localized(stamp_s)
                return ObservationReport(n_detections, (), (), 0, 0, refused, (), 0, 0, 0,
                                         "relocalization")
        near = self._near(zz)
        L = self._L if near is None else self._L[near]
        zhat, HR, HL = predict_range_bearing(self._x, L, c.robot.laser_mount_pose)
        S, land = self._innovation(zhat, HR, HL, near)
        assoc, _ = associate_scan(
            zz, zhat, S, lambda pairs: self._stacked(zz, pairs, zhat, HR, land), c.association)
        matches = list(assoc.matches)
        method, rejected, ambiguous = assoc.method, len(assoc.rejected), len(assoc.ambiguous)
        nis: list[float] = []
        updated: list[int] = []
        if matches:
            system = self._stacked(zz, np.array(matches, dtype=np.intp), zhat, HR, land)
            try:
                chosen = jointly_gated(system, list(range(len(matches))),
                                       gate_probability(c.association.gate_chi2))
            except np.linalg.LinAlgError as exc:
                raise SlamError("innovation covariance not positive definite",
                                pairs=matches) from exc
            kept = [] if chosen is None else chosen[0]
            rejected += len(matches) - len(kept)
            if chosen is not None and kept:
                Sk, HP, _nu, Linv, w = chosen[1]
                apply_whitened(self._x, self._P, self._scratch, 3, HP, Sk, Linv, w, joseph=True)
                nis = (w.reshape(-1, 2) ** 2).sum(axis=1).tolist()
                updated = [matches[q][1] for q in kept]  # indices into L
        if not self.localized:  # a candidate pose: confirmed by scans that it explains
            if len(updated) >= c.map.relocalization_min_matches:
                self._confirmed += 1
                if self._confirmed >= c.map.relocalization_confirmations:
                    self._take_candidate()
                    self._note_localized(stamp_s)
            else:
                self._set_unknown()
            return ObservationReport(n_detections, self._map_indices(updated, near), (), 0,
                                     ambiguous, refused + len(assoc.new), tuple(nis), rejected,
                                     0, 0, method)
        visible = predicted_visible(zhat, c.landmarks.max_range_m, c.landmarks.half_fov_rad,
                                    c.landmarks.occlusion_radius_m, c.landmarks.min_range_m)
        seen = visible.copy()  # every map landmark is established; matched ones count in
        seen[updated] = True
        evidence = self._evidence.seen_evidence(zhat[:, 0], seen, updated)
        # as the monitor's: a set without detections is no evidence either way
        if n_detections and self.on_map.add(evidence, stamp_s):
            # the prior: where it was lost, as wide as the configured start's (unknown if
            # that was a pose to track from)
            start = self._cfg.initial_covariance()
            self._prior_mean = self._x.copy()
            self._prior_cov = None if self.trackable(start) else start
            self._set_unknown()  # relocalize from the next scan on
        return ObservationReport(n_detections, self._map_indices(updated, near), (), 0,
                                 ambiguous, refused + len(assoc.new), tuple(nis), rejected, 0, 0,
                                 method, int(np.count_nonzero(seen)), len(updated),
                                 map_evidence=evidence)

    @staticmethod
    def _map_indices(rows: list[int], near: npt.NDArray[np.intp] | None) -> tuple[int, ...]:
        """Rows of the landmarks of :meth:`_near` → map landmark indices."""
        return tuple(rows) if near is None else tuple(near[rows].tolist())

    # --- global relocalization ------------------------------------------------------------------
    def relocalization_prior(self) -> tuple[FloatArray, FloatArray] | None:
        """The start pose that was too wide to track from (``initial_*``, ``/initialpose``),
        or the pose where the filter was lost, moved by the odometry since, with its
        covariance (None: anywhere)."""
        if self._prior_cov is None:
            return None
        return self._prior_mean.copy(), self._prior_cov.copy()

    def relocalize(self) -> None:
        """Forget the pose: a global relocalization, no prior, from the next scan on."""
        self._prior_cov = None
        self.on_map.reset()
        self._unknown_since = None
        self._set_unknown()

    def _relocalize(self, z: FloatArray, stamp_s: float) -> None:
        """Match a scan against the map, :data:`VOTES_PER_S` votes per second of stamps
        since the previous scan (at most :data:`MAX_VOTES_PER_SCAN`): a search started on
        one scan goes on over the next ones (the same decision as all at once) and its pose
        is carried to the current scan by the odometry since. A pose found is a candidate:
        tracked from the next scan on, taken after ``relocalization_confirmations`` scans
        (this one counted) whose update matched at least ``relocalization_min_matches``
        landmarks."""
        last, self._search_stamp_s = self._search_stamp_s, stamp_s
        if self._search is None:
            self._search = self._matcher.start(z, self.relocalization_prior())
            self._search_odom = self._x.copy()  # where the odometry had the robot then
        dt = stamp_s - last if last is not None else math.nan
        share = VOTES_PER_S * dt if dt > 0.0 else FIRST_SCAN_VOTES  # NaN: no previous scan
        # what earlier scans left unspent (an operation waits for the next scan rather than
        # pass a scan's budget) or overspent (the first one always runs) carries over
        budget = min(MAX_VOTES_PER_SCAN, share + self._search_credit)
        done = self._search.advance(budget)
        self._search_credit = max(-MAX_VOTES_PER_SCAN, min(MAX_VOTES_PER_SCAN,
                                                          budget - self._search.spent))
        if not done:
            return
        res = self._search.result()
        self._search = None
        self.last_relocalization = res
        best = res.best
        if res.status != "found" or best is None:
            return
        pose = compose(best.pose, relative_pose(self._search_odom, self._x))
        self._candidate = pose
        self._x = pose.copy()
        self._P = best.covariance.copy()
        self._confirmed = 1
        if self._confirmed >= self._cfg.map.relocalization_confirmations:
            self._take_candidate()

    def _take_candidate(self) -> None:
        self.localized = True
        self.relocalizations += 1
        self._candidate, self._confirmed = None, 0
        self.on_map.reset()

    def _note_localized(self, stamp_s: float) -> None:
        if self.localized and self._unknown_since is not None:
            n, t0 = self._unknown_since
            self.relocalization_time = (n, stamp_s - t0)
            self._unknown_since = None
