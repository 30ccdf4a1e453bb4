"""The tracker's state machine, independent of ROS: pure numpy, no rclpy.

Design notes: ``docs/design.md`` (agv_control/agv_control/tracker_core.py).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np
import numpy.typing as npt

from agv_control.backstepping import Gains, control_law, lyapunov, tracking_error
from agv_control.limits import (
    limit_acceleration,
    max_wheel_speed,
    saturate_wheel_speeds,
)
from agv_control.paths import TrajectoryError
from agv_control.safety import (
    ErrorAllowance,
    Fault,
    LatencyWindow,
    pose_jump,
    rate_limited,
    time_scale_for_latency,
)
from agv_control.trajectories import (
    DEFAULT_KIND,
    KINDS,
    PathTrajectory,
    ReferenceState,
    make_trajectory,
)
from agv_control.trajectories import TRAJECTORY_DEFAULTS as _TD
from agv_control.trajectories import trajectory_parameter_names as _traj_names
from agv_control.waypoints import spline_path, time_parametrize
from agv_msgs_py.config import ConfigError, param, validate_fields
from agv_msgs_py.conventions import (
    TOPIC_SLAM_ODOM,
    TOPIC_SLAM_STATUS,
    DiagnosticLevel,
    node_topic,
)
from agv_msgs_py.diagnostics import DiagnosticsConfig
from agv_msgs_py.diff_drive import peak_wheel_speed, unicycle_arc, wheel_rates_to_twist
from agv_msgs_py.robot import (
    MAX_WHEEL_ACCEL_RAD_S2,
    MAX_WHEEL_SPEED_RAD_S,
    MOTOR_TIME_CONSTANT_S,
    WHEEL_RADIUS_M,
    WHEEL_SEPARATION_M,
)
from agv_msgs_py.robot_description import RobotDescription

FloatArray = npt.NDArray[np.float64]

#: Angular acceleration the wheels allow when turning on the spot: r·φ̈_max / s = 8 rad/s².
#: The rounded rectangle's line/arc joints step ω_r; this limit spreads the step over ~40 ms.
_ANGULAR_ACCEL_DEFAULT = wheel_rates_to_twist(  # Eq. (1) on (φ̈_max, −φ̈_max)
    MAX_WHEEL_ACCEL_RAD_S2, -MAX_WHEEL_ACCEL_RAD_S2, WHEEL_RADIUS_M, 0.5 * WHEEL_SEPARATION_M)[1]


@dataclass(frozen=True)
class TrackerConfig:
    """Parameters of ``backstepping_tracker`` (tuning guidance: agv_control.backstepping)."""

    # --- I/O and timing ---
    pose_topic: str = param(node_topic(TOPIC_SLAM_ODOM), "nav_msgs/Odometry pose source "
                            "(ground_truth for a perfect-pose run; relative names are in the "
                            "node's namespace)", read_only=True)
    estimator_status_topic: str = param(node_topic(TOPIC_SLAM_STATUS),
                                        "diagnostic_msgs/DiagnosticStatus "
                                        "of the pose source: level ERROR latches a stop ('' = "
                                        "none, e.g. for /ground_truth)", read_only=True)
    rate_hz: float = param(50.0, "Watchdog rate: a command is computed on every pose, and "
                           "by a timer at this rate when none went out since its last tick "
                           "(the slowest /cmd_vel rate) [Hz]", min=1.0, max=1000.0,
                           read_only=True)
    cmd_vel_stamped: bool = param(False, "Publish geometry_msgs/TwistStamped instead of Twist",
                                  read_only=True)
    start_delay_s: float = param(0.0, "Wait after the first valid pose before the trajectory "
                                 "starts [s]", min=0.0, max=3600.0, read_only=True)
    pose_timeout_s: float = param(0.25, "Pose older than this -> zero command, trajectory time "
                                  "paused [s]", min=0.001, max=10.0)
    max_pose_covariance_trace: float = param(1.0, "Pose covariance trace (x, y, yaw: m^2 + rad^2)"
                                             " above this means lost -> zero command", min=0.0)
    # --- safety that does not trust the estimator (agv_control.safety) ---
    max_following_error_m: float = param(0.15, "Following-error limit: |(e1, e2)| above it "
                                         "(or growing by more than half of it above its lowest "
                                         "value since a (re)join) latches a stop [m] (0: off)",
                                         min=0.0, max=100.0)
    max_heading_error_rad: float = param(0.6, "Heading following-error limit on |e3| (same "
                                         "rule) [rad] (0: off)", min=0.0, max=math.pi)
    max_pose_jump_m: float = param(0.1, "A pose farther than this from the previous one moved "
                                   "along its own twist latches a stop [m] (0: off)", min=0.0)
    max_pose_jump_rad: float = param(0.2, "Same for the heading [rad] (0: off)", min=0.0,
                                     max=math.pi)
    resume_delay_s: float = param(0.5, "After a stop, the pose must be fresh, valid and "
                                  "jump-free this long, with the AGV at rest, before the "
                                  "reference is re-joined [s]", min=0.0, max=60.0)
    rest_speed_m_s: float = param(0.02, "|V| of the pose twist below which the AGV is at rest "
                                  "[m/s]", min=0.0)
    rest_angular_speed_rad_s: float = param(0.05, "|w| of the pose twist below which the AGV "
                                            "is at rest [rad/s]", min=0.0)
    max_rejoin_offset_m: float = param(0.5, "A (re)join only from within this distance of the "
                                       "trajectory (else off_path: held until it is) [m]",
                                       min=0.0)
    latency_budget_s: float = param(0.15, "Overload: when poses arrive later than this after "
                                    "their stamp, the reference speed and the k1, k3 gains are "
                                    "scaled by budget/latency [s] (0: off)", min=0.0, max=10.0)
    latency_window_s: float = param(2.0, "The latency is the largest over this window [s]",
                                    min=0.01, max=600.0)
    latency_compensation: bool = param(True, "Propagate the pose to the command time with its "
                                       "own twist (bounded by pose_timeout_s)")
    feedforward_lead_s: float = param(MOTOR_TIME_CONSTANT_S, "Extra lead of the "
                                      "(V_r, w_r) feedforward beyond half a control period: the "
                                      "drive's first-order lag [s] (0 for an ideal drive)",
                                      min=0.0, max=1.0)
    # --- gains, Eq. (6) ---
    k1: float = param(2.0, "Gain on e1 [1/s] (about 2*zeta*omega_n)", min=0.0, max=100.0)
    k2: float = param(9.0, "Gain on V_r*e2 [1/m^2] (omega_n = V_r*sqrt(k2)), > 0", min=0.0,
                      max=1000.0)
    k3: float = param(2.4, "Gain on sin(e3) [1/s] (zeta = k3/(2*V_r*sqrt(k2)))", min=0.0,
                      max=100.0)
    # --- robot and command limits ---
    robot: RobotDescription = field(default_factory=RobotDescription)
    diagnostics: DiagnosticsConfig = field(default_factory=DiagnosticsConfig)
    max_wheel_speed_rad_s: float = param(MAX_WHEEL_SPEED_RAD_S, "Wheel speed limit "
                                         "(V and w scaled together) [rad/s]", min=0.01)
    max_linear_accel_m_s2: float = param(1.0, "Command linear acceleration limit [m/s^2]",
                                         min=0.001)
    max_angular_accel_rad_s2: float = param(_ANGULAR_ACCEL_DEFAULT, "Command angular "
                                            "acceleration limit [rad/s^2]", min=0.001)
    # --- trajectory (agv_control.trajectories; defaults: TRAJECTORY_DEFAULTS) ---
    trajectory: str = param(DEFAULT_KIND, "Reference trajectory kind", choices=KINDS,
                            read_only=True)
    cruise_speed_m_s: float = param(_TD["cruise_speed_m_s"], "Cruise (max) speed of the "
                                    "trajectory [m/s]", min=0.001, max=10.0, read_only=True)
    ramp_accel_m_s2: float = param(_TD["ramp_accel_m_s2"], "Peak acceleration of the start/stop "
                                   "speed ramps [m/s^2]", min=0.001, max=10.0, read_only=True)
    laps: int = param(_TD["laps"], "Laps of a closed trajectory", min=1, max=1000,
                      read_only=True)
    clockwise: bool = param(_TD["clockwise"], "Mirror the shape (drive it clockwise)",
                            read_only=True)
    origin_x_m: float = param(_TD["origin_x_m"], "Trajectory frame x in the map [m]",
                              read_only=True)
    origin_y_m: float = param(_TD["origin_y_m"], "Trajectory frame y in the map [m]",
                              read_only=True)
    origin_yaw_rad: float = param(_TD["origin_yaw_rad"], "Trajectory frame yaw in the map [rad]",
                                  read_only=True)
    length_m: float = param(_TD["length_m"], "line length / rounded_rectangle and figure_eight "
                            "x extent [m]", min=0.01, read_only=True)
    width_m: float = param(_TD["width_m"], "rounded_rectangle and figure_eight y extent [m]",
                           min=0.01, read_only=True)
    corner_radius_m: float = param(_TD["corner_radius_m"], "rounded_rectangle corner radius [m]",
                                   min=0.01, read_only=True)
    radius_m: float = param(_TD["radius_m"], "circle radius [m]", min=0.01, read_only=True)
    waypoints: tuple[float, ...] = param(_TD["waypoints"], "waypoints as flat [x0, y0, x1, y1, "
                                         "...] [m]", read_only=True)
    waypoints_file: str = param(_TD["waypoints_file"], "CSV/YAML waypoint file (overrides "
                                "waypoints)", read_only=True)
    waypoints_closed: bool = param(_TD["waypoints_closed"], "Close the waypoint loop (periodic "
                                   "spline)", read_only=True)
    max_lateral_accel_m_s2: float = param(_TD["max_lateral_accel_m_s2"], "waypoints: lateral "
                                          "acceleration limit V^2*kappa [m/s^2]", min=0.001,
                                          read_only=True)
    path_step_m: float = param(_TD["path_step_m"], "Spacing of /reference_path poses and of the "
                               "waypoint speed grid [m]", min=0.001, max=10.0, read_only=True)

    def __post_init__(self) -> None:
        validate_fields(self)
        if not self.k2 > 0.0:
            raise ConfigError("k2", f"must be > 0 (Lyapunov function Eq. 4 divides by k2), "
                                    f"got {self.k2}")
        check_feasible(self)

    @property
    def gains(self) -> Gains:
        return Gains(self.k1, self.k2, self.k3)


def _trajectory_key(cfg: TrackerConfig) -> tuple[Any, ...]:
    """The parameters the trajectory depends on (all read-only), as a cache key."""
    return (cfg.trajectory, *(getattr(cfg, n) for n in _traj_names(cfg.trajectory)))


@functools.lru_cache(maxsize=16)
def _trajectory_for(key: tuple[Any, ...]) -> PathTrajectory:
    kind = key[0]
    return make_trajectory(kind, **dict(zip(_traj_names(kind), key[1:], strict=True)))


def build_trajectory(cfg: TrackerConfig) -> PathTrajectory:
    """The configured trajectory (raises TrajectoryError/ConfigError naming the parameter).

    Built once per set of trajectory parameters (they are read-only; a ``waypoints_file``
    is read once per process), so a run-time gain change does not rebuild it.
    """
    return _trajectory_for(_trajectory_key(cfg))


def required_wheel_speed(traj: PathTrajectory, wheel_radius_m: float, half_separation_m: float,
                         dt: float = 0.01) -> float:
    """Peak |φ̇| [rad/s] the reference feedforward (V_r, ω_r) asks of a wheel."""
    ref = traj.sample_many(np.arange(0.0, traj.duration_s + dt, dt))
    return peak_wheel_speed(ref[:, 3], ref[:, 4], wheel_radius_m, half_separation_m)


def peak_linear_acceleration(traj: PathTrajectory, dt: float = 0.01) -> float:
    """Peak |dV_r/dt| [m/s²] of the trajectory."""
    acc, _ = traj.acceleration_many(np.arange(0.0, traj.duration_s, dt))
    return float(np.max(np.abs(acc))) if acc.size else 0.0


@functools.lru_cache(maxsize=16)
def _demands(key: tuple[Any, ...], wheel_radius_m: float, half_separation_m: float
             ) -> tuple[float, float]:
    traj = _trajectory_for(key)
    return (required_wheel_speed(traj, wheel_radius_m, half_separation_m),
            peak_linear_acceleration(traj))


def check_feasible(cfg: TrackerConfig) -> None:
    """Refuse limits that contradict the trajectory (raises ConfigError naming the limit).

    What the trajectory demands is sampled once per trajectory and wheel geometry (all
    read-only), so re-validating a config after a gain or limit change costs no sampling.
    """
    need, peak_acc = _demands(_trajectory_key(cfg), cfg.robot.wheel_radius_m,
                                cfg.robot.half_separation_m)
    if need > cfg.max_wheel_speed_rad_s:
        raise ConfigError("max_wheel_speed_rad_s",
                          f"{cfg.max_wheel_speed_rad_s} rad/s is below the {need:.2f} rad/s the "
                          f"'{cfg.trajectory}' trajectory needs at cruise_speed_m_s="
                          f"{cfg.cruise_speed_m_s}")
    if peak_acc > cfg.max_linear_accel_m_s2 * (1.0 + 1e-9):
        raise ConfigError("max_linear_accel_m_s2",
                          f"{cfg.max_linear_accel_m_s2} m/s^2 is below the trajectory's "
                          f"{peak_acc:.3f} m/s^2 (ramp_accel_m_s2)")


#: A path given at run time is joined from the AGV's pose: its position, and a point this far
#: ahead along its heading (at most half way to the path's first pose), go before the path's
#: poses, so the reference starts where the AGV stands and as it faces [m] (a third of the
#: 1.0 m body).
PATH_JOIN_LEAD_M = 0.3
#: The tightest turn of a path given at run time, as a fraction of the half wheel separation
#: s: the turning centre no closer to the axle centre than half way to a wheel. Tighter, the
#: reference spins nearly in place, where Eq. 5's lateral term k2·V_r·e2 vanishes with V_r
#: (a 1 m L corner through its spline: 0.22 m; a path back on itself: 0.085 m).
PATH_MIN_RADIUS_OF_S = 0.5
#: A path's first pose this close to the AGV is its start as given [m].
PATH_JOIN_TOLERANCE_M = 0.05
#: The highest cruise speed a path goal may ask for: the ``cruise_speed_m_s`` parameter's
#: bound [m/s] (the wheel-speed check then decides what the AGV can do).
MAX_PATH_CRUISE_SPEED_M_S = 10.0


def trajectory_from_path(cfg: TrackerConfig, points_xy: npt.ArrayLike,
                         pose: npt.ArrayLike | None = None, *,
                         cruise_speed_m_s: float | None = None,
                         start_speed_m_s: float = 0.0) -> PathTrajectory:
    """A path given at run time (a nav_msgs/Path's positions, map frame) as a trajectory.

    The waypoints kind's construction: a C² spline through the points (joined from ``pose``,
    see :data:`PATH_JOIN_LEAD_M`), timed to rest with ``cruise_speed_m_s`` (the argument, else
    the parameter), ``ramp_accel_m_s2`` and ``max_lateral_accel_m_s2``, from
    ``start_speed_m_s`` (the AGV's speed when a path replaces another under way; 0: from
    rest). Consecutive repeated points are merged. Refused with :class:`TrajectoryError`
    naming the reason, never followed in part: non-finite points, fewer than two distinct
    points, a turn tighter than :data:`PATH_MIN_RADIUS_OF_S` × s (a cusp), a cruise speed
    that is not in (0, 10] m/s, or a reference whose feed-forward (V_r, ω_r) needs more than
    ``max_wheel_speed_rad_s``.
    """
    cruise = cfg.cruise_speed_m_s if cruise_speed_m_s is None else float(cruise_speed_m_s)
    if not (math.isfinite(cruise) and 0.0 < cruise <= MAX_PATH_CRUISE_SPEED_M_S):
        raise TrajectoryError("cruise_speed_m_s", f"must be in (0, {MAX_PATH_CRUISE_SPEED_M_S:g}]"
                                                  f" m/s, got {cruise}")
    pts = np.asarray(points_xy, dtype=float).reshape(-1, 2)
    if not np.all(np.isfinite(pts)):
        bad = int(np.argmax(~np.all(np.isfinite(pts), axis=1)))
        raise TrajectoryError("path", f"pose {bad} is not finite")
    def distinct(p: FloatArray) -> FloatArray:
        if len(p) < 2:
            return p
        return p[np.concatenate([[True], np.hypot(*np.diff(p, axis=0).T) > 1e-3])]

    pts = distinct(pts)
    if len(pts) < 2:  # the path as given: the join below is no path of its own
        raise TrajectoryError("path", f"needs at least 2 distinct poses, got {len(pts)}")
    if pose is not None:
        x, y, th = (float(v) for v in np.asarray(pose, dtype=float)[:3])
        if not all(math.isfinite(v) for v in (x, y, th)):
            raise TrajectoryError("path", "the AGV's pose is not finite")
        if len(pts) and math.hypot(pts[0, 0] - x, pts[0, 1] - y) > PATH_JOIN_TOLERANCE_M:
            lead = min(PATH_JOIN_LEAD_M, 0.5 * math.hypot(pts[0, 0] - x, pts[0, 1] - y))
            pts = distinct(np.vstack([[x, y], [x + lead * math.cos(th), y + lead * math.sin(th)],
                                      pts]))
    path = spline_path(pts, closed=False)
    profile = time_parametrize(path, path.length_m, cruise, cfg.ramp_accel_m_s2,
                               cfg.max_lateral_accel_m_s2, cfg.path_step_m,
                               start_speed_m_s=start_speed_m_s)
    traj = PathTrajectory("path", path, profile)
    s_grid = np.linspace(0.0, path.length_m, max(2, math.ceil(path.length_m / 0.01) + 1))
    kappa = np.abs(path.evaluate(s_grid)[3])
    i = int(np.argmax(kappa))
    s_half = cfg.robot.half_separation_m
    if kappa[i] * PATH_MIN_RADIUS_OF_S * s_half > 1.0:
        raise TrajectoryError("path", f"turns with a radius of {1.0 / kappa[i]:.3f} m at "
                                      f"{s_grid[i]:.2f} m along it, tighter than "
                                      f"{PATH_MIN_RADIUS_OF_S * s_half:g} m (a cusp)")
    need = required_wheel_speed(traj, cfg.robot.wheel_radius_m, s_half)
    if need > cfg.max_wheel_speed_rad_s:
        raise TrajectoryError("path", f"needs {need:.2f} rad/s of a wheel, above "
                                      f"max_wheel_speed_rad_s {cfg.max_wheel_speed_rad_s}")
    return traj


class Status(StrEnum):
    WAITING = "waiting"
    START_DELAY = "start_delay"
    TRACKING = "tracking"
    STALE = "stale"
    INVALID = "invalid"
    LOST = "lost"
    HOLD = "hold"  # stopped; waiting for a trustworthy pose and the AGV at rest to re-join
    FAULT = "fault"  # a latched safety stop (TrackerOutput.cause says which)
    FINISHED = "finished"
    CANCELED = "canceled"  # braked to rest on request (cancel); holds zero until a new path


@dataclass(frozen=True)
class PoseSample:
    """A pose measurement: stamp [s], (x, y, θ), 3×3 covariance, twist (V, ω).

    ``received_s``: node-clock time it arrived (None: its stamp). Staleness counts from the
    later of the two, so a pose stamped ahead of the node clock still times out.
    """

    stamp_s: float
    pose: FloatArray
    covariance: FloatArray
    v: float
    w: float
    received_s: float | None = None


@dataclass(frozen=True)
class TrackerOutput:
    """One tick: the command, why, and the diagnostics to publish."""

    v: float  # [m/s]
    w: float  # [rad/s]
    status: Status
    trajectory_time_s: float
    reference: ReferenceState
    error: FloatArray | None  # (e1, e2, e3) when tracking
    lyapunov: float | None
    saturation_scale: float
    pose_age_s: float | None
    dt_s: float = 0.0  # interval since the previous command (0 for the first) [s]
    cause: str | None = None  # the latched fault (Fault value) while one is latched
    detail: str = ""  # a human-readable reason for the cause
    time_scale: float = 1.0  # overload time scale g of the closed loop (1 = nominal)
    latency_s: float = 0.0  # the largest pose latency of the window [s]


#: Weight of the newest interval in the running-mean hold estimate.
HOLD_MEAN_WEIGHT = 0.2
#: Clock differences up to this are "the same instant" [s].
_SAME_INSTANT_S = 1e-9


#: How far ahead of the paused reference a resume looks for the AGV [s of trajectory time].
RESYNC_WINDOW_S = 10.0
#: Latched faults in a row double the resume delay, up to this factor.
MAX_RESUME_BACKOFF = 16.0
#: Tracking this long without a fault forgets the faults in a row [s].
STREAK_RESET_S = 10.0
#: How far back of the paused reference it looks (a following-error stop leaves the AGV
#: behind) [s of trajectory time].
RESYNC_BACK_S = 2.0
#: Trajectory-time resolution of that search [s].
RESYNC_STEP_S = 0.01


class TrackerCore:
    """Backstepping tracker state machine (see docs/design.md)."""

    def __init__(self, config: TrackerConfig, trajectory: PathTrajectory | None = None) -> None:
        self.config = config
        self.trajectory = trajectory if trajectory is not None else build_trajectory(config)
        self.reset()

    def reset(self) -> None:
        """Forget the pose and restart the trajectory (e.g. after the clock jumped back)."""
        cfg = self.config
        self._pose: PoseSample | None = None
        self._pose_problem: Status | None = None
        self._start_at_s: float | None = None
        self._last_step_s: float | None = None
        self._tau = 0.0
        self._cmd = (0.0, 0.0)
        self._ramp_s: float | None = None  # resume ramp duration T (None: no ramp)
        self._ramp_t = 0.0  # time into the resume ramp [s]
        self._hold_s = 1.0 / cfg.rate_hz  # expected hold of a command [s]
        self._must_rejoin = False  # stopped: re-join the reference from rest before driving
        self._fault: tuple[Fault, str] | None = None
        self._trusted_since_s: float | None = None  # pose good (fresh, no jump) since
        self._estimator_error = False
        self._estimator_message = ""
        self._pos_allowance = ErrorAllowance(cfg.max_following_error_m,
                                             0.5 * cfg.max_following_error_m)
        self._yaw_allowance = ErrorAllowance(cfg.max_heading_error_rad,
                                             0.5 * cfg.max_heading_error_rad)
        self._latency = LatencyWindow(cfg.latency_window_s)
        self._time_scale = 1.0
        self._fault_streak = 0  # latched faults since the AGV last tracked STREAK_RESET_S
        self._tracking_since_s: float | None = None
        self._canceled = False  # cancel(): braking to rest, then holding zero

    # --- inputs ---
    def follow(self, trajectory: PathTrajectory) -> None:
        """Track ``trajectory`` from its start, now: a path given at run time replaces the
        current one. The pose, the last command (the acceleration limits go on from it), the
        latency window and a latched stop are kept: a latched stop re-joins the new
        trajectory under the usual rules, and before the first pose the start checks apply
        to it."""
        self.trajectory = trajectory
        self._tau = 0.0
        self._ramp_s = None
        self._ramp_t = 0.0
        self._canceled = False
        self._pos_allowance.rejoin()
        self._yaw_allowance.rejoin()

    def cancel(self) -> None:
        """Stop following: brake to rest within the command acceleration limits and hold
        zero (status CANCELED) until :meth:`follow` or :meth:`reset`."""
        self._canceled = True

    @property
    def pose(self) -> FloatArray | None:
        """The last accepted pose (x, y, θ), None before the first."""
        return None if self._pose is None else np.asarray(self._pose.pose, dtype=float)

    def path_trajectory(self, points_xy: npt.ArrayLike,
                        cruise_speed_m_s: float = 0.0) -> PathTrajectory:
        """A path given at run time (``/goal_path``, a ``follow_path`` goal) as the trajectory
        to :meth:`follow`: :func:`trajectory_from_path` joined from the last accepted pose and
        starting at its forward speed (0 before the first pose, and when reversing);
        ``cruise_speed_m_s`` 0 means the parameter. Raises TrajectoryError naming why."""
        speed = 0.0 if self._pose is None else max(0.0, float(self._pose.v))
        return trajectory_from_path(self.config, points_xy, self.pose,
                                    cruise_speed_m_s=cruise_speed_m_s or None,
                                    start_speed_m_s=speed)

    def update_config(self, config: TrackerConfig) -> None:
        """Run-time parameter change (gains, limits, timeouts; the trajectory is read-only)."""
        self.config = config
        self._pos_allowance.limit = config.max_following_error_m
        self._pos_allowance.margin = 0.5 * config.max_following_error_m
        self._yaw_allowance.limit = config.max_heading_error_rad
        self._yaw_allowance.margin = 0.5 * config.max_heading_error_rad
        self._latency.window_s = config.latency_window_s

    def on_pose(self, sample: PoseSample) -> Status:
        """Store a pose measurement; returns TRACKING if usable, else INVALID/LOST/FAULT."""
        arrival = sample.stamp_s if sample.received_s is None else sample.received_s
        finite = (math.isfinite(sample.stamp_s) and bool(np.all(np.isfinite(sample.pose)))
                  and math.isfinite(sample.v) and math.isfinite(sample.w)
                  and math.isfinite(arrival))
        if not finite:
            self._pose_problem = Status.INVALID
            self._trusted_since_s = None
            return Status.INVALID
        self._latency.add(arrival, max(0.0, arrival - sample.stamp_s))
        cov = np.asarray(sample.covariance, dtype=float)
        trace = float(np.trace(cov)) if cov.size else 0.0
        if not math.isfinite(trace) or trace > self.config.max_pose_covariance_trace:
            self._pose_problem = Status.LOST
            self._trusted_since_s = None
            return Status.LOST
        jumped = self._check_jump(sample)
        self._pose = sample
        self._pose_problem = None
        if jumped or self._trusted_since_s is None:
            self._trusted_since_s = arrival
        return Status.FAULT if jumped else Status.TRACKING

    def on_estimator_status(self, level: int, message: str = "") -> None:
        """The pose source's own health (DiagnosticStatus level: 0 OK, 1 WARN, 2 ERROR, 3 STALE).

        ERROR latches an ``estimator_status`` stop; the AGV re-joins only after OK/WARN.
        """
        self._estimator_error = level >= DiagnosticLevel.ERROR
        self._estimator_message = message
        if self._estimator_error:
            self._latch(Fault.ESTIMATOR, f"the pose source reports an error: {message}")

    @property
    def pose_problem(self) -> Status | None:
        return self._pose_problem

    @property
    def fault(self) -> tuple[Fault, str] | None:
        """The latched fault and its reason (None when none is latched)."""
        return self._fault

    def _hold_estimate_s(self, dt: float) -> float:
        """Expected hold h of the command about to go out [s] (feedforward at t + ½h): the
        running mean of the actual intervals (weight :data:`HOLD_MEAN_WEIGHT`), each
        clipped to one watchdog period."""
        period = 1.0 / self.config.rate_hz
        if dt > 0.0:
            self._hold_s += HOLD_MEAN_WEIGHT * (min(dt, period) - self._hold_s)
        return min(self._hold_s, period)

    # --- safety ---
    def _latch(self, fault: Fault, detail: str) -> None:
        """Latch a stop (the first cause is kept until the AGV re-joins)."""
        if self._fault is None:
            self._fault_streak += 1
        if self._fault is None or self._fault[0] is Fault.OFF_PATH:
            self._fault = (fault, detail)
        self._trusted_since_s = None  # trust starts again with the next good pose
        self._stop()

    def _check_jump(self, sample: PoseSample) -> bool:
        """Latch ``pose_jump`` when ``sample`` is implausibly far from the previous pose."""
        cfg, prev = self.config, self._pose
        if prev is None or (cfg.max_pose_jump_m <= 0.0 and cfg.max_pose_jump_rad <= 0.0):
            return False
        dt = sample.stamp_s - prev.stamp_s
        if not 0.0 <= dt <= cfg.pose_timeout_s:
            return False  # out of order or after a gap: nothing to compare with
        d_pos, d_yaw = pose_jump(prev.pose, prev.v, prev.w, dt, sample.pose)
        if ((cfg.max_pose_jump_m > 0.0 and d_pos > cfg.max_pose_jump_m)
                or (cfg.max_pose_jump_rad > 0.0 and d_yaw > cfg.max_pose_jump_rad)):
            self._latch(Fault.POSE_JUMP, f"the pose jumped {d_pos:.3f} m / {d_yaw:.3f} rad "
                                         f"from where its own twist put it over {dt:.3f} s")
            return True
        return False

    def _update_time_scale(self, now_s: float, dt: float) -> float:
        """Overload time scale g (rate-limited so the reference accelerates within limits)."""
        cfg = self.config
        target = time_scale_for_latency(self._latency.maximum(now_s), cfg.latency_budget_s)
        up = cfg.ramp_accel_m_s2 / cfg.cruise_speed_m_s
        down = cfg.max_linear_accel_m_s2 / cfg.cruise_speed_m_s
        self._time_scale = rate_limited(self._time_scale, target, max(dt, 0.0), up, down)
        return self._time_scale

    def _rejoin_point(self, pose: FloatArray) -> tuple[float, float]:
        """(trajectory time, distance [m]) of the reference point a re-join would start at.

        While stopped the AGV coasted until the drive stopped it, so it stands *ahead* of
        the paused reference (or, after a following-error stop, behind it); resuming there
        would drive it backwards (e1 < 0) or make it chase the reference (e1 > 0). The
        reference resumes instead at the point nearest to the AGV within
        ``RESYNC_BACK_S`` before and ``RESYNC_WINDOW_S`` after the paused trajectory time
        (a short window, so a closed loop never jumps to another lap).
        """
        begin = max(0.0, self._tau - RESYNC_BACK_S)
        end = min(self.trajectory.duration_s, self._tau + RESYNC_WINDOW_S)
        if end <= begin:
            ref = self.trajectory.sample(self._tau)
            return self._tau, math.hypot(ref.x - pose[0], ref.y - pose[1])
        ts = np.arange(begin, end, RESYNC_STEP_S)
        xy = self.trajectory.sample_many(ts)[:, :2]
        d2 = (xy[:, 0] - pose[0]) ** 2 + (xy[:, 1] - pose[1]) ** 2
        k = int(np.argmin(d2))
        return float(ts[k]), float(math.sqrt(d2[k]))

    def _stop(self) -> None:
        """Tracking interrupted: the next drive re-joins the reference from rest."""
        self._must_rejoin = True
        self._tracking_since_s = None

    def _ramp_from_rest(self) -> None:
        """Restart the reference from rest: λ rises 0 → 1 within the trajectory's ramps."""
        v_r = self.trajectory.sample(self._tau).v
        if self._tau > 0.0 and v_r > 0.0:
            self._ramp_s = max(math.pi * v_r / (2.0 * self.config.ramp_accel_m_s2), 1e-3)
            self._ramp_t = 0.0

    def resume_delay_s(self) -> float:
        """``resume_delay_s``, doubled for each latched fault in a row (at most
        ``MAX_RESUME_BACKOFF`` ×): a blocked AGV does not bump on and on."""
        n = max(0, self._fault_streak - 1)
        return self.config.resume_delay_s * min(2.0 ** n, MAX_RESUME_BACKOFF)

    def _may_rejoin(self, now_s: float) -> bool:
        """Re-join now? (pose trustworthy for ``resume_delay_s``, AGV at rest, near the path,
        estimator not in error); on success the reference restarts from rest at the
        re-join point."""
        cfg = self.config
        pose = self._pose
        if self._estimator_error or pose is None or self._trusted_since_s is None:
            return False
        if now_s - self._trusted_since_s < self.resume_delay_s():
            return False
        if abs(pose.v) > cfg.rest_speed_m_s or abs(pose.w) > cfg.rest_angular_speed_rad_s:
            return False
        tau, offset = self._rejoin_point(pose.pose)
        if offset > cfg.max_rejoin_offset_m:
            self._fault = (Fault.OFF_PATH, f"the AGV stands {offset:.2f} m from the trajectory "
                                           f"(max_rejoin_offset_m {cfg.max_rejoin_offset_m} m):"
                                           " held until it is brought back")
            return False
        self._tau = tau
        self._ramp_from_rest()
        self._fault = None
        self._must_rejoin = False
        self._pos_allowance.rejoin()
        self._yaw_allowance.rejoin()
        return True

    # --- tick ---
    def _time_rate(self, t: float) -> float:
        """λ at time ``t`` into the resume ramp (1 without a ramp)."""
        if self._ramp_s is None or t >= self._ramp_s:
            return 1.0
        return 0.5 * (1.0 - math.cos(math.pi * max(t, 0.0) / self._ramp_s))

    def _pose_status(self, now_s: float) -> tuple[Status, float | None]:
        if self._pose_problem is not None:
            return self._pose_problem, None
        if self._pose is None:
            return Status.WAITING, None
        age = now_s - self._pose.stamp_s
        received = self._pose.received_s
        since = age if received is None else max(age, now_s - received)
        if since > self.config.pose_timeout_s:
            return Status.STALE, age
        return Status.TRACKING, age

    def step(self, now_s: float) -> TrackerOutput | None:
        """Compute the command for time ``now_s`` [s] (any interval since the last one);
        None when the clock did not advance (dt ≤ 1 ns)."""
        if self._last_step_s is not None and now_s - self._last_step_s <= _SAME_INSTANT_S:
            return None
        cfg = self.config
        dt = 0.0 if self._last_step_s is None else now_s - self._last_step_s
        self._last_step_s = now_s
        dt_lim = min(dt, 2.0 / cfg.rate_hz)  # accel limiter: ignore clock jumps
        hold = self._hold_estimate_s(dt)
        pose_status, age = self._pose_status(now_s)
        g = self._update_time_scale(now_s, dt_lim)
        if pose_status is Status.TRACKING and self._start_at_s is None:
            self._start_at_s = now_s + cfg.start_delay_s
            assert self._pose is not None
            start = self.trajectory.sample(0.0)
            offset = math.hypot(start.x - self._pose.pose[0], start.y - self._pose.pose[1])
            if offset > cfg.max_rejoin_offset_m:
                self._latch(Fault.OFF_PATH, f"the AGV starts {offset:.2f} m from the trajectory"
                                            f" (max_rejoin_offset_m {cfg.max_rejoin_offset_m} m)")
        duration = self.trajectory.duration_s

        if self._canceled:
            return self._brake(Status.CANCELED, dt_lim, age, dt)
        if self._tau >= duration and self._start_at_s is not None:
            return self._brake(Status.FINISHED, dt_lim, age, dt)
        if pose_status is not Status.TRACKING:
            self._trusted_since_s = None
            status = Status.WAITING if self._start_at_s is None else pose_status
            if self._start_at_s is not None:
                self._stop()
            self._cmd = (0.0, 0.0)
            return self._output(0.0, 0.0, status, None, 1.0, age, dt)
        assert self._start_at_s is not None and self._pose is not None and age is not None
        if self._estimator_error and self._fault is None:
            self._latch(Fault.ESTIMATOR, f"the pose source reports an error: "
                                         f"{self._estimator_message}")
        if self._must_rejoin and not self._may_rejoin(now_s):
            self._cmd = (0.0, 0.0)
            status = Status.HOLD if self._fault is None else Status.FAULT
            return self._output(0.0, 0.0, status, None, 1.0, age, dt)
        if now_s < self._start_at_s:
            self._cmd = (0.0, 0.0)
            return self._output(0.0, 0.0, Status.START_DELAY, None, 1.0, age, dt)
        step = min(dt, now_s - self._start_at_s)
        lam_mid = self._time_rate(self._ramp_t + 0.5 * step)  # λ over the past interval
        self._ramp_t += step
        self._tau = min(duration, self._tau + lam_mid * g * step)
        if self._ramp_s is not None and self._ramp_t >= self._ramp_s:
            self._ramp_s = None
        if self._tau >= duration:
            return self._brake(Status.FINISHED, dt_lim, age, dt)

        pose = self._pose.pose
        if cfg.latency_compensation and age != 0.0:  # to the command time (age < 0: back)
            pose = unicycle_arc(pose, self._pose.v, self._pose.w,
                                max(-cfg.pose_timeout_s, min(age, cfg.pose_timeout_s)))
        ref = self.trajectory.sample(self._tau)
        e = tracking_error(pose, ref)
        if (self._pos_allowance.exceeded(math.hypot(e[0], e[1]))
                or self._yaw_allowance.exceeded(e[2])):
            self._latch(Fault.FOLLOWING_ERROR,
                        f"following error |e| = {math.hypot(e[0], e[1]):.3f} m, |e3| = "
                        f"{abs(e[2]):.3f} rad above the allowed {self._pos_allowance.bound:.3f}"
                        f" m / {self._yaw_allowance.bound:.3f} rad")
            self._cmd = (0.0, 0.0)
            return self._output(0.0, 0.0, Status.FAULT, e, 1.0, age, dt)
        # The command is held until the next one (h): feed forward (V_r, w_r) of the middle
        # of the hold interval (removes the half-hold lag of the zero-order hold), plus a
        # lead; scaled by the time rate λ while a resume ramp runs and by the overload time
        # scale g (which scales k1 and k3 too: the loop runs in time g·t).
        lead = 0.5 * hold + cfg.feedforward_lead_s
        lam = self._time_rate(self._ramp_t + lead)
        ff = self.trajectory.sample(min(duration, self._tau + lam * g * lead))
        gains = cfg.gains if g == 1.0 else Gains(g * cfg.k1, cfg.k2, g * cfg.k3)
        v, w = control_law(e, lam * g * ff.v, lam * g * ff.w, gains)
        lam_now = self._time_rate(self._ramp_t) * g
        ref = ReferenceState(ref.x, ref.y, ref.theta, lam_now * ref.v, lam_now * ref.w, ref.t)
        v, w, scale = saturate_wheel_speeds(v, w, cfg.max_wheel_speed_rad_s,
                                            cfg.robot.wheel_radius_m, cfg.robot.half_separation_m)
        v, w = limit_acceleration(v, w, self._cmd[0], self._cmd[1], dt_lim,
                                  cfg.max_linear_accel_m_s2, cfg.max_angular_accel_rad_s2)
        self._cmd = (v, w)
        if self._tracking_since_s is None:
            self._tracking_since_s = now_s
        elif now_s - self._tracking_since_s >= STREAK_RESET_S:
            self._fault_streak = 0
        return TrackerOutput(v, w, Status.TRACKING, self._tau, ref, e, lyapunov(e, cfg.k2),
                             scale, age, dt, time_scale=g,
                             latency_s=self._latency.maximum(now_s))

    def _brake(self, status: Status, dt_lim: float, age: float | None,
               dt: float) -> TrackerOutput:
        cfg = self.config
        v, w = limit_acceleration(0.0, 0.0, self._cmd[0], self._cmd[1], dt_lim,
                                  cfg.max_linear_accel_m_s2, cfg.max_angular_accel_rad_s2)
        if abs(v) < 1e-9 and abs(w) < 1e-9:
            v = w = 0.0
        self._cmd = (v, w)
        return self._output(v, w, status, None, 1.0, age, dt)

    def _output(self, v: float, w: float, status: Status, e: FloatArray | None, scale: float,
                age: float | None, dt: float) -> TrackerOutput:
        cause, detail = self._fault if self._fault is not None else (None, "")
        return TrackerOutput(v, w, status, self._tau, self.trajectory.sample(self._tau), e,
                             None, scale, age, dt, cause=cause, detail=detail,
                             time_scale=self._time_scale,
                             latency_s=self._latency.maximum(self._last_step_s or 0.0))

    @property
    def command(self) -> tuple[float, float]:
        """Last command (V, ω)."""
        return self._cmd

    def wheel_speed_peak(self) -> float:
        """max |φ̇| [rad/s] of the last command."""
        return max_wheel_speed(self._cmd[0], self._cmd[1], self.config.robot.wheel_radius_m,
                               self.config.robot.half_separation_m)


def config_summary(cfg: TrackerConfig, traj: PathTrajectory) -> dict[str, Any]:
    """Numbers worth a log line at start-up."""
    from agv_control.backstepping import damping_ratio, natural_frequency

    return {
        "trajectory": cfg.trajectory,
        "duration_s": round(traj.duration_s, 3),
        "length_m": round(traj.length_m, 3),
        "omega_n_rad_s": round(natural_frequency(cfg.cruise_speed_m_s, cfg.k2), 3),
        "zeta": round(damping_ratio(cfg.cruise_speed_m_s, cfg.k2, cfg.k3), 3),
        "peak_wheel_speed_rad_s": round(required_wheel_speed(traj, cfg.robot.wheel_radius_m,
                                                             cfg.robot.half_separation_m), 3),
    }
