"""The whole stack in one process: simulator, detector, SLAM pipeline and tracker on one
simulated clock, with the delays of the DDS stack modelled explicitly.

No rclpy, no DDS. The cores the four nodes wrap are stepped exactly as the nodes step them
(:mod:`agv_hw_sim.sim_core` at ``physics_rate_hz``, :func:`agv_slam.detector.landmarks_in_scan`
on every scan, :class:`agv_slam.slam_pipeline.SlamPipeline` on every joint state and
detection set, :class:`agv_control.tracker_core.TrackerCore` on every pose and watchdog tick),
and every message between them is an event delivered after a fixed delay in sim time
(:class:`LoopTiming`). The metrics are those of ``make demo`` (``bringup.report.compute_metrics``,
one ``metrics.json`` schema); a run is deterministic for a seed.

    from bringup import closed_loop as cl
    setup = cl.seeded_setup(cl.load_setup(profile="hard"), seed=3)
    result = cl.run_closed_loop(setup)
    result.metrics["slam_pose"]["rmse_m"]

Design notes: ``docs/design.md`` (bringup/closed_loop.py).
"""

from __future__ import annotations

import dataclasses
import heapq
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import numpy.typing as npt

from agv_control.errors import AgvControlError
from agv_control.follow_path import GoalEnd, PathGoal
from agv_control.tracker_core import PoseSample, Status, TrackerConfig, TrackerCore
from agv_hw_sim.sim_core import AgvSimulator, CommandGate, SimConfig
from agv_hw_sim.world import World, default_world, load_world
from agv_msgs_py.config import ConfigError, config_from_mapping
from agv_msgs_py.geometry import covariance_ellipse, wrap_angles
from agv_slam.detector_base import DetectorConfig, ScanError
from agv_slam.map_file import LandmarkMap
from agv_slam.pipeline_io import PoseEstimate
from agv_slam.scan_landmarks import landmarks_in_scan
from agv_slam.slam_config import SlamConfig
from agv_slam.slam_pipeline import SlamPipeline
from bringup import metrics as mt
from bringup import profiles
from bringup import supervisor as sv
from bringup.demo import TAIL_S, TrajectoryEnd
from bringup.report import RunData, SensorSetup, TimedPoses, compute_metrics

FloatArray = npt.NDArray[np.float64]

#: The node sections of a stack params file the loop reads.
NODES = ("agv_sim", "landmark_detector", "ekf_slam", "backstepping_tracker")
#: Degrees of freedom of the pose NEES (x, y, θ).
NEES_DOF = 3


def chi2_3_cdf(x: float) -> float:
    """CDF of the χ² distribution with 3 degrees of freedom:
    erf(√(x/2)) − √(2x/π)·exp(−x/2)."""
    if x <= 0.0:
        return 0.0
    return math.erf(math.sqrt(0.5 * x)) - math.sqrt(2.0 * x / math.pi) * math.exp(-0.5 * x)


def chi2_3_quantile(p: float) -> float:
    """Inverse of :func:`chi2_3_cdf` (bisection to 1e-12)."""
    lo, hi = 0.0, 100.0
    while hi - lo > 1e-12:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if chi2_3_cdf(mid) < p else (lo, mid)
    return 0.5 * (lo + hi)


#: The one-run 95 % band of a 3-dof NEES sample: [χ²₃(0.025), χ²₃(0.975)] = [0.216, 9.348].
NEES_BAND = (chi2_3_quantile(0.025), chi2_3_quantile(0.975))
#: Interval of the NEES series kept for the sweep's figure [s].
NEES_SERIES_PERIOD_S = 1.0


class LoopError(ValueError):
    """A bad setup of the in-process loop (the message names the parameter)."""


@dataclass(frozen=True)
class LoopTiming:
    """Delays of the DDS stack [s of wall time], from a message's stamp to its delivery.

    The detector's output reaches ekf_slam about 4 ms after its scan (detection, one DDS
    hop), the estimate the tracker and the command the simulator about 2 ms each (a filter
    update or a tracker step, one hop), joint states ekf_slam about 1.5 ms after their stamp:
    8 ms from a scan to its command, the order of the live stack's scan → ``/cmd_vel`` median
    on this 2-core machine (8-15 ms, ``make bench``: bench/bench_live.py,
    docs/results/bench.md). With these values the loop's medians over seeds lie within the
    spread of ``make demo`` runs (docs/results/closed_loop_vs_dds.md). Sim time runs
    ``real_time_factor`` times faster than wall time, so in sim time each delay is that many
    times longer (:meth:`in_sim_time`).
    """

    wheel_latency_s: float = 0.0015  # /joint_states, /ground_truth stamp → ekf_slam, tracker
    detection_latency_s: float = 0.004  # /scan stamp → its /landmarks at ekf_slam
    pose_latency_s: float = 0.002  # /slam/odom publish → backstepping_tracker
    command_latency_s: float = 0.002  # /cmd_vel publish → agv_sim

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v <= 1.0):
                raise LoopError(f"timing.{f.name}: must be a number in [0, 1] s, got {v!r}")

    def in_sim_time(self, real_time_factor: float) -> LoopTiming:
        """The same delays in sim seconds when sim time runs ``real_time_factor`` x wall."""
        return LoopTiming(*(real_time_factor * getattr(self, f.name)
                            for f in dataclasses.fields(self)))


@dataclass(frozen=True)
class ScanRelay:
    """Scans between agv_sim and landmark_detector as a faulty link passes them: every
    ``drop_every``-th scan lost (0: none), each delivered ``delay_s`` of sim time late.

    The in-process form of tests/test_reliability_faults.py's relay on ``/scan_relay``.
    """

    drop_every: int = 0  # [scans] 0 = none dropped; 2 = every second one
    delay_s: float = 0.0  # [s] sim time from a scan's stamp to its detection, added

    def __post_init__(self) -> None:
        if not (isinstance(self.drop_every, int) and (self.drop_every == 0
                                                      or self.drop_every >= 2)):
            raise LoopError(f"scan_relay.drop_every: 0 or an integer >= 2, got "
                            f"{self.drop_every!r}")
        if not (math.isfinite(self.delay_s) and 0.0 <= self.delay_s <= 1.0):
            raise LoopError(f"scan_relay.delay_s: must be in [0, 1] s, got {self.delay_s!r}")


@dataclass(frozen=True)
class GoalEvent:
    """A path given to the tracker at run time, as a ``follow_path`` goal is: at ``at_s`` of
    sim time, ``points_xy`` (map frame [m]) at ``cruise_speed_m_s`` (0: the tracker's)."""

    at_s: float
    points_xy: tuple[tuple[float, float], ...]
    cruise_speed_m_s: float = 0.0


@dataclass(frozen=True)
class StackSetup:
    """What the loop runs: the four nodes' configurations and the world."""

    sim: SimConfig
    detector: DetectorConfig
    slam: SlamConfig
    tracker: TrackerConfig
    world: World
    pose_source: str = "slam"  # "slam" (/slam/odom) or "ground_truth"
    timing: LoopTiming = field(default_factory=LoopTiming)
    scan_relay: ScanRelay = field(default_factory=ScanRelay)
    goals: tuple[GoalEvent, ...] = ()  # paths given at run time; the run ends with the last

    def __post_init__(self) -> None:
        if self.pose_source not in ("slam", "ground_truth"):
            raise LoopError(f"pose_source: 'slam' or 'ground_truth', got {self.pose_source!r}")


def stack_parameters(params_file: str | Path = sv.DEFAULT_PARAMS_FILE,
                     profile: str = "default") -> dict[str, dict[str, Any]]:
    """``{node: dotted parameters}`` of a params file with a profile's overlay merged over it
    (what ``demo.py --profile`` writes to ``<output>/stack.yaml``), ``/**`` applied."""
    if profile not in profiles.PROFILES:
        raise LoopError(f"profile: unknown {profile!r} (known: {', '.join(profiles.PROFILES)})")
    sections = sv.load_stack_sections(params_file)
    overlay = profiles.PROFILES[profile].overlay
    if overlay is not None:
        for name, params in sv.load_stack_sections(overlay).items():
            sections.setdefault(name, {}).update(params)
    wildcard = sections.pop(sv.WILDCARD, {})
    return {node: {**wildcard, **sections.get(node, {})} for node in NODES}


def load_setup(params_file: str | Path = sv.DEFAULT_PARAMS_FILE, profile: str = "default", *,
               overrides: Mapping[str, Any] | None = None, world_file: str | Path | None = None,
               pose_source: str = "slam", timing: LoopTiming | None = None) -> StackSetup:
    """The stack of ``make demo --profile PROFILE`` as configurations.

    ``overrides``: ``{"node.param": value}`` (``ekf_slam.landmarks.tentative_min_span_s``, ``agv_sim.seed``,
    ``agv_sim.laser.rate_hz``); an unknown node or parameter raises :class:`ConfigError`
    naming it. The initial poses of the simulator and the EKF are the trajectory's start,
    as ``demo.py`` sets them.
    """
    from agv_control.trajectories import trajectory_from_parameters

    params = stack_parameters(params_file, profile)
    overrides = dict(overrides or {})
    for key in overrides:
        node, dot, _ = str(key).partition(".")
        if node not in NODES or not dot:
            raise ConfigError(str(key), f"unknown node section {node!r} (an override is "
                              f"'node.parameter', node one of {', '.join(NODES)})")
    for key, value in overrides.items():
        if key.startswith("backstepping_tracker."):
            params["backstepping_tracker"][key.partition(".")[2]] = value
    traj = trajectory_from_parameters(params["backstepping_tracker"])
    start = {k: float(v) for k, v in zip(("initial_x_m", "initial_y_m", "initial_yaw_rad"),
                                         traj.start_pose(), strict=True)}
    params["agv_sim"].update(start)
    params["ekf_slam"].update(start)
    for key, value in overrides.items():  # after the start: an explicit initial pose wins
        node, _, name = key.partition(".")
        params[node][name] = value

    def build(cls: type[Any], node: str) -> Any:
        try:
            return config_from_mapping(cls, params[node])
        except ConfigError as exc:
            raise ConfigError(f"{node}.{exc.parameter}", exc.reason) from None

    sim = build(SimConfig, "agv_sim")
    if world_file is None:
        world_file = sim.world_file or (profiles.PROFILES[profile].world or None)
    world = load_world(world_file) if world_file else default_world()
    return StackSetup(sim, build(DetectorConfig, "landmark_detector"), build(SlamConfig, "ekf_slam"),
                      build(TrackerConfig, "backstepping_tracker"), world, pose_source,
                      timing or LoopTiming())


def seeded_setup(setup: StackSetup, seed: int, *, geometry_error: float = 0.0,
                 start_error: bool = True, walkers: bool = True) -> StackSetup:
    """The setup of one Monte Carlo run: ``seed`` drives the simulator's noise (laser,
    encoders, slip), the true start pose (drawn from the EKF's initial σ around the
    nominal start), where each walker starts on its path and, with ``geometry_error`` > 0,
    the true wheel radii and separation (each scale uniform in 1 ± geometry_error)."""
    if not 0.0 <= geometry_error < 0.5:
        raise LoopError(f"geometry_error: must be in [0, 0.5), got {geometry_error}")
    rng_start, rng_walk, rng_geom = (np.random.default_rng(s) for s in
                                     np.random.SeedSequence(int(seed)).spawn(3))
    sim = dataclasses.replace(setup.sim, seed=int(seed))
    if start_error:
        c = setup.slam
        d = rng_start.normal(0.0, 1.0, 3) * (c.initial_sigma_xy_m, c.initial_sigma_xy_m,
                                             c.initial_sigma_yaw_rad)
        sim = dataclasses.replace(sim, initial_x_m=sim.initial_x_m + float(d[0]),
                                  initial_y_m=sim.initial_y_m + float(d[1]),
                                  initial_yaw_rad=float(wrap_angles(sim.initial_yaw_rad + d[2])))
    if geometry_error > 0.0:
        k = 1.0 + rng_geom.uniform(-geometry_error, geometry_error, 3)
        sim = dataclasses.replace(sim, true_geometry=dataclasses.replace(
            sim.true_geometry, left_wheel_radius_scale=float(k[0]),
            right_wheel_radius_scale=float(k[1]), wheel_separation_scale=float(k[2])))
    world = setup.world
    if walkers and world.walkers:
        moved = tuple(dataclasses.replace(w, start_m=float(rng_walk.uniform(0.0, w.cum_m[-1])))
                      for w in world.walkers)
        world = dataclasses.replace(world, walkers=moved)
    return dataclasses.replace(setup, sim=sim, world=world)


@dataclass
class LoopResult:
    """One run: the metrics (``metrics.json`` schema), the recorded streams and the costs."""

    metrics: dict[str, Any]
    run: RunData
    status: str  # "finished", or "timeout: ..." when the trajectory's end was never reached
    lyapunov_t: FloatArray  # [s] stamps of the tracker's Lyapunov values
    lyapunov: FloatArray  # V0 of Eq. (6) per command while tracking
    nees_t: FloatArray  # [s] stamps of the published estimates
    nees: FloatArray  # 3-dof pose NEES of each published estimate against the truth
    cpu_s: float
    wall_s: float
    sim_s: float
    tracker_statuses: dict[str, int] = field(default_factory=dict)
    landmark_map: LandmarkMap | None = None  # the final map (as ~/save_map writes it)
    goal_ends: list[tuple[float, GoalEnd]] = field(default_factory=list)  # StackSetup.goals

    @property
    def x_real_time_per_cpu_s(self) -> float:
        return self.sim_s / self.cpu_s if self.cpu_s > 0 else math.inf


def nees_summary(t: FloatArray, nees: FloatArray, period_s: float = NEES_SERIES_PERIOD_S
                 ) -> dict[str, Any]:
    """Mean, median and the share inside the one-run 95 % χ²₃ band of a NEES series, and
    the series averaged over ``period_s`` bins from the first stamp (for the sweep's
    across-runs average)."""
    ok = np.isfinite(nees)
    lo, hi = NEES_BAND
    if not ok.any():
        return {"mean": math.nan, "median": math.nan, "in_band_share": math.nan,
                "samples": 0, "series_period_s": period_s, "series": []}
    tt, vv = t[ok], nees[ok]
    bins = np.floor((tt - tt[0]) / period_s).astype(np.int64)
    series = [float(np.mean(vv[bins == b])) if np.any(bins == b) else math.nan
              for b in range(int(bins[-1]) + 1)]
    return {"mean": float(np.mean(vv)), "median": float(np.median(vv)),
            "in_band_share": float(np.mean((vv >= lo) & (vv <= hi))), "samples": int(vv.size),
            "series_period_s": period_s, "series": series}


def pose_nees(t: FloatArray, est: FloatArray, cov: FloatArray, t_true: FloatArray,
              truth: FloatArray) -> FloatArray:
    """(N,) NEES eᵀP⁻¹e of the (x, y, θ) estimates ``est`` with covariances ``cov`` (N, 3, 3)
    at stamps ``t`` against ``truth`` interpolated there (NaN outside the truth's span)."""
    nees = np.full(t.size, np.nan)
    if not t.size or not np.size(t_true):
        return nees
    e = est - mt.interpolate_poses(t, t_true, truth)
    e[:, 2] = wrap_angles(e[:, 2])
    ok = np.all(np.isfinite(e), axis=1)
    if ok.any():
        nees[ok] = np.einsum("ki,ki->k", e[ok],
                             np.linalg.solve(cov[ok], e[ok][..., None])[..., 0])
    return nees


class _Events:
    """A time-ordered queue of deliveries [ns]; equal times keep their order of sending."""

    def __init__(self) -> None:
        self._heap: list[tuple[int, int, Callable[..., None], tuple[Any, ...]]] = []
        self._seq = 0

    def send(self, t_ns: int, handler: Callable[..., None], *args: Any) -> None:
        heapq.heappush(self._heap, (int(t_ns), self._seq, handler, args))
        self._seq += 1

    def deliver_until(self, t_ns: int) -> None:
        heap = self._heap
        while heap and heap[0][0] <= t_ns:
            t, _, handler, args = heapq.heappop(heap)
            handler(t, *args)


class _Loop:
    """The four nodes' callbacks, as events on one clock (see the module docstring)."""

    def __init__(self, setup: StackSetup) -> None:
        self.setup = setup
        s = setup.sim
        timing = setup.timing.in_sim_time(s.real_time_factor)
        self.sim = AgvSimulator(s, setup.world)
        self.gate = CommandGate(s.cmd_timeout_s)
        self.pipe = SlamPipeline(setup.slam)
        self.core = TrackerCore(setup.tracker)
        traj = self.core.trajectory
        self.end = TrajectoryEnd(tuple(float(v) for v in traj.sample(traj.duration_s).pose),
                                 traj.duration_s)
        self.events = _Events()
        ns = 1e9
        self.lat_wheel = round(timing.wheel_latency_s * ns)
        self.lat_det = round((timing.detection_latency_s + setup.scan_relay.delay_s) * ns)
        self.lat_pose = round(timing.pose_latency_s * ns)
        self.lat_cmd = round(timing.command_latency_s * ns)
        lc = s.laser

        def f32(v: float) -> float:
            """A LaserScan float32 field as the detector receives it."""
            return float(np.float32(v))

        self._scan = SimpleNamespace(
            header=SimpleNamespace(frame_id=s.robot.laser_frame_id),
            angle_min=f32(lc.angle_min_rad), angle_increment=f32(lc.resolution_rad),
            angle_max=f32(lc.angle_min_rad + lc.resolution_rad * (lc.beam_count - 1)),
            range_min=f32(lc.min_range_m), range_max=f32(lc.max_range_m),
            ranges=np.zeros(0, dtype=np.float32))
        self._pose_since_tick = False
        self._health_key: tuple[int, str] | None = None
        self._calib_period_ns = round(ns / setup.slam.outputs.publish_rate_hz)
        self._next_calib_ns = 0
        # recordings (what the recorder would write)
        self.gt_t: list[float] = []
        self.gt: list[FloatArray] = []
        self.slam_t: list[float] = []
        self.slam: list[FloatArray] = []
        self.slam_cov: list[FloatArray] = []
        self.ref_t: list[float] = []
        self.ref: list[tuple[float, float, float]] = []
        self.err_t: list[float] = []
        self.err: list[FloatArray] = []
        self.lyap_t: list[float] = []
        self.lyap: list[float] = []
        self.calibration: list[list[float]] = []
        self.statuses: dict[str, int] = {}
        self.health_changes: list[tuple[float, int, str]] = []  # /slam/status changes
        self.counts = {t: 0 for t in ("/scan", "/joint_states", "/landmarks", "/slam/odom",
                                      "/cmd_vel", "/reference_pose")}
        self.goal: PathGoal | None = None  # the running goal (follow_path's bookkeeping)
        self.goal_ends: list[tuple[float, GoalEnd]] = []  # (sim time [s], how it ended)

    # --- agv_sim -----------------------------------------------------------------------
    def _state(self, t_ns: int) -> None:
        """/joint_states and /ground_truth of the current physics state."""
        sim = self.sim
        enc, rates, pose = sim.encoder_angles(), sim.wheel_rates, sim.pose
        self.counts["/joint_states"] += 1
        self.gt_t.append(t_ns * 1e-9)
        self.gt.append(pose)
        self.events.send(t_ns + self.lat_wheel, self._on_joint_state, t_ns, enc, rates)
        if self.setup.pose_source == "ground_truth":
            v, w = sim.twist
            self.events.send(t_ns + self.lat_wheel, self._on_pose, PoseSample(
                t_ns * 1e-9, pose, np.diag([1e-6, 1e-6, 1e-6]), v, w))

    def _scan_now(self, t_ns: int) -> None:
        """/scan → landmark_detector → /landmarks, delivered after the detection latency."""
        self.counts["/scan"] += 1
        drop = self.setup.scan_relay.drop_every
        if drop and self.counts["/scan"] % drop == 0:
            return  # lost between agv_sim and the detector
        self._scan.ranges = self.sim.scan().astype(np.float32)
        try:
            pts = landmarks_in_scan(self._scan, self.setup.detector).points  # type: ignore[arg-type]
        except ScanError:
            return  # the node skips such a scan: nothing published
        self.counts["/landmarks"] += 1
        self.events.send(t_ns + self.lat_det, self._on_landmarks, t_ns, pts)

    def _on_cmd(self, _t: int, v: float, w: float, stamp_ns: int) -> None:
        self.gate.offer(v, w, self.sim.time_s, stamp_ns * 1e-9)

    # --- ekf_slam ----------------------------------------------------------------------
    def _on_joint_state(self, t_ns: int, stamp_ns: int, enc: FloatArray, rates: FloatArray
                        ) -> None:
        est = self.pipe.on_wheel_state(stamp_ns, float(enc[0]), float(enc[1]),
                                       float(rates[0]), float(rates[1]))
        self._after_slam(t_ns)
        if est is not None:
            self._publish_estimate(t_ns, est)

    def _on_landmarks(self, t_ns: int, stamp_ns: int, pts: FloatArray) -> None:
        self.pipe.on_landmarks(stamp_ns, pts)
        est = self.pipe.released_estimate()
        if est is not None:
            self._publish_estimate(t_ns, est)
        self._after_slam(t_ns)

    def _after_slam(self, t_ns: int) -> None:
        """Warnings drained, /slam/status on a change of health, calibration samples."""
        pipe = self.pipe
        if pipe.warnings:
            pipe.drain_warnings()
        h = pipe.health()
        key = (int(h.level), h.cause)
        if key != self._health_key:
            self._health_key = key
            self.health_changes.append((t_ns * 1e-9, key[0], key[1]))
            self.events.send(t_ns + self.lat_pose, self._on_estimator_status, int(h.level),
                             h.message)
        if t_ns >= self._next_calib_ns:
            self._next_calib_ns = t_ns + self._calib_period_ns
            cal = pipe.odometry_calibration()
            if cal:
                keys = [*mt.CALIBRATION_KEYS, *(f"{k}_sigma" for k in mt.CALIBRATION_KEYS)]
                self.calibration.append([t_ns * 1e-9, *(cal[k] for k in keys)])

    def _publish_estimate(self, t_ns: int, est: PoseEstimate) -> None:
        if not self.pipe.localized:
            return
        self.counts["/slam/odom"] += 1
        self.slam_t.append(est.stamp_ns * 1e-9)
        self.slam.append(est.pose)
        self.slam_cov.append(est.covariance)
        if self.setup.pose_source == "slam":
            self.events.send(t_ns + self.lat_pose, self._on_pose, PoseSample(
                est.stamp_ns * 1e-9, est.pose, est.covariance, est.linear_velocity,
                est.angular_velocity))

    # --- backstepping_tracker ----------------------------------------------------------
    def _on_goal(self, t_ns: int, event: GoalEvent) -> None:
        """A path given at run time, as the node's follow_path execute callback takes it (a
        refused one raises: a test's goal is meant to be feasible)."""
        core = self.core
        traj = core.path_trajectory(np.asarray(event.points_xy, dtype=float),
                                    event.cruise_speed_m_s)
        if self.goal is not None:
            self.goal_ends.append((t_ns * 1e-9, self.goal.preempted("a newer goal", core.pose)))
        core.follow(traj)
        self.goal = PathGoal(traj)
        self.end = TrajectoryEnd(tuple(float(v) for v in traj.sample(traj.duration_s).pose),
                                 traj.duration_s)

    def _on_estimator_status(self, _t: int, level: int, message: str) -> None:
        self.core.on_estimator_status(level, message)

    def _on_pose(self, t_ns: int, sample: PoseSample) -> None:
        self._pose_since_tick = True
        self.core.on_pose(dataclasses.replace(sample, received_s=t_ns * 1e-9))
        self._control(t_ns)

    def _on_watchdog(self, t_ns: int) -> None:
        if not self._pose_since_tick:
            self._control(t_ns)
        self._pose_since_tick = False
        self.events.send(t_ns + round(1e9 / self.setup.tracker.rate_hz), self._on_watchdog)

    def _control(self, t_ns: int) -> None:
        if t_ns == 0:
            return  # the node's "no clock yet"
        now_s = t_ns * 1e-9
        try:
            out = self.core.step(now_s)
        except AgvControlError:
            self.events.send(t_ns + self.lat_cmd, self._on_cmd, 0.0, 0.0, t_ns)
            return
        if out is None:
            return
        if self.goal is not None:
            goal_end = self.goal.outcome(out, self.core.pose)
            if goal_end is not None:
                self.goal_ends.append((now_s, goal_end))
                self.goal = None
        self.counts["/cmd_vel"] += 1
        self.counts["/reference_pose"] += 1
        self.statuses[out.status.value] = self.statuses.get(out.status.value, 0) + 1
        self.events.send(t_ns + self.lat_cmd, self._on_cmd, out.v, out.w, t_ns)
        ref = out.reference
        self.ref_t.append(now_s)
        self.ref.append((ref.x, ref.y, ref.theta))
        self.end.on_reference(now_s, (ref.x, ref.y, ref.theta))
        if out.error is not None:
            self.err_t.append(now_s)
            self.err.append(np.asarray(out.error, dtype=float))
        if out.lyapunov is not None and out.status is Status.TRACKING:
            self.lyap_t.append(now_s)
            self.lyap.append(float(out.lyapunov))

    # --- the clock -----------------------------------------------------------------------
    def run(self, max_sim_s: float) -> str:
        s = self.setup.sim
        dt_ns = round(1e9 / s.physics_rate_hz)
        js_ns = round(1e9 / s.joint_states_rate_hz)
        scan_ns = round(1e9 / s.laser.rate_hz)
        sim, events = self.sim, self.events
        self._state(0)  # agv_sim publishes its initial state at start
        next_js, next_scan = js_ns, scan_ns
        events.send(round(1e9 / self.setup.tracker.rate_hz), self._on_watchdog)
        for goal in self.setup.goals:
            events.send(round(goal.at_s * 1e9), self._on_goal, goal)
        last_goal_ns = max((round(g.at_s * 1e9) for g in self.setup.goals), default=-1)
        limit_ns = round(max_sim_s * 1e9)
        dt_s = dt_ns * 1e-9
        while True:
            t = sim.time_ns
            events.deliver_until(t)
            end = self.end
            end.on_clock(t * 1e-9)
            if end.done() and t > last_goal_ns:
                return "finished"
            if t >= limit_ns:
                return (f"timeout: the trajectory's end was not reached within {max_sim_s:.0f} s "
                        f"of sim time ({end.progress()})")
            v, w = self.gate.command(sim.time_s)
            sim.step(dt_s, v, w)
            t = sim.time_ns
            if t >= next_js:
                next_js += js_ns
                self._state(t)
            if t >= next_scan:
                next_scan += scan_ns
                self._scan_now(t)


def _timed(poses_t: list[float], poses: list[Any]) -> TimedPoses:
    return TimedPoses.from_lists(poses_t, [np.asarray(p, dtype=float) for p in poses])


def run_closed_loop(setup: StackSetup, *, max_sim_s: float | None = None) -> LoopResult:
    """Run the trajectory to its end (plus ``demo.TAIL_S``), as ``make demo`` does, and
    score it with the demo's metrics; with ``setup.goals``, to the end of the last goal's
    path. ``max_sim_s`` (default twice the trajectory's duration plus 30 s, after the last
    goal) bounds a run whose trajectory never ends (status ``timeout``)."""
    c0, w0 = time.process_time(), time.perf_counter()
    loop = _Loop(setup)
    duration = loop.core.trajectory.duration_s
    last_goal_s = max((g.at_s for g in setup.goals), default=0.0)
    status = loop.run(max_sim_s if max_sim_s is not None
                      else last_goal_s + 2.0 * duration + 30.0)
    pipe = loop.pipe
    lms, lcov = pipe.landmark_map()
    n_sigma = setup.slam.outputs.marker_n_sigma
    ellipses = np.zeros((lms.shape[0], 5))
    for i in range(lms.shape[0]):
        a, b, ang = covariance_ellipse(lcov[i], n_sigma)
        ellipses[i] = (lms[i, 0], lms[i, 1], max(2.0 * a, 1e-3), max(2.0 * b, 1e-3), ang)
    ref_path = loop.core.trajectory.sample_path(setup.tracker.path_step_m)
    et = np.asarray(loop.err_t, dtype=float)
    run = RunData(ground_truth=_timed(loop.gt_t, loop.gt), reference=_timed(loop.ref_t, loop.ref),
                  slam=_timed(loop.slam_t, loop.slam), error_t=et,
                  error=np.asarray(loop.err, dtype=float).reshape(-1, 3), landmarks=lms,
                  ellipses=ellipses, reference_path=np.asarray(ref_path, dtype=float),
                  counts=dict(loop.counts),
                  calibration=np.asarray(loop.calibration, dtype=float).reshape(-1, 7))
    g = setup.sim.true_geometry
    sensor = SensorSetup(setup.sim.true_robot.laser_mount_pose, setup.sim.laser.fov_rad,
                         (g.left_wheel_radius_scale, g.right_wheel_radius_scale,
                          g.wheel_separation_scale))
    world = setup.world
    m = compute_metrics(run, np.asarray(world.rod_positions), np.asarray(world.segments), sensor,
                        world=world)
    m["targets"] = dict(mt.TARGETS)
    m["targets_missed"] = mt.check_targets(m)
    if status != "finished":
        m["targets_missed"].append(status)
    st = np.asarray(loop.slam_t, dtype=float)
    nees = pose_nees(st, np.asarray(loop.slam, dtype=float).reshape(-1, 3),
                     np.asarray(loop.slam_cov, dtype=float).reshape(-1, 3, 3),
                     run.ground_truth.t, run.ground_truth.poses)
    m["nees"] = nees_summary(st, nees)
    m["loop"] = {"status": status, "pose_source": setup.pose_source,
                 "timing": dataclasses.asdict(setup.timing),
                 "scan_relay": dataclasses.asdict(setup.scan_relay), "seed": setup.sim.seed,
                 "tracker_statuses": dict(loop.statuses), "tail_s": TAIL_S,
                 "slam_health_changes": [list(c) for c in loop.health_changes],
                 "goal_ends": [[t, e.code.name, e.reason] for t, e in loop.goal_ends]}
    sim_s = loop.sim.time_s
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    m["sim_time_s"] = sim_s
    return LoopResult(m, run, status, np.asarray(loop.lyap_t), np.asarray(loop.lyap), st, nees,
                      cpu, wall, sim_s, dict(loop.statuses), pipe.current_map(),
                      list(loop.goal_ends))
