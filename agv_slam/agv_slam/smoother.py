"""``estimator: smoother``: landmark SLAM as a factor graph on GTSAM's fixed-lag smoother
(iSAM2 inside), whose pairings are re-checked against the smoothed estimate over the lag and
taken back when it rejects them.

One Pose2 key per detection set (a keyframe per scan), one Point2 key per landmark. Between
consecutive pose keys: the wheel increments integrated with the EKF's own motion model and
noise (Eq. 7, :func:`agv_slam.motion_model.predict_robot_block`) as a ``BetweenFactorPose2``;
each paired detection a ``BearingRangeFactor2D`` (Eq. 8, the laser mount composed into the
measurement) with a Huber kernel on the range/bearing sigmas. Association is the one path of
every estimator (:func:`agv_slam.association.associate_scan`: JCBB) at the smoothed estimate
and its joint marginal (iSAM2's ``jointMarginalCovariance`` of the last pose and the
landmarks within reach). After each update every measurement still in the window is
re-checked (:func:`agv_slam.smoother_association.residual_d2`); one beyond the gate is
removed from the graph and re-paired with the landmark it now fits, or dropped. A landmark
whose sightings keep being rejected (a standing robot that drives off) is removed with its
factors; landmarks are created and retired by the existence evidence of
:mod:`agv_slam.landmark_lifecycle`. Poses older than ``smoother.lag_s`` are marginalized;
landmarks stay. Pure Python on gtsam and numpy (no rclpy). Design notes: ``docs/design.md``
(smoother.py: the smoothing back end).
"""

from __future__ import annotations

import math
from collections import deque
from typing import SupportsFloat, SupportsIndex, SupportsInt, cast

import gtsam
import numpy as np
import numpy.typing as npt

from agv_msgs_py.geometry import wrap_angle
from agv_slam.association import associate_scan
from agv_slam.ekf import SlamError
from agv_slam.estimator_kind import MappingKind
from agv_slam.landmark_lifecycle import LandmarkLife
from agv_slam.map_file import LandmarkMap, map_parameters
from agv_slam.map_maintenance import ObservationReport
from agv_slam.motion_model import (
    Block,
    RobotBlock,
    WheelMotion,
    block_covariance,
    block_pose,
)
from agv_slam.observation_model import (
    MIN_RANGE_M,
    predict_range_bearing,
    valid_detections,
)
from agv_slam.slam_config import SlamConfig
from agv_slam.smoother_association import (
    block_cov,
    block_of,
    confirm_candidates,
    innovation_covariances,
    key_joint_to_current,
    match_nis,
    pair_system,
    record_looks,
    tangent_to_map,
)
from agv_slam.smoother_factors import (
    bearing_range_factor,
    between_factor,
    landmark_key,
    landmark_prior,
    pose_key,
    pose_prior,
)
from agv_slam.smoother_revision import Measurement, WindowTest, revise

FloatArray = npt.NDArray[np.float64]

#: Landmarks farther than the sensor's last range edge plus this from the robot are left
#: out of a scan's association and its joint marginal [m] (bounds the per-scan cost by the
#: landmarks within reach, not the map).
REACH_MARGIN_M = 2.0
#: Standard deviation of the prior that keeps a removed landmark's variable determined
#: until the lag marginalizes it (it is no longer reported nor associated) [m].
RETIRED_PRIOR_SIGMA_M = 1.0
#: iSAM2 relinearizes every update (skip 1) where a variable's step exceeds this.
RELINEARIZE_THRESHOLD = 0.01
#: iSAM2's elimination: QR, not Cholesky. Measured on MRCLAM robot 1 (lag 30 s): Cholesky
#: declared the system indeterminate at pose 252 (150 s), right after a marginalization
#: (marginal factor on 7 landmarks) beside a between factor of a standing robot (a 1e-4 m
#: floor sigma); QR, which does not square the condition number, ran the whole recording.
FACTORIZATION = "QR"
#: What gtsam raises on an ill-posed or inconsistent update (IndeterminantLinearSystem is a
#: RuntimeError; a key missing from the Bayes tree an IndexError; a bad key a ValueError).
SOLVER_ERRORS = (RuntimeError, IndexError, ValueError)


class SmootherError(SlamError):
    """The smoothing back end refused an operation; ``context`` holds the values involved."""


_x, _l = pose_key, landmark_key


class SmootherSlam(MappingKind):
    """Fixed-lag smoothing SLAM behind the :class:`agv_slam.estimator.Estimator` interface."""

    def __init__(self, config: SlamConfig) -> None:
        if config.noise.calibrate_odometry:
            raise SmootherError("estimator smoother has no odometry calibration states",
                                parameter="noise.calibrate_odometry")
        self._cfg = config
        self._motion = WheelMotion.of(config.robot, config.noise)  # Eq. (7)
        #: counters: pairings taken back, optimizer failures, refused detections (all time)
        self.revised_total = 0
        self.solver_failures = 0
        self.refused_total = 0
        self.moving_removed = 0  # landmarks removed by the moving-object test
        self.reset()

    # --- configuration --------------------------------------------------------------------
    @property
    def config(self) -> SlamConfig:
        return self._cfg

    def set_config(self, config: SlamConfig) -> None:
        """Noise, gates and geometry for the factors to come (the graph's are kept)."""
        if config.noise.calibrate_odometry:
            raise SmootherError("estimator smoother has no odometry calibration states",
                                parameter="noise.calibrate_odometry")
        self._cfg = config
        self._motion = WheelMotion.of(config.robot, config.noise)  # Eq. (7)
        self.life.set_config(config)

    def _new_smoother(self) -> gtsam.IncrementalFixedLagSmoother:
        p = gtsam.ISAM2Params()
        p.setRelinearizeThreshold(RELINEARIZE_THRESHOLD)
        p.relinearizeSkip = 1
        p.setFactorization(FACTORIZATION)
        return gtsam.IncrementalFixedLagSmoother(self._cfg.smoother.lag_s, p)

    def _R(self) -> FloatArray:
        n = self._cfg.noise
        return np.diag((n.range_sigma_m ** 2, n.bearing_sigma_rad ** 2))

    # --- state ----------------------------------------------------------------------------
    def reset(self, pose: npt.ArrayLike | None = None,
              covariance: npt.ArrayLike | None = None) -> None:
        """Empty graph and map, robot at ``pose`` (default: the initial-pose parameters)."""
        c = self._cfg
        self._smoother = self._new_smoother()
        self.life = LandmarkLife(c, c.landmarks.initial_capacity)
        self._ids: list[int] = []  # landmark id per slot (slot = index in landmarks())
        self._retired: list[int] = []  # removed landmarks' ids (their variables stay)
        self._xy = np.zeros((0, 2))  # their smoothed positions
        #: their last marginals known from a good update (the fallback after a failure)
        self._lm_cov = np.zeros((0, 2, 2))
        self._cov_cache: FloatArray | None = None
        self._next_landmark = 0
        self._next_pose = 0
        self._key: int | None = None  # newest pose key (None: next one gets a prior)
        #: (key, landmark ids, their joint marginal in the key's tangent space, key pose)
        self._joint_cache: tuple[int, list[int], FloatArray, FloatArray] = (
            -1, [], np.zeros((3, 3)), np.zeros(3))
        self._key_stamp_s = -math.inf
        self._meas: dict[int, Measurement] = {}  # factor index → measurement in the window
        self._rejects: dict[int, deque[tuple[float, float]]] = {}  # id → rejections
        if pose is None:
            pose = c.initial_pose()
        if covariance is None:
            covariance = c.initial_covariance()
        self._place(pose, covariance)

    def _place(self, pose: npt.ArrayLike, covariance: npt.ArrayLike) -> None:
        p = np.asarray(pose, dtype=float).reshape(3)
        cov = np.asarray(covariance, dtype=float).reshape(3, 3)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(cov))):
            raise SmootherError("pose or covariance is not finite", pose=p.tolist())
        p[2] = wrap_angle(float(p[2]))
        self._head: RobotBlock = block_of(p, cov)
        self._rel: RobotBlock = (0.0,) * 9
        self._key = None  # the next pose key is anchored by a prior, not a between factor

    def load_map(self, landmark_map: LandmarkMap) -> None:
        """Start from ``landmark_map``: each landmark a variable with a prior of its marginal
        covariance (the map's cross-covariances are not kept), trusted as just confirmed."""
        lm = np.asarray(landmark_map.landmarks, dtype=float).reshape(-1, 2)
        n = lm.shape[0]
        cov = np.asarray(landmark_map.covariance, dtype=float).reshape(2 * n, 2 * n)
        if n > self._cfg.landmarks.max_count:
            raise SmootherError("map larger than max_landmarks", n_landmarks=n)
        head, rel = self._head, self._rel
        self.reset(block_pose(head), block_covariance(head))
        self._rel = rel
        for j in range(n):
            self._add_landmark_slot(lm[j], self._cfg.landmarks.confirm_log_odds, 0.0)
            self._lm_cov[-1] = cov[2 * j:2 * j + 2, 2 * j:2 * j + 2]
        self._seed_landmarks(0.0)

    def _seed_landmarks(self, stamp_s: float) -> None:
        """Every landmark of the map a variable with a prior of its last marginal (a loaded
        map, a graph rebuilt after a failure)."""
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        for j, i in enumerate(self._ids):
            values.insert(_l(i), gtsam.Point2(*self._xy[j]))
            graph.add(landmark_prior(i, self._xy[j], self._lm_cov[j]))
        if self._ids:
            self._smoother.update(graph, values, {_l(i): stamp_s for i in self._ids})
        self._cov_cache = None

    def _add_landmark_slot(self, xy: FloatArray, log_odds: float, stamp_s: float) -> int:
        n = len(self._ids)
        if n >= self.life.matched.size:
            self.life.grow(2 * self.life.matched.size, n)
        self._ids.append(self._next_landmark)
        self._next_landmark += 1
        self._xy = np.vstack((self._xy, np.asarray(xy, dtype=float).reshape(1, 2)))
        self._lm_cov = np.concatenate((self._lm_cov, np.eye(2)[None] * RETIRED_PRIOR_SIGMA_M ** 2))
        self.life.added(n, log_odds, stamp_s)
        return n

    def set_pose(self, pose: npt.ArrayLike, covariance: npt.ArrayLike) -> bool:
        """Refused (False): the map is anchored to the robot's estimate."""
        return False

    def reseat_robot(self, pose: npt.ArrayLike, covariance: npt.ArrayLike) -> None:
        """The robot at ``pose``, uncorrelated with the map (kept): the next pose key gets a
        prior instead of a between factor."""
        self._place(pose, covariance)

    # --- prediction (Eq. 7) ---------------------------------------------------------------
    def predict_block(self, b: Block, d_phi_r: float, d_phi_l: float) -> Block:
        """The EKF's :meth:`WheelMotion.plain` with this configuration (no calibration)."""
        return self._motion.plain(cast(RobotBlock, b), d_phi_r, d_phi_l)[0]

    def predict(self, d_phi_r: float, d_phi_l: float) -> None:
        """Eq. (7): the published pose and the motion since the last key, both from the same
        increments (the latter from (0, 0, 0): the between factor's mean and covariance)."""
        if not (math.isfinite(d_phi_r) and math.isfinite(d_phi_l)):
            raise SmootherError("non-finite wheel increment", d_phi_r=d_phi_r, d_phi_l=d_phi_l)
        self._head = self.predict_block(self._head, d_phi_r, d_phi_l)  # type: ignore[assignment]
        self._rel = self.predict_block(self._rel, d_phi_r, d_phi_l)  # type: ignore[assignment]

    def robot_block(self) -> Block:
        return self._head

    # --- the estimate ---------------------------------------------------------------------------
    @property
    def n_landmarks(self) -> int:
        return len(self._ids)

    def pose(self) -> FloatArray:
        return block_pose(self._head)

    def pose_covariance(self) -> FloatArray:
        return block_cov(self._head)

    def landmarks(self) -> FloatArray:
        return self._xy.copy()

    def landmark_covariances(self) -> FloatArray:
        """(n, 2, 2) marginals from iSAM2 (computed once per update)."""
        if self._cov_cache is None:
            n = len(self._ids)
            out = np.zeros((n, 2, 2))
            try:
                isam = self._smoother.getISAM2()
                for j, i in enumerate(self._ids):
                    out[j] = isam.marginalCovariance(_l(i))
            except SOLVER_ERRORS:
                out[:] = np.eye(2) * RETIRED_PRIOR_SIGMA_M ** 2
            self._cov_cache = out
        return self._cov_cache.copy()

    def odometry_scales(self) -> FloatArray | None:
        return None

    def odometry_scale_sigmas(self) -> FloatArray | None:
        return None

    def map_snapshot(self, stamp_ns: int, pose: FloatArray | None) -> LandmarkMap:
        """The landmarks and their joint marginal covariance (iSAM2), these parameters."""
        n = len(self._ids)
        cov: FloatArray = np.zeros((2 * n, 2 * n))
        if n:
            try:
                cov = self._smoother.getISAM2().jointMarginalCovariance(
                    [_l(i) for i in self._ids]).fullMatrix()
            except SOLVER_ERRORS:
                cov = np.eye(2 * n) * RETIRED_PRIOR_SIGMA_M ** 2
        return LandmarkMap(self.landmarks(), 0.5 * (cov + cov.T), self._cfg.robot.map_frame,
                           stamp_ns, map_parameters(self._cfg), pose)

    # --- one detection set --------------------------------------------------------------
    def _joint(self, near: list[int]) -> FloatArray:
        """Joint covariance of the current pose and the landmarks ``near`` (slots) in map
        coordinates: the last key's joint marginal (cached by the update when it covers
        them) moved by the motion since (Eq. 7)."""
        m = len(near)
        P = np.zeros((3 + 2 * m, 3 + 2 * m))
        ids = [self._ids[j] for j in near]
        if self._key is not None:
            key, cached_ids, C0, key_pose = self._joint_cache
            pos = {lid: t for t, lid in enumerate(cached_ids)}
            if key == self._key and all(lid in pos for lid in ids):
                rows = np.concatenate((np.arange(3), (3 + 2 * np.array(
                    [pos[lid] for lid in ids], dtype=np.intp)[:, None] + (0, 1)).reshape(-1)))
                C = C0[np.ix_(rows, rows)]
            else:
                C = self._smoother.getISAM2().jointMarginalCovariance(
                    [self._key, *[_l(i) for i in ids]]).fullMatrix()
                key_pose = self._estimate_pose(self._key)
            P = key_joint_to_current(C, key_pose, self.pose())
        elif ids:
            P[3:, 3:] = self._smoother.getISAM2().jointMarginalCovariance(
                [_l(i) for i in ids]).fullMatrix()
        P[:3, :3] = block_cov(self._head)
        for t, j in enumerate(near):
            self._lm_cov[j] = P[3 + 2 * t:5 + 2 * t, 3 + 2 * t:5 + 2 * t]
        return 0.5 * (P + P.T)

    def _estimate_pose(self, key: int) -> FloatArray:
        p = self._smoother.calculateEstimatePose2(key)
        return np.array((p.x(), p.y(), p.theta()))

    def observe(self, z: npt.ArrayLike, stamp_s: float, allow_new: bool = True
                ) -> ObservationReport:
        """Associate (JCBB at the smoothed estimate), add the scan to the graph, update,
        then revise the pairings in the window; never raises on bad input or an optimizer
        failure (counted in the report; the last good estimate is kept)."""
        c = self._cfg
        zz, refused = valid_detections(z)
        self.refused_total += refused
        n_det = zz.shape[0] + refused
        life = self.life
        life.retire_tentatives(stamp_s)
        n0 = len(self._ids)
        pose = self.pose()
        mount = c.robot.laser_mount_pose
        R = self._R()
        zhat_all = (predict_range_bearing(pose, self._xy, mount)[0] if n0
                    else np.zeros((0, 2)))
        reach = c.landmarks.max_range_m + REACH_MARGIN_M
        # the landmarks a detection could be paired with (none without detections: then
        # the joint marginal is not needed)
        near = ([j for j in range(n0) if MIN_RANGE_M <= zhat_all[j, 0] <= reach]
                if zz.shape[0] else [])
        try:
            P = self._joint(near)
        except SOLVER_ERRORS:
            return self._failed(n_det, refused, pose)
        lms = self._xy[near]
        zhat, HR, HL = predict_range_bearing(pose, lms, mount)
        S = innovation_covariances(P, HR, HL, R) if near else np.zeros((0, 2, 2))
        assoc, _model = associate_scan(
            zz, zhat, S, lambda pairs: pair_system(zz, pairs, zhat, HR, HL, P, R),
            c.association)
        matches = [(i, near[j]) for i, j in assoc.matches]
        nis = match_nis(zz, zhat, S, assoc.matches)
        updated = [j for _, j in matches]
        est_visible, est_matched, evidence, missed = record_looks(life, c, zhat_all, updated,
                                                                  stamp_s)
        new_pts, ambiguous, tentative, refused = confirm_candidates(
            life, c, self._xy, zz, assoc.new, pose, stamp_s, allow_new, len(assoc.ambiguous),
            refused)
        initialized = [self._add_landmark_slot(p, lo, stamp_s) for _, p, lo in new_pts]
        pairs = matches + [(i, j) for (i, _, _), j in zip(new_pts, initialized, strict=True)]
        try:
            self._add_scan(zz, pairs, initialized, stamp_s)
            revised, deleted, merged = self._revise(stamp_s, allow_new and missed, allow_new)
        except SOLVER_ERRORS:
            for j in sorted(initialized, reverse=True):  # not in the graph: forget them
                self._drop_slots([j])
            return self._failed(n_det, refused, pose)
        self.revised_total += revised
        return ObservationReport(
            n_det, tuple(updated), tuple(initialized), tentative, ambiguous, refused,
            nis, len(assoc.rejected), deleted, merged, assoc.method,
            established_visible=est_visible,
            established_matched=est_matched, map_evidence=evidence, revised=revised)

    def _failed(self, n_det: int, refused: int, pose: FloatArray) -> ObservationReport:
        """An optimizer failure: the graph is rebuilt from the last good estimate (each
        landmark a prior of its marginal, the robot re-seated at its predicted pose)."""
        self.solver_failures += 1
        self._smoother = self._new_smoother()
        self._meas.clear()
        self._rejects.clear()
        self._key, self._rel = None, (0.0,) * 9  # the robot re-seated at its prediction
        try:  # the marginals of the last good update (a failed graph is not asked again)
            self._seed_landmarks(max(self._key_stamp_s, 0.0))
        except SOLVER_ERRORS:
            pass  # counted once; the next scan starts a graph again
        return ObservationReport(n_det, (), (), 0, 0, refused, (), solver_failures=1)

    # --- the graph --------------------------------------------------------------------------
    def _measurement_factor(self, key: int, landmark: int, z: FloatArray
                            ) -> gtsam.NonlinearFactor:
        return bearing_range_factor(key, landmark, z, self._cfg.robot.laser_mount_pose,
                                    self._R())

    def _add_scan(self, zz: FloatArray, pairs: list[tuple[int, int]], initialized: list[int],
                  stamp_s: float) -> None:
        """A pose key for this scan (a between factor from the last, or a prior), its paired
        detections' factors, the new landmarks; one smoother update."""
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        key = _x(self._next_pose)
        head = self.pose()
        values.insert(key, gtsam.Pose2(*head))
        graph.add(pose_prior(key, self._head) if self._key is None
                  else between_factor(self._key, key, self._rel))
        meta: list[Measurement | None] = [None]
        for j in initialized:
            values.insert(_l(self._ids[j]), gtsam.Point2(*self._xy[j]))
        for i, j in pairs:
            lid = self._ids[j]
            graph.add(self._measurement_factor(key, lid, zz[i]))
            meta.append(Measurement(key, lid, zz[i].copy(), stamp_s))
        stamps: dict[SupportsInt | SupportsIndex, SupportsFloat | SupportsIndex] = {
            _l(i): stamp_s for i in self._ids}
        stamps[key] = stamp_s
        self._smoother.update(graph, values, stamps)
        self._remember(meta)
        self._next_pose += 1
        self._key, self._key_stamp_s = key, stamp_s
        self._rel = (0.0,) * 9

    def _remember(self, meta: list[Measurement | None]) -> None:
        idx = list(self._smoother.getISAM2Result().getNewFactorsIndices())
        for f, m in zip(idx, meta, strict=True):
            if m is not None:
                self._meas[int(f)] = m

    def _revise(self, stamp_s: float, retire: bool, allow_new: bool) -> tuple[int, int, int]:
        """:func:`agv_slam.smoother_revision.revise` over the window at the new estimate,
        applied in one more update (taken-back factors removed, re-pairings added, removed
        landmarks held by a weak prior until the lag marginalizes them); then the estimate,
        the map and the published pose are refreshed. Returns (taken back, removed, merged)."""
        c = self._cfg
        live = self._smoother.timestamps()
        self._meas = {f: m for f, m in self._meas.items() if m.pose in live}
        est = self._smoother.calculateEstimate()
        self._xy = np.array([est.atPoint2(_l(i)) for i in self._ids]).reshape(-1, 2)
        poses: dict[int, FloatArray] = {}
        for m in self._meas.values():
            if m.pose not in poses:
                q = est.atPose2(m.pose)
                poses[m.pose] = np.array((q.x(), q.y(), q.theta()))
        n = len(self._ids)
        failing = {self._ids[j] for j in self.life.failing(n)} if retire else set()
        rev = revise(self._meas, poses, dict(zip(self._ids, self._xy, strict=True)),
                     dict(zip(self._ids, self.life.matched[:n].tolist(), strict=True)),
                     self._rejects, failing, stamp_s,
                     WindowTest(c.association.gate_chi2, self._R(), c.robot.laser_mount_pose,
                                c.smoother.lag_s, c.landmarks.min_separation_m, allow_new))
        self.moving_removed += rev.moving
        if rev.remove or rev.add or rev.drop:
            slot = {i: j for j, i in enumerate(self._ids)}
            drop = sorted(slot[i] for i in rev.drop)
            graph = gtsam.NonlinearFactorGraph()
            meta: list[Measurement | None] = []
            for m in rev.add:
                graph.add(self._measurement_factor(m.pose, m.landmark, m.z))
                meta.append(m)
            for lid in rev.drop:
                graph.add(landmark_prior(lid, self._xy[slot[lid]],
                                         np.eye(2) * RETIRED_PRIOR_SIGMA_M ** 2))
                meta.append(None)
            self.life.remember(drop, self._xy[drop])
            self._drop_slots(drop)
            self._smoother.update(graph, gtsam.Values(), {}, rev.remove)
            self._remember(meta)
            est = self._smoother.calculateEstimate()
            self._xy = np.array([est.atPoint2(_l(i)) for i in self._ids]).reshape(-1, 2)
        key = self._key
        assert key is not None
        q = est.atPose2(key)
        key_pose = np.array((q.x(), q.y(), q.theta()))
        # one joint marginal of the new key and the landmarks the next scan can reach: the
        # published covariance now, the next association's covariance then
        reach = c.landmarks.max_range_m + 2.0 * REACH_MARGIN_M
        near = [lid for lid, p in zip(self._ids, self._xy, strict=True)
                if math.hypot(p[0] - key_pose[0], p[1] - key_pose[1]) <= reach]
        C = self._smoother.getISAM2().jointMarginalCovariance(
            [key, *[_l(i) for i in near]]).fullMatrix()
        self._joint_cache = (key, near, C, key_pose)
        G = tangent_to_map(q.theta())
        self._head = block_of(key_pose, G @ C[:3, :3] @ G.T)
        self._cov_cache = None
        return rev.rejected, len(rev.drop) - rev.merged, rev.merged

    def _drop_slots(self, slots: list[int]) -> None:
        """Landmarks ``slots`` leave the map (their variables stay in the graph until the
        lag marginalizes them: no longer reported, associated or time-stamped)."""
        if not slots:
            return
        n = len(self._ids)
        keep = np.setdiff1d(np.arange(n), slots).astype(np.intp)
        self.life.kept(keep, n)
        self._ids = [self._ids[j] for j in keep.tolist()]
        self._xy = self._xy[keep]
        self._lm_cov = self._lm_cov[keep]
        self._cov_cache = None
