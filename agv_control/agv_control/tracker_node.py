"""``backstepping_tracker``: the paper's backstepping tracker (Sec. 2.2) as a ROS 2 node.

Design notes: ``docs/design.md`` (agv_control/agv_control/tracker_node.py).
"""

from __future__ import annotations

import math

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry, Path
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.node import Node
from rclpy.task import Future
from std_srvs.srv import Trigger

from agv_control.errors import AgvControlError
from agv_control.follow_path import GoalCode, GoalEnd, PathGoal
from agv_control.paths import TrajectoryError
from agv_control.tracker_core import (
    PoseSample,
    Status,
    TrackerConfig,
    TrackerCore,
    TrackerOutput,
    config_summary,
)
from agv_control.trajectories import PathTrajectory
from agv_interfaces.action import FollowPath
from agv_msgs_py.cdr import (
    CdrPlanarOdometry,
    decode_planar_odometry,
    encode_pose_stamped,
    encode_twist,
    encode_twist_stamped,
    encode_vector3_stamped,
)
from agv_msgs_py.conventions import (
    ACTION_FOLLOW_PATH,
    SERVICE_RESET,
    TOPIC_CMD_VEL,
    TOPIC_GOAL_PATH,
    TOPIC_REFERENCE_PATH,
    TOPIC_REFERENCE_POSE,
    TOPIC_TRACKER_STATUS,
    TOPIC_TRACKING_ERROR,
    DiagnosticLevel,
    node_topic,
)
from agv_msgs_py.conversions import (
    cdr_planar_odometry,
    diagnostic_level,
    make_diagnostic_status,
    make_follow_path_feedback,
    make_follow_path_result,
    make_path,
    path_to_array,
)
from agv_msgs_py.diagnostics import TaskStatus, status_name, summary_status
from agv_msgs_py.node_diagnostics import NodeDiagnostics
from agv_msgs_py.node_runtime import ThrottledWarner, run_node
from agv_msgs_py.parameters import ConfigBinding
from agv_msgs_py.qos import LATCHED_QOS, RELIABLE_QOS, SENSOR_QOS, qos_for_topic
from agv_msgs_py.raw_topics import RawReader

NODE_NAME = "backstepping_tracker"
_OK, _WARN, _ERROR = DiagnosticLevel.OK, DiagnosticLevel.WARN, DiagnosticLevel.ERROR
#: DiagnosticStatus level of each tracker status.
STATUS_LEVEL = {Status.WAITING: _OK, Status.START_DELAY: _OK, Status.TRACKING: _OK,
                Status.FINISHED: _OK, Status.CANCELED: _OK, Status.STALE: _WARN, Status.HOLD: _WARN,
                Status.INVALID: _ERROR, Status.LOST: _ERROR, Status.FAULT: _ERROR}
#: Period of the /tracker/status heartbeat [s] (it is also sent on every change).
STATUS_PERIOD_S = 1.0
#: Period of the follow_path feedback while a goal runs [s] (10 Hz, Nav2's controller rate
#: order; the command itself goes out on every pose).
FEEDBACK_PERIOD_S = 0.1


class _ActiveGoal:
    """The running follow_path goal: its handle, its bookkeeping, the future its execute
    callback awaits (resolved with the result when the goal ends)."""

    def __init__(self, handle: ServerGoalHandle, goal: PathGoal) -> None:
        self.handle = handle
        self.goal = goal
        self.done: Future = Future()
        self.last_feedback_ns: int | None = None


class BacksteppingTrackerNode(Node):
    """Thin ROS wrapper around :class:`agv_control.tracker_core.TrackerCore`."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        self._binding = ConfigBinding(self, TrackerConfig, on_change=self._on_config)
        cfg = self._binding.config
        self._core = TrackerCore(cfg)
        self._warn = ThrottledWarner(self)
        self._last_status: Status | None = None
        self._last_now_ns: int | None = None
        twist_type = TwistStamped if cfg.cmd_vel_stamped else Twist
        self._cmd_pub = self.create_publisher(twist_type, node_topic(TOPIC_CMD_VEL), RELIABLE_QOS)
        self._ref_pub = self.create_publisher(PoseStamped, node_topic(TOPIC_REFERENCE_POSE), RELIABLE_QOS)
        self._err_pub = self.create_publisher(Vector3Stamped, node_topic(TOPIC_TRACKING_ERROR), RELIABLE_QOS)
        self._path_pub = self.create_publisher(Path, node_topic(TOPIC_REFERENCE_PATH), LATCHED_QOS)
        # the pose raw, read by agv_msgs_py.cdr (rclpy for bytes it does not handle); the
        # per-pose outputs are published as their CDR bytes (docs/design.md, tracker_node.py)
        pose_sub = self.create_subscription(Odometry, cfg.pose_topic, self._on_pose, SENSOR_QOS,
                                            raw=True)
        self._read_pose = RawReader[CdrPlanarOdometry](self._warn, pose_sub.topic_name, Odometry,
                                                       decode_planar_odometry,
                                                       cdr_planar_odometry)
        self._diag = NodeDiagnostics(self, cfg.diagnostics, self._tracking_diagnostics)
        self._diag_pose = self._diag.monitor(pose_sub.topic_name)
        self._diag_est = None
        if cfg.estimator_status_topic:
            est_sub = self.create_subscription(DiagnosticStatus, cfg.estimator_status_topic,
                                               self._on_estimator_status,
                                               qos_for_topic(cfg.estimator_status_topic))
            # /slam/status comes on a change and per map timer: optional (WARN when stale)
            self._diag_est = self._diag.monitor(est_sub.topic_name, required=False)
        self._status_pub = self.create_publisher(DiagnosticStatus, node_topic(TOPIC_TRACKER_STATUS),
                                                 qos_for_topic(TOPIC_TRACKER_STATUS))
        self._status_key: tuple[object, ...] | None = None
        self._last_out: TrackerOutput | None = None
        self.create_timer(STATUS_PERIOD_S, self._publish_status)
        self._publish_path()
        self._pose_since_tick = False  # a pose arrived since the watchdog's last tick
        self.create_timer(1.0 / cfg.rate_hz, self._on_watchdog)
        self.create_service(Trigger, SERVICE_RESET, self._on_reset)
        self.create_subscription(Path, node_topic(TOPIC_GOAL_PATH), self._on_goal_path,
                                 qos_for_topic(TOPIC_GOAL_PATH))
        self._active: _ActiveGoal | None = None
        self._action = ActionServer(self, FollowPath, ACTION_FOLLOW_PATH,
                                    execute_callback=self._execute_goal,
                                    goal_callback=lambda _goal: GoalResponse.ACCEPT,
                                    cancel_callback=self._on_cancel)
        summary = ", ".join(f"{k}={v}" for k, v in config_summary(cfg, self._core.trajectory).items())
        self.get_logger().info(f"tracking '{cfg.pose_topic}', commands on every pose, watchdog "
                               f"{cfg.rate_hz:g} Hz: {summary}")

    def _on_config(self, cfg: TrackerConfig) -> None:
        self._core.update_config(cfg)
        self.get_logger().info(f"parameters updated: k1={cfg.k1} k2={cfg.k2} k3={cfg.k3}")

    def _publish_path(self) -> None:
        poses = self._core.trajectory.sample_path(self._binding.config.path_step_m)
        self._path_pub.publish(make_path(self.get_clock().now().nanoseconds,
                                         self._binding.config.robot.map_frame, poses))

    def _on_reset(self, _request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        """~/reset: restart the trajectory from its start (the start checks apply again)."""
        tau = self._last_out.trajectory_time_s if self._last_out is not None else 0.0
        self._core.reset()
        self._last_status = None
        self._publish_path()
        self.get_logger().info(f"[reset] trajectory restarted (was at {tau:.2f} s)")
        response.success = True
        response.message = f"trajectory restarted (was at {tau:.2f} s)"
        return response

    def _path_trajectory(self, msg: Path, cruise_speed_m_s: float = 0.0) -> PathTrajectory:
        """The trajectory of a path given at run time (raises TrajectoryError naming why)."""
        map_frame = self._binding.config.robot.map_frame
        frame = msg.header.frame_id
        if frame not in ("", map_frame):
            raise TrajectoryError("path", f"its frame is '{frame}', not '{map_frame}'")
        return self._core.path_trajectory(path_to_array(msg)[:, :2], cruise_speed_m_s)

    def _follow(self, traj: PathTrajectory, what: str, preempted_by: str) -> None:
        """Follow ``traj`` now; a running follow_path goal ends PREEMPTED by ``preempted_by``."""
        if self._active is not None:
            self._end_goal(self._active.goal.preempted(preempted_by, self._core.pose))
        self._core.follow(traj)
        self._last_status = None
        self._publish_path()
        self.get_logger().info(f"[path] following {what}: {traj.length_m:.2f} m in "
                               f"{traj.duration_s:.1f} s")

    def _on_goal_path(self, msg: Path) -> None:
        """/goal_path: follow this path from the AGV's pose, now (a running follow_path goal
        is preempted); a malformed or infeasible one is refused with its reason and the
        current trajectory goes on."""
        try:
            traj = self._path_trajectory(msg)
        except TrajectoryError as exc:
            # every refusal logged: a path is one operator action, not a stream
            self.get_logger().warning(f"[path_rejected] a path of {len(msg.poses)} poses "
                                      f"refused: {exc}")
            return
        self._follow(traj, f"a path of {len(msg.poses)} poses",
                     "preempted by a path on /goal_path")

    # --- follow_path action ---
    async def _execute_goal(self, handle: ServerGoalHandle) -> FollowPath.Result:
        """A follow_path goal: refused at once with its reason if the path is malformed or
        infeasible; else it preempts the running goal and is tracked until it ends (see
        agv_control.follow_path.PathGoal.outcome)."""
        goal: FollowPath.Goal = handle.request
        try:
            traj = self._path_trajectory(goal.path, goal.cruise_speed_m_s)
        except TrajectoryError as exc:
            self.get_logger().warning(f"[path_rejected] a follow_path goal of "
                                      f"{len(goal.path.poses)} poses refused: {exc}")
            handle.abort()
            return make_follow_path_result(GoalCode.INVALID_PATH, str(exc), math.nan)
        self._follow(traj, f"a follow_path goal of {len(goal.path.poses)} poses",
                     "preempted by a newer goal")
        active = _ActiveGoal(handle, PathGoal(traj))
        self._active = active
        result: FollowPath.Result = await active.done
        return result

    def _on_cancel(self, handle: ServerGoalHandle) -> CancelResponse:
        """A cancel of the running goal is accepted: the core brakes within the acceleration
        limits and the goal ends CANCELED at rest (in _update_goal)."""
        active = self._active
        if active is None or bytes(active.handle.goal_id.uuid) != bytes(handle.goal_id.uuid):
            return CancelResponse.REJECT
        return CancelResponse.ACCEPT

    def _end_goal(self, end: GoalEnd) -> None:
        """End the running goal with ``end``: its state, its result, its log line."""
        active, self._active = self._active, None
        assert active is not None
        if active.handle.is_active:
            if end.code is GoalCode.REACHED:
                active.handle.succeed()
            elif end.code is GoalCode.CANCELED and active.handle.is_cancel_requested:
                active.handle.canceled()
            else:
                active.handle.abort()
        self.get_logger().info(f"[goal] ended {end.code.name}: {end.reason}")
        active.done.set_result(make_follow_path_result(end.code, end.reason,
                                                       end.distance_to_goal_m))

    def _update_goal(self, now_ns: int, out: TrackerOutput) -> None:
        """After each command: start a requested cancel's brake, send feedback (throttled),
        end the goal when it ended."""
        active = self._active
        if active is None:
            return
        if active.handle.is_cancel_requested and not active.goal.canceling:
            active.goal.canceling = True
            self._core.cancel()
            self.get_logger().info("[goal] cancel requested: braking to rest")
        pose = self._core.pose
        end = active.goal.outcome(out, pose)
        if end is not None:
            self._end_goal(end)
            return
        if (active.last_feedback_ns is None
                or now_ns - active.last_feedback_ns >= FEEDBACK_PERIOD_S * 1e9):
            active.last_feedback_ns = now_ns
            p = active.goal.progress(out, pose)
            active.handle.publish_feedback(make_follow_path_feedback(
                p.distance_remaining_m, p.distance_to_goal_m, p.tracking_error, p.state,
                p.cause))

    def _on_pose(self, data: bytes) -> None:
        odom = self._read_pose(data)
        if odom is None:  # neither decoder could read it (warned)
            self._diag.unreadable(self._diag_pose)
            return
        if self._diag.received(self._diag_pose, odom.header) > \
                self._binding.config.latency_budget_s:
            self._diag_pose.late += 1  # later than the budget: the loop is slowed
        now_ns = self._now_ns()  # first: a clock jump resets the core, not this pose
        self._pose_since_tick = True
        self._core.on_pose(PoseSample(odom.stamp_ns * 1e-9, odom.pose, odom.covariance,
                                      odom.linear_velocity, odom.angular_velocity,
                                      received_s=now_ns * 1e-9 if now_ns else None))
        self._control(now_ns)  # its status is warned about with the command (_report)

    def _on_estimator_status(self, msg: DiagnosticStatus) -> None:
        if self._diag_est is not None:
            self._diag.received(self._diag_est)
        self._core.on_estimator_status(diagnostic_level(msg), msg.message)

    def _on_watchdog(self) -> None:
        """No pose since the last tick: compute a command now (zero once it is stale).

        Poses, not commands, decide: on sim time the tick and the next pose often share a
        clock value, and a tick that commanded first would leave that pose no new instant.
        """
        if not self._pose_since_tick:
            self._control(self._now_ns())
        self._pose_since_tick = False

    def _now_ns(self) -> int:
        """Node-clock time [ns]; a clock that went back restarts the trajectory."""
        now_ns = self.get_clock().now().nanoseconds
        if now_ns == 0:
            return 0  # use_sim_time and no /clock yet
        if self._last_now_ns is not None and now_ns < self._last_now_ns:
            self._warn.warn("clock_jump", "clock jumped back: restarting the trajectory")
            self._core.reset()
        self._last_now_ns = now_ns
        return now_ns

    def _control(self, now_ns: int) -> None:
        """Compute the command for ``now_ns`` and publish it (and the diagnostics)."""
        if now_ns == 0:
            return  # use_sim_time and no /clock yet
        try:
            out = self._core.step(now_ns * 1e-9)
        except AgvControlError as exc:  # ControlError and friends: never drive blind
            self._warn.warn("control_error", f"{exc}: commanding zero")
            self._publish_cmd(now_ns, 0.0, 0.0)
            return
        if out is None:
            return  # the clock did not advance since the last command
        self._publish(now_ns, out)
        self._update_goal(now_ns, out)

    def _publish_cmd(self, now_ns: int, v: float, w: float) -> None:
        if self._binding.config.cmd_vel_stamped:
            self._cmd_pub.publish(encode_twist_stamped(
                now_ns, self._binding.config.robot.base_frame, v, w))
        else:
            self._cmd_pub.publish(encode_twist(v, w))

    def _publish(self, now_ns: int, out: TrackerOutput) -> None:
        self._publish_cmd(now_ns, out.v, out.w)
        ref = out.reference
        robot = self._binding.config.robot
        self._ref_pub.publish(encode_pose_stamped(now_ns, robot.map_frame,
                                                  (ref.x, ref.y, ref.theta)))
        if out.error is not None:
            self._err_pub.publish(encode_vector3_stamped(now_ns, robot.base_frame, out.error))
        self._report(out)

    def _tracking_diagnostics(self, now_s: float) -> list[TaskStatus]:
        """The ``backstepping_tracker: tracking`` status (the /tracker/status verdict)."""
        out = self._last_out
        name = status_name(self.get_name(), "tracking")
        if out is None:
            return [summary_status(name, _OK, "waiting for the first pose", {"status": "waiting"})]
        level = STATUS_LEVEL[out.status]
        if out.status is Status.TRACKING and out.time_scale < 1.0:
            level = _WARN
        text = out.status.value if out.cause is None else f"{out.status.value}: {out.cause}"
        return [summary_status(name, level, text, {
            "status": out.status.value, "lost": out.status is Status.LOST,
            "cause": out.cause or "", "time_scale": out.time_scale, "latency_s": out.latency_s,
            "trajectory_time_s": out.trajectory_time_s})]

    def _report(self, out: TrackerOutput) -> None:
        status = out.status
        self._last_out = out

        if status is Status.STALE:
            age = out.pose_age_s if out.pose_age_s is not None else math.nan
            self._warn.warn("stale_pose", f"pose is {age:.3f} s old (> pose_timeout_s): "
                                          f"commanding zero, trajectory time paused at "
                                          f"{out.trajectory_time_s:.2f} s")
        elif status is Status.INVALID:
            self._warn.warn("invalid_pose", "non-finite pose: commanding zero")
        elif status is Status.LOST:
            self._warn.warn("lost_pose", "pose covariance trace above max_pose_covariance_trace:"
                                         " commanding zero")
        elif status is Status.FAULT and out.cause is not None:
            self._warn.warn(out.cause, f"{out.detail}: commanding zero until the pose is "
                                       "trustworthy, the AGV at rest and near the trajectory")
        if out.time_scale < 1.0 and status is Status.TRACKING:
            self._warn.warn("overload", f"poses arrive up to {out.latency_s:.3f} s after their "
                                        f"stamp (latency_budget_s "
                                        f"{self._binding.config.latency_budget_s} s): cannot keep"
                                        f" up, closed loop slowed to {out.time_scale:.2f}x")
        if out.saturation_scale < 1.0:
            self._warn.warn("saturation", f"wheel speed limit: command scaled by "
                                          f"{out.saturation_scale:.3f}")
        if status is not self._last_status:
            if status is Status.FINISHED:
                self.get_logger().info(f"trajectory finished after {out.trajectory_time_s:.2f} s:"
                                       " braking, holding zero")
            elif status is Status.TRACKING and self._last_status is not None:
                self.get_logger().info(f"tracking from trajectory time "
                                       f"{out.trajectory_time_s:.2f} s")
            self._last_status = status
        key = (status, out.cause, out.time_scale < 1.0)
        if key != self._status_key:
            self._publish_status()

    def _publish_status(self) -> None:
        """/tracker/status: on every change of status, cause or overload, and at 1 Hz."""
        out = self._last_out
        if out is None:
            return
        self._status_key = (out.status, out.cause, out.time_scale < 1.0)
        level = STATUS_LEVEL[out.status]
        if out.status is Status.TRACKING and out.time_scale < 1.0:
            level = 1
        text = out.status.value if out.cause is None else f"{out.status.value}: {out.cause}"
        if out.status is Status.TRACKING and out.time_scale < 1.0:
            text = f"overload: slowed to {out.time_scale:.2f}x"
        self._status_pub.publish(make_diagnostic_status(
            level, NODE_NAME, text, values={
                "status": out.status.value, "cause": out.cause or "", "detail": out.detail,
                "time_scale": f"{out.time_scale:.3f}", "latency_s": f"{out.latency_s:.3f}",
                "trajectory_time_s": f"{out.trajectory_time_s:.3f}"}))


def main() -> int:
    return run_node(BacksteppingTrackerNode, executable=NODE_NAME, description=__doc__ or "",
                    configs=[TrackerConfig])


if __name__ == "__main__":
    raise SystemExit(main())
