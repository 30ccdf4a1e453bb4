"""Event-driven EKF-SLAM: the one timing policy shared by ``ekf_slam`` and ``slam_offline``.

Design notes: ``docs/design.md`` (agv_slam/agv_slam/slam_pipeline.py).
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from agv_msgs_py.conventions import DiagnosticLevel
from agv_msgs_py.diff_drive import wheel_rates_to_twist
from agv_slam.consistency import ConsistencyMonitor, Health
from agv_slam.detection_cadence import DetectionCadence
from agv_slam.ekf import SlamError
from agv_slam.estimator import Estimator, make_estimator
from agv_slam.localization import Localizer
from agv_slam.map_file import LandmarkMap, load_map
from agv_slam.motion_model import Block, block_covariance, block_pose, dead_reckon
from agv_slam.observation_model import range_bearing_from_points
from agv_slam.pipeline_io import ODOMETRY_SCALE_KEYS, PipelineStats, PoseEstimate
from agv_slam.slam_config import SlamConfig

FloatArray = npt.NDArray[np.float64]

#: Most sub-steps that bridge one gap (the step grows beyond that).
_MAX_SUBSTEPS = 1000
#: Detections buffered at most (oldest dropped beyond).
_MAX_PENDING_DETECTIONS = 256
#: Angle slack added to the encoder plausibility bound (quantization, jitter) [rad].
_ENCODER_SLACK_RAD = 0.02


class _Wheel(NamedTuple):
    stamp_ns: int
    phi_r: float  # offset-corrected cumulative angles [rad]
    phi_l: float


@dataclass
class _Detection:
    stamp_ns: int
    z: FloatArray  # (k, 2) range [m], bearing [rad]


@dataclass
class SlamPipeline:
    """Timing policy + :class:`EkfSlam` (see docs/design.md)."""

    config: SlamConfig
    stats: PipelineStats = field(default_factory=PipelineStats)
    #: The map to start from (default: ``config.map.file`` if set); fixed in localization mode.
    start_map: LandmarkMap | None = None

    def __post_init__(self) -> None:
        if self.start_map is None and self.config.map.file:
            self.start_map = load_map(self.config.map.file)
        self.ekf: Estimator = make_estimator(self.config, self.start_map)
        self.monitor = self._make_monitor(self.config)
        self.warnings: list[tuple[str, str]] = []
        self.map_version = 0
        self.map_stamp_ns = 0
        self._load_start_map()
        self._clear()

    def _clear(self) -> None:
        self._committed: _Wheel | None = None  # the full filter (map included) is here
        self._newest: _Wheel | None = None
        self._raw_newest: tuple[float, float] = (0.0, 0.0)
        self._offset = np.zeros(2)  # (right, left) angle offset after encoder resyncs
        self._pending_wheels: deque[_Wheel] = deque()  # uncommitted, stamps > committed
        self._pending_dets: list[_Detection] = []  # stamps > newest wheel state, sorted
        self._pending_stamps: list[int] = []
        self._last_detection_ns: int | None = None  # stamp of the last applied detection
        self._head: Block | None = None  # robot block at the newest wheel state
        self._twist = (0.0, 0.0)
        self._wheel_dt_ns: int | None = None  # interval of the last two wheel states
        self._cadence = DetectionCadence()
        self._held = False  # the newest wheel state's estimate waits for that detection
        self._superseded: PoseEstimate | None = None  # held, then the next wheel state came
        self._odom = (0.0, 0.0, 0.0)  # dead reckoning at the newest wheel state (odom frame)
        #: a lost mapping filter's relocalization on its own map (None: not recovering)
        self._recovery: Localizer | None = None

    # --- configuration -----------------------------------------------------------------
    @staticmethod
    def _make_monitor(c: SlamConfig) -> ConsistencyMonitor:
        return ConsistencyMonitor(c.consistency.nis_window, c.consistency.nis_min_updates,
                                  c.consistency.nis_probability,
                                  c.consistency.lost_covariance_trace_m2,
                                  c.consistency.late_share_warn, c.landmarks,
                                  c.consistency.look_interval_s)

    def set_config(self, config: SlamConfig) -> None:
        """Apply changed live parameters (noise, gates, geometry); the state is kept."""
        self.config = config
        self.ekf.set_config(config)
        self.monitor = self._make_monitor(config)

    def health(self) -> Health:
        """The consistency monitor's verdict (agv_slam.consistency)."""
        return self.monitor.health()

    def _load_start_map(self) -> None:
        if self.start_map is None:
            return
        self.ekf.load_map(self.start_map)
        self.map_stamp_ns = self.start_map.stamp_ns

    @property
    def localized(self) -> bool:
        """False while a localization has no pose yet (relocalization pending)."""
        return self.ekf.localized

    @property
    def searching(self) -> bool:
        """A global relocalization runs: no pose yet (localization) or lost (mapping)."""
        return not self.ekf.localized or self._recovery is not None

    def set_pose(self, pose: npt.ArrayLike, covariance: npt.ArrayLike) -> bool:
        """A start pose (``/initialpose``) for the committed filter; False in mapping mode
        (the map is anchored to the robot's estimate: moving one would tear the other)."""
        if not self.ekf.set_pose(pose, covariance):
            return False
        self.monitor.clear()  # a new pose: the old one's verdict no longer holds
        if self._committed is not None:
            self._refresh_head()
        self.map_version += 1
        return True

    def current_map(self, stamp_ns: int | None = None) -> LandmarkMap:
        """The map to save: the filter's landmarks and their joint covariance block (mapping)
        or the fixed map (localization), with the current pose and parameters."""
        pose = None if not self.localized else (
            block_pose(self._head) if self._head is not None else self.ekf.pose())
        stamp = self.map_stamp_ns if stamp_ns is None else stamp_ns
        return self.ekf.map_snapshot(stamp, pose)

    def reset(self, reason: str) -> None:
        """Start over: the start map (empty, map_file's, the fixed one), initial pose, no
        buffered events."""
        self.ekf.reset()
        self._load_start_map()
        self.monitor.clear()
        self._clear()
        self.stats.resets += 1
        self.map_version += 1
        self._warn("reset", f"filter reset: {reason}")

    def drain_warnings(self) -> list[tuple[str, str]]:
        """Queued (cause, message) warnings since the last call."""
        out, self.warnings = self.warnings, []
        return out

    def _warn(self, cause: str, message: str) -> None:
        self.warnings.append((cause, message))

    # --- outputs -------------------------------------------------------------------------
    def landmark_map(self) -> tuple[FloatArray, FloatArray]:
        """Confirmed landmarks: (n, 2) positions and (n, 2, 2) covariances in map."""
        return self.ekf.landmarks(), self.ekf.landmark_covariances()

    def odometry_calibration(self) -> dict[str, float]:
        """The estimated odometry scale factors and their standard deviations, keyed as
        /slam/status and metrics.json carry them ({} without ``calibrate_odometry``)."""
        k, sd = self.ekf.odometry_scales(), self.ekf.odometry_scale_sigmas()
        if k is None or sd is None:
            return {}
        return {f"{ODOMETRY_SCALE_KEYS[i]}{suffix}": float(v[i])
                for suffix, v in (("", k), ("_sigma", sd)) for i in range(3)}

    @property
    def committed_stamp_ns(self) -> int | None:
        """Stamp up to which the full filter (map included) has been run."""
        return None if self._committed is None else self._committed.stamp_ns

    @property
    def uncommitted_wheel_states(self) -> int:
        """Wheel states kept after the last commit (bounded by ``detection_latency_s``)."""
        return len(self._pending_wheels)

    def released_estimate(self) -> PoseEstimate | None:
        """The held estimate of the newest wheel state, once no detection is expected at or
        before its stamp any more; else None. Call it after :meth:`on_landmarks`: it hands
        the estimate out once, with the detection applied if it was at or before the stamp.
        """
        if not self._held or self._awaits_detection():
            return None
        self._held = False
        return self._estimate()

    def superseded_estimate(self) -> PoseEstimate | None:
        """The held estimate the last :meth:`on_wheel_state` superseded (its detection came
        too late), once; else None. ``ekf_slam`` drops it (the newer one is what counts);
        ``slam_offline`` writes it, so its output holds every wheel state once."""
        est, self._superseded = self._superseded, None
        return est

    def _awaits_detection(self) -> bool:
        """A detection is expected at or before the newest wheel state and not yet in."""
        newest = None if self._newest is None else self._newest.stamp_ns
        return self._cadence.awaits(newest, self._wheel_dt_ns)

    def _estimate_or_hold(self) -> PoseEstimate | None:
        """The estimate of the wheel state just accepted, or None while it is held."""
        if self._awaits_detection():
            self._held = True
            self.stats.estimates_held += 1
            return None
        return self._estimate()

    # --- events in ---------------------------------------------------------------------
    def on_wheel_state(self, stamp_ns: int, left_position: float, right_position: float,
                       left_velocity: float = math.nan, right_velocity: float = math.nan
                       ) -> PoseEstimate | None:
        """A wheel state (cumulative angles [rad], rates [rad/s] or NaN); its estimate, or
        None when it was rejected or is held for an expected detection."""
        c = self.config
        if not (math.isfinite(left_position) and math.isfinite(right_position)):
            self.stats.nonfinite += 1
            self._warn("nonfinite", "ignored a joint state with non-finite wheel angles")
            return None
        stamp_ns = int(stamp_ns)
        if self._newest is not None:
            back_ns = self._newest.stamp_ns - stamp_ns
            if back_ns == 0:
                self.stats.duplicate_stamps += 1
                return None
            if back_ns > 0:
                if back_ns > c.timing.time_jump_reset_s * 1e9:
                    self.reset(f"time jumped back by {back_ns * 1e-9:.3f} s (bag loop or "
                               "restarted source)")
                else:
                    self.stats.late_wheel_states += 1
                    self._warn("late_joint_state",
                               f"dropped a joint state {back_ns * 1e-9:.3f} s older than the "
                               "newest one")
                    return None
        self.stats.wheel_states += 1
        self._superseded = None
        if self._held:  # the expected detection did not come before this wheel state
            self._superseded = self._estimate()
            self._held = False
            self._cadence.expect_ns = None  # expect again from the next detection on
            self.stats.held_superseded += 1
        raw = (float(right_position), float(left_position))
        if self._newest is None:
            self._offset[:] = 0.0
            w = _Wheel(stamp_ns, raw[0], raw[1])
            self._newest = self._committed = w
            self._raw_newest = raw
            self._drop_detections_before(stamp_ns, inclusive=False)
            self._twist = self._twist_from(right_velocity, left_velocity, 0.0, 0.0, 0.0)
            while self._pending_stamps and self._pending_stamps[0] <= stamp_ns:
                self._pending_stamps.pop(0)
                self._apply_detection(self._pending_dets.pop(0))  # exactly at this state
            self._refresh_head()
            return self._estimate_or_hold()
        self._wheel_dt_ns = stamp_ns - self._newest.stamp_ns
        dt = self._wheel_dt_ns * 1e-9
        d_r, d_l = raw[0] - self._raw_newest[0], raw[1] - self._raw_newest[1]
        bound = c.timing.max_plausible_wheel_speed_rad_s * dt + _ENCODER_SLACK_RAD
        if max(abs(d_r), abs(d_l)) > bound:
            self.stats.encoder_resyncs += 1
            self._warn("encoder_jump",
                       f"wheel increment ({d_r:.3f}, {d_l:.3f}) rad in {dt:.3f} s is implausible "
                       "(encoder reset?): resynchronized without moving the estimate")
            self._offset += (d_r, d_l)
            d_r = d_l = 0.0
        self._raw_newest = raw
        prev = self._newest
        w = _Wheel(stamp_ns, float(raw[0] - self._offset[0]), float(raw[1] - self._offset[1]))
        self._newest = w
        self._pending_wheels.append(w)
        self._twist = self._twist_from(right_velocity, left_velocity, d_r, d_l, dt)
        assert self._head is not None
        self._head = self._propagate_head(self._head, prev, w)
        self._odom = self._dead_reckon(self._odom, prev, w)
        applied = False
        while self._pending_stamps and self._pending_stamps[0] <= stamp_ns:
            self._pending_stamps.pop(0)
            self._apply_at(self._pending_dets.pop(0))
            applied = True
        if applied:
            self._refresh_head()
        horizon = stamp_ns - round(c.timing.detection_latency_s * 1e9)
        while self._pending_wheels and self._pending_wheels[0].stamp_ns <= horizon:
            self._commit(self._pending_wheels.popleft())  # the head is unchanged by this
        return self._estimate_or_hold()

    def on_landmarks(self, stamp_ns: int, points_laser: npt.ArrayLike) -> bool:
        """Detections (N, 2) in the laser frame at ``stamp_ns``; False if dropped.

        Then call :meth:`released_estimate` (the estimate held for this detection).
        """
        stamp_ns = int(stamp_ns)
        self._cadence.note(stamp_ns, None if self._newest is None else self._newest.stamp_ns,
                           self._wheel_dt_ns)
        pts = np.asarray(points_laser, dtype=float).reshape(-1, 2)
        finite = np.all(np.isfinite(pts), axis=1)
        if not np.all(finite):
            self.stats.nonfinite += int(np.count_nonzero(~finite))
            self._warn("nonfinite", "ignored non-finite landmark detections")
            pts = pts[finite]
        self.stats.detections += 1
        if stamp_ns == self._last_detection_ns:
            self.stats.duplicate_stamps += 1
            return False
        late_ns = 0
        if self._committed is not None:
            horizon = self._newest.stamp_ns - round(self.config.timing.detection_latency_s * 1e9) \
                if self._newest is not None else stamp_ns
            late_ns = max(self._committed.stamp_ns - stamp_ns, horizon - stamp_ns)
        if late_ns > 0:
            self.stats.late_detections += 1
            self.monitor.on_late()
            self._warn("late_detection",
                       f"dropped landmarks {late_ns * 1e-9:.3f} s older than the filter accepts "
                       "(the last applied detection, or detection_latency_s behind the newest "
                       "joint state)")
            return False
        det = _Detection(stamp_ns, range_bearing_from_points(pts))
        if self._newest is not None and stamp_ns <= self._newest.stamp_ns:
            self._apply_at(det)  # its wheel state is known: apply now, at its own stamp
            self._refresh_head()
            return True
        k = bisect.bisect_left(self._pending_stamps, stamp_ns)
        if k < len(self._pending_stamps) and self._pending_stamps[k] == stamp_ns:
            self.stats.duplicate_stamps += 1
            return False
        self._pending_stamps.insert(k, stamp_ns)
        self._pending_dets.insert(k, det)
        if len(self._pending_dets) > _MAX_PENDING_DETECTIONS:
            self._pending_stamps.pop(0)
            self._pending_dets.pop(0)
            self.stats.dropped_pending += 1
            self._warn("pending_overflow", "too many buffered detections (no joint states?): "
                       "dropped the oldest")
        return True

    # --- internals ------------------------------------------------------------------------
    def _twist_from(self, wr: float, wl: float, d_r: float, d_l: float, dt: float
                    ) -> tuple[float, float]:
        c = self.config
        if not (math.isfinite(wr) and math.isfinite(wl)):
            if dt <= 0.0:
                return (0.0, 0.0)
            wr, wl = d_r / dt, d_l / dt
        scales = self.ekf.odometry_scales()
        if scales is not None:
            r = c.robot.wheel_radius_m
            return wheel_rates_to_twist(wr * r * scales[1], wl * r * scales[0], 1.0,
                                        c.robot.half_separation_m * scales[2])
        return wheel_rates_to_twist(wr, wl, c.robot.wheel_radius_m, c.robot.half_separation_m)

    def _drop_detections_before(self, stamp_ns: int, inclusive: bool) -> None:
        k = (bisect.bisect_right if inclusive else bisect.bisect_left)(self._pending_stamps,
                                                                       stamp_ns)
        if k:
            self.stats.late_detections += k
            for _ in range(k):
                self.monitor.on_late()
            del self._pending_stamps[:k]
            del self._pending_dets[:k]

    def _substeps(self, dt_s: float) -> int:
        n = max(1, math.ceil(dt_s / self.config.timing.max_predict_step_s - 1e-9))
        return min(n, _MAX_SUBSTEPS)

    def _advance(self, stamp_ns: int, phi_r: float, phi_l: float) -> None:
        """Predict the committed filter to ``stamp_ns`` at angles (φ_r, φ_l)."""
        assert self._committed is not None
        c0 = self._committed
        dt = (stamp_ns - c0.stamp_ns) * 1e-9
        if dt > 0.0:
            n = self._substeps(dt)
            if n > 1:
                self.stats.gap_substeps += n - 1
            d_r, d_l = (phi_r - c0.phi_r) / n, (phi_l - c0.phi_l) / n
            try:
                for _ in range(n):
                    self.ekf.predict(d_r, d_l)
                    if self._recovery is not None:
                        self._recovery.predict(d_r, d_l)
            except SlamError as exc:
                self.stats.errors += 1
                self._warn("prediction_error", str(exc))
        self._committed = _Wheel(stamp_ns, phi_r, phi_l)

    def _apply_detection(self, det: _Detection) -> None:
        """Update the committed filter (which is at ``det.stamp_ns``) with a detection."""
        self._last_detection_ns = det.stamp_ns
        allow_new = not (self.config.consistency.freeze_map_on_error
                         and self.monitor.health().level >= DiagnosticLevel.ERROR)
        relocalized = self.ekf.relocalizations
        if self._recover(det):
            return
        try:
            rep = self.ekf.observe(det.z, det.stamp_ns * 1e-9, allow_new=allow_new)
        except SlamError as exc:
            self.stats.errors += 1
            self._warn("update_error", str(exc))
            return
        if self.ekf.relocalizations != relocalized:
            self.monitor.clear()  # a new pose: the old one's verdict (lost) no longer holds
        self.monitor.on_updates(rep.nis)
        self.monitor.on_solver(rep.solver_failures)
        if rep.solver_failures:
            self.stats.errors += rep.solver_failures
            self._warn("solver_error", "the smoother's optimizer failed: the last good "
                       "estimate is kept, the graph rebuilt from it")
        self.monitor.on_matches(rep.established_visible, rep.established_matched,
                                rep.map_evidence, det.stamp_ns * 1e-9,
                                detections=rep.n_detections)
        self.stats.count_report(rep)
        if rep.updated or rep.initialized or rep.deleted or rep.merged:
            self.map_version += 1
            self.map_stamp_ns = det.stamp_ns

    def _recover(self, det: _Detection) -> bool:
        """A mapping filter lost by match starvation (its map no longer matches: a kidnap)
        relocalizes on its own map instead of updating it: a :class:`Localizer` on the
        current landmarks (means and joint covariance) without a start pose, predicted with
        the same wheel increments; once it has confirmed a pose, the robot is re-seated there
        (uncorrelated with the map) and the monitor cleared. True while recovering."""
        ekf = self.ekf
        if not (ekf.estimates_map and self.config.map.recover_when_lost):
            return False
        if self._recovery is None:
            if not self.monitor.starved or ekf.n_landmarks < self.config.map.relocalization_min_matches:
                return False
            # the map as it would be saved; the filter's landmark block is not updated
            # while recovering, so the covariance may stay a view of it
            self._recovery = Localizer(self.config, self.current_map())
            self._recovery.relocalize()  # anywhere on it
            self.stats.lost_declared += 1
            self._warn("recovering", f"lost: relocalizing on the map's {ekf.n_landmarks} "
                       "landmarks (the map is not updated meanwhile)")
        rec = self._recovery
        try:
            rec.observe(det.z, det.stamp_ns * 1e-9)
        except SlamError as exc:
            self.stats.errors += 1
            self._warn("update_error", str(exc))
            return True
        self.stats.detections_applied += 1
        if not rec.localized:
            return True
        ekf.reseat_robot(rec.pose(), rec.pose_covariance())
        self._recovery = None
        self.monitor.clear()
        self.stats.recoveries += 1
        self.map_version += 1
        x, y, th = rec.pose()
        self._warn("recovered", f"relocalized on the map at ({x:.3f}, {y:.3f}, {th:.3f}); "
                   "mapping resumes")
        return True

    def _commit(self, w: _Wheel) -> None:
        """Predict the full filter from the committed point to wheel state ``w``."""
        self._advance(w.stamp_ns, w.phi_r, w.phi_l)

    def _apply_at(self, det: _Detection) -> None:
        """Commit exactly up to ``det.stamp_ns`` (committed ≤ stamp ≤ newest), then update."""
        assert self._committed is not None
        while self._pending_wheels and self._pending_wheels[0].stamp_ns <= det.stamp_ns:
            self._commit(self._pending_wheels.popleft())
        c0 = self._committed
        if det.stamp_ns > c0.stamp_ns:
            w = self._pending_wheels[0]  # the first wheel state after the detection
            f = (det.stamp_ns - c0.stamp_ns) / (w.stamp_ns - c0.stamp_ns)
            self._advance(det.stamp_ns, c0.phi_r + f * (w.phi_r - c0.phi_r),
                          c0.phi_l + f * (w.phi_l - c0.phi_l))
        self._apply_detection(det)

    def _propagate_head(self, b: Block, prev: _Wheel, w: _Wheel) -> Block:
        """Robot block moved from wheel state ``prev`` to ``w`` — the same sub-steps and
        increments as :meth:`_advance` uses, so the bits match a later commit."""
        n = self._substeps((w.stamp_ns - prev.stamp_ns) * 1e-9)
        d_r, d_l = (w.phi_r - prev.phi_r) / n, (w.phi_l - prev.phi_l) / n
        step = self.ekf.predict_block
        for _ in range(n):
            b = step(b, d_r, d_l)
        return b

    def _dead_reckon(self, pose: tuple[float, float, float], prev: _Wheel, w: _Wheel
                     ) -> tuple[float, float, float]:
        """Odometry pose moved from wheel state ``prev`` to ``w``: the filter's mean motion
        (same arcs, same sub-steps), without corrections."""
        n = self._substeps((w.stamp_ns - prev.stamp_ns) * 1e-9)
        robot = self.config.robot
        return dead_reckon(pose, (w.phi_r - prev.phi_r) / n, (w.phi_l - prev.phi_l) / n, n,
                           robot.wheel_radius_m, robot.half_separation_m,
                           self.ekf.odometry_scales())

    def _refresh_head(self) -> None:
        """Recompute the published robot block: committed filter + uncommitted wheel states."""
        assert self._committed is not None
        b = self.ekf.robot_block()
        prev = self._committed
        for w in self._pending_wheels:
            b = self._propagate_head(b, prev, w)
            prev = w
        self._head = b

    def _estimate(self) -> PoseEstimate:
        """The cached robot block at the newest wheel state, as an estimate."""
        assert self._head is not None and self._newest is not None
        cov = block_covariance(self._head)
        self.monitor.on_pose_covariance(float(cov[0, 0] + cov[1, 1]))
        return PoseEstimate(self._newest.stamp_ns, block_pose(self._head), cov,
                            self._twist[0], self._twist[1], np.array(self._odom))
