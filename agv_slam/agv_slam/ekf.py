"""EKF-SLAM with point (pole) landmarks, paper Sec. 2.3, Eq. (7)-(8): numpy, its per-scan
loops in compiled kernels (:mod:`agv_slam.kernels`, identical results); no rclpy.

Design notes: ``docs/design.md`` (agv_slam/agv_slam/ekf.py).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
import numpy.typing as npt

from agv_msgs_py.diff_drive import arc_jacobians
from agv_slam.association import (
    Association,
    associate_scan,
)
from agv_slam.ekf_state import EkfState, landmark_from_observation
from agv_slam.errors import SlamError
from agv_slam.estimator_kind import MappingKind
from agv_slam.gaussian_update import (
    PairSystem,
    batch_pairs,
    equate_points,
    range_bearing_update,
    stacked_pair_system,
    update_pairs,
)
from agv_slam.landmark_lifecycle import Counters, LandmarkLife
from agv_slam.map_file import LandmarkMap, map_parameters
from agv_slam.map_maintenance import ObservationReport, merge_converged, observe_scan
from agv_slam.motion_model import (
    CALIBRATED_STATES,
    ROBOT_STATES,
    Block,
    CalibratedBlock,
    WheelMotion,
)
from agv_slam.observation_model import MIN_RANGE_M, detections_to_map, finite_observation
from agv_slam.slam_config import SlamConfig
from agv_slam.step_listener import StepListener

FloatArray = npt.NDArray[np.float64]

#: Offsets of a landmark's two state columns; the robot's columns.
_PAIR = np.array((0, 1), dtype=np.intp)
_ROBOT = np.array((0, 1, 2), dtype=np.intp)


class EkfSlam(MappingKind):
    """EKF-SLAM state, prediction (Eq. 7-8), range-bearing update and association.

    ``listener`` (:class:`~agv_slam.step_listener.StepListener`) is told the terms of each
    prediction, applied update, added and removed landmark (the compressed EKF's
    accumulators follow the state this way); without one nothing is computed for it.
    """

    def __init__(self, config: SlamConfig, listener: StepListener | None = None) -> None:
        self._cfg = config
        self._listener = listener
        self.motion = WheelMotion.of(config.robot, config.noise)  # Eq. (7)
        #: x and P; the first landmark column after the pose (and the odometry scale factors)
        self.state = EkfState(CALIBRATED_STATES if config.noise.calibrate_odometry
                              else ROBOT_STATES, config.landmarks.initial_capacity,
                              config.landmarks.max_count)
        self._stamp_ns = 0  # the stamp of the scan being observed [ns]
        self._patterns: dict[tuple[int, float, float], tuple[
            npt.NDArray[np.intp], npt.NDArray[np.intp], FloatArray]] = {}
        #: the landmarks' visibility records, deleted places and tentatives
        self.life = LandmarkLife(config, self.state.capacity)
        self.reset()

    # --- configuration and state access ---------------------------------------------------
    @property
    def config(self) -> SlamConfig:
        return self._cfg

    def set_config(self, config: SlamConfig) -> None:
        """Swap noise/gate/geometry parameters; the state is kept (so its layout,
        ``calibrate_odometry``, cannot change)."""
        if config.noise.calibrate_odometry != self._cfg.noise.calibrate_odometry:
            raise SlamError("calibrate_odometry changes the state layout: build a new filter",
                            calibrate_odometry=config.noise.calibrate_odometry)
        self._cfg = config
        self.motion = WheelMotion.of(config.robot, config.noise)
        self.life.set_config(config)

    # --- the Estimator interface (agv_slam.estimator; its kind: MappingKind) ---------------
    def map_snapshot(self, stamp_ns: int, pose: FloatArray | None) -> LandmarkMap:
        """The landmarks and their joint covariance block, with this filter's parameters."""
        o, d = self.state.offset, self.dim
        return LandmarkMap(self.landmarks(), self.state.Pbuf[o:d, o:d].copy(), self._cfg.robot.map_frame,
                           stamp_ns, map_parameters(self._cfg), pose)

    def load_map(self, landmark_map: LandmarkMap) -> None:
        """:meth:`set_map` of the map's landmarks and joint covariance."""
        self.set_map(landmark_map.landmarks, landmark_map.covariance)

    def set_pose(self, pose: npt.ArrayLike, covariance: npt.ArrayLike) -> bool:
        """Refused (False): the map is anchored to the robot's estimate."""
        return False

    @property
    def n_landmarks(self) -> int:
        return self.state.n

    @property
    def stamp_ns(self) -> int:
        """The stamp of the scan being observed [ns] (:meth:`begin_scan`)."""
        return self._stamp_ns

    def begin_scan(self, stamp_ns: int) -> None:
        """The detections that follow are of the scan stamped ``stamp_ns``."""
        self._stamp_ns = stamp_ns

    @property
    def dim(self) -> int:
        return self.state.dim

    @property
    def landmark_offset(self) -> int:
        """State column of the first landmark (3, or 6 with ``calibrate_odometry``)."""
        return self.state.offset

    def odometry_scales(self) -> FloatArray | None:
        """Estimated (k_L, k_R, k_s): true left radius, right radius, separation over the
        nominal ``robot.*`` ones; None without ``calibrate_odometry`` (a copy)."""
        return self.state.xbuf[3:6].copy() if self.state.offset == CALIBRATED_STATES else None

    def odometry_scale_sigmas(self) -> FloatArray | None:
        """Standard deviations of :meth:`odometry_scales` (None without calibration)."""
        if self.state.offset != CALIBRATED_STATES:
            return None
        return np.sqrt(np.diag(self.state.Pbuf[3:6, 3:6]))

    @property
    def capacity(self) -> int:
        """Landmark slots currently allocated."""
        return self.state.capacity

    @property
    def x(self) -> FloatArray:
        """The state vector (a view: do not modify)."""
        return self.state.x

    @property
    def P(self) -> FloatArray:
        """The covariance (a view: do not modify)."""
        return self.state.P

    def pose(self) -> FloatArray:
        """Robot pose (X [m], Y [m], θ [rad]) in the map (a copy)."""
        return self.state.xbuf[:3].copy()

    def pose_covariance(self) -> FloatArray:
        """3×3 covariance of the robot pose (a copy)."""
        return self.state.Pbuf[:3, :3].copy()

    def landmarks(self) -> FloatArray:
        """(n, 2) landmark positions in the map (a copy)."""
        return self.state.landmarks()

    def landmark_covariances(self) -> FloatArray:
        """(n, 2, 2) marginal covariances of the landmarks (a copy)."""
        return self.state.landmark_covariances()

    def landmark_existence(self) -> tuple[npt.NDArray[np.int64], FloatArray]:
        """Per landmark (copies): scans matched, existence log-odds
        (:mod:`agv_slam.landmark_evidence`)."""
        n = self.state.n
        return self.life.matched[:n].copy(), self.life.log_odds[:n].copy()

    def reset(self, pose: npt.ArrayLike | None = None,
              covariance: npt.ArrayLike | None = None) -> None:
        """Empty map, robot at ``pose`` (default: the initial-pose parameters)."""
        c, s = self._cfg, self.state
        s.clear()
        self.life.clear()
        s.place_robot(c.initial_pose() if pose is None else pose,
                      c.initial_covariance() if covariance is None else covariance, "initial")
        if s.offset == CALIBRATED_STATES:
            s.xbuf[3:6] = 1.0
            s.Pbuf[3:6, 3:6] = c.noise.calibration_initial_sigma ** 2 * np.eye(3)

    def set_map(self, landmarks: npt.ArrayLike, covariance: npt.ArrayLike) -> None:
        """Replace the map: (n, 2) landmarks with their (2n, 2n) joint covariance,
        uncorrelated with the robot; visibility records start from zero. Refused with a
        step listener (not a step it can follow: its owner sets the state)."""
        if self._listener is not None:
            raise SlamError("this filter's state is set by the owner of its step listener")
        lm = np.asarray(landmarks, dtype=float).reshape(-1, 2)
        n = lm.shape[0]
        cov = np.asarray(covariance, dtype=float).reshape(2 * n, 2 * n)
        if n > self._cfg.landmarks.max_count:
            raise SlamError("map larger than max_landmarks", n_landmarks=n,
                            max_landmarks=self._cfg.landmarks.max_count)
        self.marginalize_landmarks(range(self.state.n))
        self._ensure_capacity(n)
        self.state.set_landmarks(lm, cov)
        life = self.life
        life.kept(np.zeros(0, dtype=np.intp), n)  # records from zero, the map trusted:
        life.log_odds[:n] = self._cfg.landmarks.confirm_log_odds  # as if just confirmed

    def reseat_robot(self, pose: npt.ArrayLike, covariance: npt.ArrayLike) -> None:
        """Put the robot at ``pose`` with 3×3 ``covariance``, uncorrelated with the map and
        the odometry scales (a relocalization after a kidnap); the map is kept as it is."""
        self.state.place_robot(pose, covariance, "re-seated")

    # --- the state as a whole (the compressed EKF's seam) -----------------------------------
    def load_state(self, x: npt.ArrayLike, P: npt.ArrayLike, counters: Counters) -> None:
        """Replace robot and landmarks: the state := ``x`` (``landmark_offset`` + 2n
        entries, this filter's layout), the covariance := ``P``, the landmarks' existence
        records := ``counters`` (:meth:`LandmarkLife.counters` of n landmarks). The
        tentatives and retired places are kept; the step listener is not told. The caller
        gives a symmetric positive semi-definite ``P`` and a wrapped heading."""
        xx = np.asarray(x, dtype=float).reshape(-1)
        n = (xx.size - self.state.offset) // 2
        if n > self._cfg.landmarks.max_count:
            raise SlamError("state larger than max_landmarks", n_landmarks=n,
                            max_landmarks=self._cfg.landmarks.max_count)
        self._ensure_capacity(n)
        n = self.state.load(xx, P)
        life = self.life
        life.kept(np.zeros(0, dtype=np.intp), life.matched.size)  # all slots cleared
        life.set_counters(np.arange(n), counters)

    def append_landmarks(self, k: int) -> npt.NDArray[np.intp]:
        """Append ``k`` landmarks with zero state, zero covariance (rows and columns) and
        cleared existence records; their indices. The caller fills them through
        :meth:`state_arrays` and :attr:`life` (the step listener is not told)."""
        n = self.state.n
        if k < 0 or n + k > self._cfg.landmarks.max_count:
            raise SlamError("landmark state is full", max_landmarks=self._cfg.landmarks.max_count,
                            new_landmarks=k)
        self._ensure_capacity(n + k)
        self.state.append(k)
        self.life.kept(np.arange(n, dtype=np.intp), n + k)  # slots n … n + k − 1 cleared
        return np.arange(n, n + k, dtype=np.intp)

    def state_arrays(self) -> tuple[FloatArray, FloatArray]:
        """Writable views of the state ``x[:dim]`` and the covariance ``P[:dim, :dim]``, for
        an exact composite update computed elsewhere (the compressed EKF's global update).
        Valid until the state changes size. The caller keeps ``P`` symmetric positive
        semi-definite and the heading wrapped; the step listener is not told."""
        return self.state.x, self.state.P

    def downdate_covariance(self, Y: FloatArray) -> None:
        """``P ← P − Yᵀ Y`` for an (r × dim) ``Y``: one symmetric product (BLAS syrk, so P
        stays exactly symmetric) in this filter's scratch buffer, without allocating a
        dim × dim temporary. The caller makes it an exact downdate (P stays positive
        semi-definite); the step listener is not told."""
        self.state.downdate(Y)

    def _ensure_capacity(self, n: int) -> None:
        """The state's buffers and the landmarks' records sized for ``n`` landmarks."""
        if self.state.ensure_capacity(n):
            self.life.grow(self.state.capacity, self.state.n)

    # --- prediction (Eq. 7-8) ---------------------------------------------------------------
    def motion_jacobians(self, d_phi_r: float, d_phi_l: float
                         ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(Δx_v, A_x, W) of Eq. (7)-(8) at the current heading (see :func:`arc_jacobians`)."""
        return arc_jacobians(float(self.state.xbuf[2]), d_phi_r, d_phi_l, self._cfg.robot.wheel_radius_m,
                             self._cfg.robot.half_separation_m)

    def wheel_noise(self, d_phi_r: float, d_phi_l: float) -> FloatArray:
        """Diagonal of Q (Eq. 7) for the increments: variances of (Δφ_r, Δφ_l) [rad²]."""
        return self.motion.wheel_noise(d_phi_r, d_phi_l)

    def robot_block(self) -> Block:
        """The robot pose and the upper triangle of P_RR as plain floats (see RobotBlock);
        with ``calibrate_odometry`` the pose, the scales and their 6×6 covariance."""
        return self.state.robot_block()

    def predict_block(self, b: Block, d_phi_r: float, d_phi_l: float) -> Block:
        """The robot block after the increments, with this filter's :class:`WheelMotion`."""
        return self.motion.block(b, d_phi_r, d_phi_l)

    def predict(self, d_phi_r: float, d_phi_l: float) -> None:
        """Eq. (7): move the robot by wheel increments [rad]; O(n) in the landmark count."""
        if not (math.isfinite(d_phi_r) and math.isfinite(d_phi_l)):
            raise SlamError("non-finite wheel increment", d_phi_r=d_phi_r, d_phi_l=d_phi_l)
        if self.state.offset == CALIBRATED_STATES:
            F = self._predict_with_scales(d_phi_r, d_phi_l)
            if self._listener is not None:
                self._listener.predicted_calibrated(F)
            return
        a02, a12 = self._predict_pose(d_phi_r, d_phi_l)
        if self._listener is not None:
            self._listener.predicted_pose(a02, a12)

    def _predict_pose(self, d_phi_r: float, d_phi_l: float) -> tuple[float, float]:
        """:meth:`predict` of the plain layout; returns ``(A02, A12)`` of ``A_x``."""
        b, a02, a12 = self.motion.plain(self.state.plain_robot_block(), d_phi_r, d_phi_l)
        self.state.move_robot(b, a02, a12)
        return a02, a12

    def _predict_with_scales(self, d_phi_r: float, d_phi_l: float) -> FloatArray:
        """:meth:`predict` of the calibrated layout; returns ``F`` (3 × 6)."""
        st = self.state
        b, F = self.motion.calibrated(CalibratedBlock(st.xbuf[:6], st.Pbuf[:6, :6]),
                                      d_phi_r, d_phi_l)
        st.move_calibrated_robot(b, F)
        return F

    # --- observation model --------------------------------------------------------------
    def predicted_observations(self, indices: npt.ArrayLike | None = None
                               ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:meth:`EkfState.predicted_observations` of landmarks (default: all) from this
        filter's laser: ``zhat`` (k, 2), ``H_R`` (k, 2, 3), ``H_L`` (k, 2, 2)."""
        return self.state.predicted_observations(self._cfg.robot.laser_mount_pose, indices)

    def _noise_var(self) -> tuple[float, float]:
        """R's diagonal: (σ_r², σ_b²)."""
        n = self._cfg.noise
        return (n.range_sigma_m ** 2, n.bearing_sigma_rad ** 2)

    def measurement_covariance(self) -> FloatArray:
        """R = diag(σ_r², σ_b²)."""
        return np.diag(self._noise_var())

    def innovation_covariances(self, HR: FloatArray, HL: FloatArray,
                               indices: npt.ArrayLike | None = None) -> FloatArray:
        """:meth:`EkfState.innovation_covariances`: S_j = H_j P H_jᵀ + R, O(n)."""
        return self.state.innovation_covariances(HR, HL, self._noise_var(), indices)

    # --- update ----------------------------------------------------------------------------
    def update(self, j: int, z: npt.ArrayLike) -> float:
        """EKF update with one (range [m], bearing [rad]) of landmark ``j``; returns the NIS
        (:func:`agv_slam.gaussian_update.range_bearing_update`: O(n), P exactly symmetric)."""
        return self.update_gated(j, z, math.inf)[0]

    def update_gated(self, j: int, z: npt.ArrayLike, gate: float) -> tuple[float, bool]:
        """:meth:`update` only if the NIS at the current estimate is within ``gate``.

        Returns the NIS and whether the update was applied.
        """
        if not 0 <= j < self.state.n:
            raise SlamError("no such landmark", landmark=j, n_landmarks=self.state.n)
        z_r, z_b = finite_observation(z, landmark=j)
        c = self._cfg
        nis, terms = range_bearing_update(
            self.state.xbuf, self.state.Pbuf, self.state.scratch, self.dim, self.state.offset + 2 * j, (z_r, z_b),
            c.robot.laser_mount_pose, self._noise_var(), gate, c.joseph_update, landmark=j)
        if terms is not None and self._listener is not None:
            self._listener.updated(terms.cols, terms.H, terms.HP, terms.Linv, terms.w, terms.Ft)
        return nis, terms is not None

    # --- batched update -------------------------------------------------------------------
    def pair_system(self, z: FloatArray, pairs: npt.NDArray[np.intp], zhat: FloatArray,
                    HR: FloatArray, HL: FloatArray) -> PairSystem:
        """The stacked observation model of (detection, landmark) pairs at the estimate
        (:func:`agv_slam.gaussian_update.stacked_pair_system`); ``zhat``, ``HR``, ``HL`` are
        :meth:`predicted_observations` of all landmarks."""
        return stacked_pair_system(self.state.Pbuf, self.dim, self.state.offset, z, pairs, zhat, HR, HL,
                                   self._noise_var(), self._patterns)

    def update_pairs(self, system: PairSystem, rows: Iterable[int] | None = None,
                     joint_probability: float | None = None
                     ) -> tuple[tuple[int, ...], tuple[float, ...]]:
        """One stacked EKF update with the pairs ``rows`` of ``system`` (default: all):
        :func:`agv_slam.gaussian_update.update_pairs` on this filter's state (Eq. 8)."""
        return update_pairs(self.state, system, rows, joint_probability,
                            self._cfg.joseph_update, self._listener)

    def update_batch(self, landmarks: npt.ArrayLike, z: npt.ArrayLike,
                     joint_probability: float | None = None
                     ) -> tuple[tuple[int, ...], tuple[float, ...]]:
        """One EKF update with k observations (range [m], bearing [rad]) of distinct landmarks.

        The stacked form of k :meth:`update` calls, all linearized at the current
        estimate (see :meth:`update_pairs`, which this is on the pairs (t, landmarks[t])).
        Returns the positions (into the inputs) applied and the NIS of each.
        """
        zz, pairs = batch_pairs(self.state.n, landmarks, z)
        if not pairs.shape[0]:
            return (), ()
        zhat, HR, HL = self.predicted_observations()
        return self.update_pairs(self.pair_system(zz, pairs, zhat, HR, HL), None,
                                 joint_probability)

    # --- landmark initialization -------------------------------------------------------------
    def add_landmark(self, z: npt.ArrayLike, log_odds: float | None = None) -> int:
        """Initialize a landmark from one (range, bearing) at the current estimate; its index.

        ``log_odds``: its existence evidence (default ``landmarks.confirm_log_odds``)."""
        zz = np.asarray(z, dtype=float).reshape(2)
        if not (np.all(np.isfinite(zz)) and zz[0] >= MIN_RANGE_M):
            raise SlamError("invalid observation for a new landmark", z=zz.tolist())
        st = self.state
        if st.n >= self._cfg.landmarks.max_count:
            raise SlamError("landmark state is full", max_landmarks=self._cfg.landmarks.max_count)
        self._ensure_capacity(st.n + 1)
        d = st.dim
        point, cross, block, G_R = landmark_from_observation(
            st.xbuf[:3], st.Pbuf[:3, :3], st.Pbuf[:3, :d], (float(zz[0]), float(zz[1])),
            self._cfg.robot.laser_mount_pose, self._noise_var())
        self.life.added(st.n, self._cfg.landmarks.confirm_log_odds if log_odds is None
                        else log_odds, self._stamp_ns * 1e-9)
        j = st.insert_landmark(point, cross, block)
        if self._listener is not None:
            self._listener.landmark_added(G_R)
        return j

    # --- map management ------------------------------------------------------------------
    def marginalize_landmarks(self, indices: Iterable[int]) -> None:
        """Delete landmarks: their rows/columns leave x and P (exact Gaussian marginal).

        The remaining landmarks keep their order (indices above a deleted one shift down).
        """
        drop = sorted({int(j) for j in indices})
        if not drop:
            return
        if drop[0] < 0 or drop[-1] >= self.state.n:
            raise SlamError("no such landmark", landmarks=drop, n_landmarks=self.state.n)
        n = self.state.n
        self.life.kept(self.state.marginalize(drop), n)
        if self._listener is not None:
            self._listener.landmarks_removed(drop)

    def fuse_landmarks(self, keep: int, drop: int) -> float:
        """Merge landmark ``drop`` into ``keep``: the exact update ``L_keep − L_drop = 0``
        (a noise-free linear observation, ``H = [I, −I]`` on the two landmarks), then
        ``drop`` is marginalized. Returns that observation's NIS (both are one point if
        it is χ²(2) distributed). ``keep``'s visibility record absorbs ``drop``'s.
        """
        if keep == drop or not (0 <= keep < self.state.n and 0 <= drop < self.state.n):
            raise SlamError("cannot fuse these landmarks", keep=keep, drop=drop,
                            n_landmarks=self.state.n)
        st = self.state
        nis, terms = equate_points(st.xbuf, st.Pbuf, st.scratch, st.dim, st.offset + 2 * keep,
                                   st.offset + 2 * drop, self._cfg.joseph_update)
        if terms is not None and self._listener is not None:
            self._listener.updated(terms.cols, terms.H, terms.HP, terms.Linv, terms.w, terms.Ft)
        self.life.absorb(keep, drop)
        self.marginalize_landmarks([drop])
        return nis

    def remember_deleted(self, deleted: list[int]) -> None:
        """:meth:`LandmarkLife.remember` of landmarks about to be deleted, at their map
        positions."""
        if not deleted:
            return
        idx = np.asarray(deleted, dtype=np.intp)
        self.life.remember(deleted, self.state.xbuf[self.state.offset + 2 * idx[:, None] + _PAIR])

    def place_memory(self) -> FloatArray:
        """(k, 3) places of retired landmarks: x, y and the existence log-odds they left
        with (a copy, for the compressed filter)."""
        return self.life.places.copy()

    def failing_landmarks(self) -> list[int]:
        """Landmarks whose existence evidence fell to the retirement threshold
        (:meth:`LandmarkLife.failing`)."""
        return self.life.failing(self.state.n)

    def merge_converged(self, candidates: Iterable[int]) -> int:
        """:func:`agv_slam.map_maintenance.merge_converged` on this filter."""
        return merge_converged(self, candidates)

    def observation_to_map(self, z: FloatArray) -> FloatArray:
        """(k, 2) (range, bearing) → (k, 2) map points at the current estimate."""
        return detections_to_map(self.state.xbuf[:3], z, self._cfg.robot.laser_mount_pose)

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
        if self.state.n == 0:
            return associate_scan(z, np.zeros((0, 2)), np.zeros((0, 2, 2)), self._no_pairs,
                                  self._cfg.association)[0], np.zeros((0, 2)), None
        zhat, HR, HL = self.predicted_observations()
        S = self.innovation_covariances(HR, HL)
        assoc, model = associate_scan(
            z, zhat, S, lambda pairs: self.pair_system(z, pairs, zhat, HR, HL),
            self._cfg.association, model_nn_matches=self._cfg.batch_update)
        assert model is None or isinstance(model, PairSystem)
        return assoc, zhat, model

    @staticmethod
    def _no_pairs(pairs: npt.NDArray[np.intp]) -> PairSystem:
        raise AssertionError("no landmarks: no pairs to model")

    def associate(self, z: FloatArray) -> Association:
        """:meth:`associate_with_predictions`, the association alone."""
        return self.associate_with_predictions(z)[0]

    def observe(self, z: npt.ArrayLike, stamp_s: float, allow_new: bool = True
                ) -> ObservationReport:
        """One scan's detections: :func:`agv_slam.map_maintenance.observe_scan`."""
        return observe_scan(self, z, stamp_s, allow_new)
