"""``agv_sim``: the simulated AGV hardware on ROS 2 topics.

Design notes: ``docs/design.md`` (sim_node.py).
"""

from __future__ import annotations

import time
from typing import Any

from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock as RosClock
from rclpy.clock import ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, LaserScan
from visualization_msgs.msg import MarkerArray

from agv_hw_sim.sim_core import AgvSimulator, CommandGate, SimConfig
from agv_hw_sim.world import World, WorldError, default_world, load_world
from agv_msgs_py import conventions as cv
from agv_msgs_py import qos
from agv_msgs_py.config import ConfigError
from agv_msgs_py.conventions import DiagnosticLevel
from agv_msgs_py.conversions import (
    make_joint_state,
    make_landmark_markers,
    make_odometry,
    make_scan,
    make_segment_marker,
    ns_to_stamp,
    stamp_to_ns,
    twist_to_unicycle,
)
from agv_msgs_py.diagnostics import TaskStatus, status_name, summary_status
from agv_msgs_py.diff_drive import twist_to_wheel_rates
from agv_msgs_py.node_diagnostics import NodeDiagnostics
from agv_msgs_py.node_runtime import ThrottledWarner, run_node
from agv_msgs_py.parameters import ConfigBinding

NODE_NAME = "agv_sim"
#: Shortest wall period of the stepping timer [s] (also the /clock period); faster
#: physics steps are batched per tick. Each rclpy wake-up costs ~1 ms of CPU here.
MIN_TICK_S = 0.01
#: Most wall time one tick may catch up [s] on the system clock; beyond it the node drops
#: time and warns.
MAX_CATCH_UP_WALL_S = 0.25
#: The same when the node publishes /clock [s]: two ticks. A process that was starved of CPU
#: for longer lets sim time fall behind (the achieved real-time factor drops, as in Gazebo)
#: instead of stepping the world by up to a quarter second of wall time in one burst while
#: the other nodes still act on data that old (a burst also overruns the depth-10 queues of
#: every /joint_states and /ground_truth reader).
MAX_CATCH_UP_CLOCK_WALL_S = 2 * MIN_TICK_S
#: Most sim time a clock follower may lag the received /clock before it skips ahead [s]:
#: its stamps are compared with the other robots' clock, so it stays closer than that.
MAX_FOLLOW_LAG_S = 0.1


def load_world_for(config: SimConfig) -> World:
    """The world named by ``world_file`` ('' = built-in); ConfigError naming it otherwise."""
    try:
        return load_world(config.world_file) if config.world_file else default_world()
    except WorldError as exc:
        raise ConfigError("world_file", str(exc)) from exc


class AgvSimNode(Node):
    """Thin ROS wrapper around :class:`agv_hw_sim.sim_core.AgvSimulator`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._warner = ThrottledWarner(self)
        self._binding = ConfigBinding(self, SimConfig, on_change=self._reconfigure)
        cfg = self._binding.config
        #: Following another simulator's /clock (a second robot in one graph): the pace and
        #: the stamps come from the received clock, this node publishes none.
        self._follower = bool(self.get_parameter("use_sim_time").value)
        if self._follower and cfg.publish_clock:
            raise ConfigError("use_sim_time", "agv_sim publishing /clock is the time source; "
                              "on sim time it follows another's clock: set publish_clock false")
        self.sim = AgvSimulator(cfg, load_world_for(cfg))
        self._gate = CommandGate(cfg.cmd_timeout_s)
        self._dt_ns = int(round(1e9 / cfg.physics_rate_hz))
        self._js_period_ns = int(round(1e9 / cfg.joint_states_rate_hz))
        self._scan_period_ns = int(round(1e9 / cfg.laser.rate_hz))
        self._next_js_ns = 0
        self._next_scan_ns = self._scan_period_ns
        # Stamps: sim time from 0 when this node publishes /clock, else the system clock, or
        # (follower) the received clock from the first tick that has one.
        self._epoch_ns: int = 0 if cfg.publish_clock else self.get_clock().now().nanoseconds
        self._started = not self._follower

        self._pub_scan = self.create_publisher(LaserScan, cv.node_topic(cv.TOPIC_SCAN), qos.SENSOR_QOS)
        self._pub_js = self.create_publisher(JointState, cv.node_topic(cv.TOPIC_JOINT_STATES), qos.RELIABLE_QOS)
        self._pub_gt = self.create_publisher(Odometry, cv.node_topic(cv.TOPIC_GROUND_TRUTH), qos.RELIABLE_QOS)
        self._pub_clock = (self.create_publisher(Clock, cv.node_topic(cv.TOPIC_CLOCK), qos.CLOCK_QOS)
                           if cfg.publish_clock else None)
        self._pub_world = self.create_publisher(MarkerArray, cv.node_topic(cv.TOPIC_WORLD_MARKERS),
                                                qos.LATCHED_QOS)
        cmd_type = TwistStamped if cfg.use_twist_stamped else Twist
        cmd_sub = self.create_subscription(cmd_type, cv.node_topic(cv.TOPIC_CMD_VEL), self._on_cmd,
                                           qos.qos_for_topic(cv.TOPIC_CMD_VEL))
        self._dropped_steps = 0
        self._last_drop_wall_s: float | None = None
        self._wall_start = time.monotonic()
        self._diag = NodeDiagnostics(self, cfg.diagnostics, self._sim_diagnostics)
        # No command is a normal state (the AGV brakes and stands): optional, WARN when stale.
        self._diag_cmd = self._diag.monitor(cmd_sub.topic_name, required=False)

        self._pub_world.publish(self._world_markers())
        self._wall_anchor: float | None = None  # set on the first tick
        self._steps_since_anchor = 0
        tick_s = max(cfg.physics_dt_s / cfg.real_time_factor, MIN_TICK_S)
        if self._started:
            self._publish_clock()
            self._publish_state(self._stamp_ns())
            self._next_js_ns += self._js_period_ns
        if self._follower:
            self.create_timer(MIN_TICK_S, self._on_tick_following,
                              clock=RosClock(clock_type=ClockType.STEADY_TIME))
        else:
            self.create_timer(tick_s, self._on_tick)
        if not cfg.publish_clock and not self._follower and cfg.real_time_factor != 1.0:
            self.get_logger().warning("publish_clock is false: stamps follow the system clock, "
                                      "so real_time_factor != 1 makes them run ahead/behind")
        self.get_logger().info(
            f"agv_sim: world '{self.sim.world.name}' ({len(self.sim.world.rods)} rods, "
            f"{len(self.sim.world.segments)} segments), physics {cfg.physics_rate_hz:g} Hz, "
            f"real-time factor {cfg.real_time_factor:g}, clock "
            f"{'published' if cfg.publish_clock else 'followed' if self._follower else 'system'}")

    # --- configuration ---------------------------------------------------------------
    def _reconfigure(self, cfg: SimConfig) -> None:
        self.sim.reconfigure(cfg)
        self._gate.timeout_s = cfg.cmd_timeout_s

    # --- inputs ------------------------------------------------------------------------
    def _on_cmd(self, msg: Twist | TwistStamped) -> None:
        v, w = twist_to_unicycle(msg)
        stamped = isinstance(msg, TwistStamped)
        self._diag.received(self._diag_cmd, msg.header.stamp if stamped else None)
        stamp_ns = stamp_to_ns(msg.header.stamp) if stamped else 0
        stamp_s = (stamp_ns - self._epoch_ns) * 1e-9 if stamp_ns else None
        if stamp_s is not None and self.sim.time_s - stamp_s > self._gate.timeout_s:
            self._diag_cmd.late += 1  # older than cmd_timeout_s on arrival: brakes
        if not self._gate.offer(v, w, self.sim.time_s, stamp_s):
            self._diag_cmd.dropped += 1
            self._warner.warn("non_finite_cmd", f"ignoring non-finite /cmd_vel v={v}, w={w}")
            return
        drv, robot = self.sim.config.drive, self.sim.config.robot
        r, l_ = twist_to_wheel_rates(v, w, robot.wheel_radius_m, robot.half_separation_m)
        if max(abs(r), abs(l_)) > drv.max_wheel_speed_rad_s:
            self._warner.warn("cmd_saturated", f"/cmd_vel v={v:.3g}, w={w:.3g} exceeds the wheel "
                              f"speed limit {drv.max_wheel_speed_rad_s:g} rad/s: scaled down "
                              "(curvature kept)")

    # --- stepping ----------------------------------------------------------------------
    def _stamp_ns(self) -> int:
        return self._epoch_ns + self.sim.time_ns

    def _on_tick_following(self) -> None:
        """Step up to the received clock (no /clock yet: wait); a clock far behind this
        simulator's time (its source restarted) re-anchors the stamps."""
        now_ns = self.get_clock().now().nanoseconds
        if now_ns == 0:
            return
        if not self._started:
            self._epoch_ns, self._started = now_ns, True
            self._publish_state(self._stamp_ns())
            self._next_js_ns += self._js_period_ns
            return
        behind_ns = now_ns - self._stamp_ns()
        if behind_ns < -int(1e9):
            self._warner.warn("clock_jump", "the followed /clock jumped back: re-anchoring")
            self._epoch_ns = now_ns - self.sim.time_ns
            return
        due = max(behind_ns, 0) // self._dt_ns
        max_steps = max(1, int(MAX_FOLLOW_LAG_S * 1e9) // self._dt_ns)
        if due > max_steps:
            self._warner.warn("behind_real_time", f"cannot keep up with /clock: dropping "
                              f"{due - max_steps} steps")
            self._dropped_steps += due - max_steps
            self._last_drop_wall_s = time.monotonic()
            self._epoch_ns += (due - max_steps) * self._dt_ns
            due = max_steps
        self._advance(due)

    def _on_tick(self) -> None:
        cfg = self.sim.config
        now = time.monotonic()
        if self._wall_anchor is None:
            self._wall_anchor = now
        elapsed = now - self._wall_anchor
        due = int(elapsed * cfg.real_time_factor * 1e9) // self._dt_ns - self._steps_since_anchor
        catch_up_s = MAX_CATCH_UP_CLOCK_WALL_S if cfg.publish_clock else MAX_CATCH_UP_WALL_S
        max_steps = max(1, int(catch_up_s * cfg.real_time_factor * 1e9) // self._dt_ns)
        if due > max_steps:
            self._warner.warn("behind_real_time", f"cannot keep real_time_factor "
                              f"{cfg.real_time_factor:g}: dropping {due - max_steps} steps"
                              + (" (sim time falls behind)" if cfg.publish_clock else ""))
            self._dropped_steps += due - max_steps
            self._last_drop_wall_s = now
            if not cfg.publish_clock:
                # On the system clock the stamps must stay on it: the dropped time is skipped
                # (the world stood still for it), not carried as a growing lag.
                self._epoch_ns += (due - max_steps) * self._dt_ns
            self._wall_anchor = now
            self._steps_since_anchor = 0
            due = max_steps
        else:
            self._steps_since_anchor += max(due, 0)
        self._advance(due)

    def _advance(self, due: int) -> None:
        """``due`` physics steps, then /clock and the messages they produced."""
        dt_s = self._dt_ns * 1e-9
        outbox: list[tuple[Any, Any]] = []
        for _ in range(max(due, 0)):
            v, w = self._gate.command(self.sim.time_s)
            self.sim.step(dt_s, v, w)
            t = self.sim.time_ns
            if t >= self._next_js_ns:
                self._next_js_ns += self._js_period_ns
                outbox.extend(self._state_messages(self._stamp_ns()))
            if t >= self._next_scan_ns:
                self._next_scan_ns += self._scan_period_ns
                outbox.append((self._pub_scan, self._scan_message(self._stamp_ns())))
        if due > 0:
            self._publish_clock()  # first, so receivers' clocks are at or past the stamps
        for pub, msg in outbox:
            pub.publish(msg)

    def _sim_diagnostics(self, now_s: float) -> list[TaskStatus]:
        """The ``agv_sim: simulation`` status: achieved real-time factor, dropped steps."""
        cfg = self.sim.config
        wall = now_s - self._wall_start
        achieved = self.sim.time_s / wall if wall > 0 else float("nan")
        behind = (self._last_drop_wall_s is not None
                  and now_s - self._last_drop_wall_s < cfg.diagnostics.window_s)
        return [summary_status(
            status_name(self.get_name(), "simulation"),
            DiagnosticLevel.WARN if behind else DiagnosticLevel.OK,
            f"behind real time: {self._dropped_steps} physics steps dropped" if behind else "ok",
            {"sim_time_s": self.sim.time_s, "real_time_factor": cfg.real_time_factor,
             "achieved_real_time_factor": achieved, "dropped_steps": self._dropped_steps,
             "clock": "published" if cfg.publish_clock else "system"})]

    # --- outputs -----------------------------------------------------------------------
    def _publish_clock(self) -> None:
        if self._pub_clock is not None:
            self._pub_clock.publish(Clock(clock=ns_to_stamp(self._stamp_ns())))

    def _state_messages(self, stamp_ns: int) -> list[tuple[Any, Any]]:
        cfg = self.sim.config
        v, w = self.sim.twist
        js = make_joint_state(stamp_ns, [cfg.robot.left_wheel_joint, cfg.robot.right_wheel_joint],
                              self.sim.encoder_angles(), self.sim.wheel_rates)
        gt = make_odometry(stamp_ns, cfg.robot.map_frame, cfg.robot.base_frame, self.sim.pose,
                           linear_velocity=v, angular_velocity=w)
        return [(self._pub_js, js), (self._pub_gt, gt)]

    def _publish_state(self, stamp_ns: int) -> None:
        for pub, msg in self._state_messages(stamp_ns):
            pub.publish(msg)

    def _scan_message(self, stamp_ns: int) -> LaserScan:
        lc = self.sim.config.laser
        return make_scan(stamp_ns, self.sim.config.robot.laser_frame_id, self.sim.scan(),
                         lc.angle_min_rad,
                         lc.resolution_rad, lc.min_range_m, lc.max_range_m,
                         scan_time=1.0 / lc.rate_hz, time_increment=0.0)

    def _world_markers(self) -> MarkerArray:
        world = self.sim.world
        stamp = self._stamp_ns()
        diameter = float(world.rods[:, 2].max()) if len(world.rods) else 0.05
        map_frame = self.sim.config.robot.map_frame
        markers = make_landmark_markers(stamp, map_frame, world.rod_positions,
                                        namespace="world_rods", rod_diameter_m=diameter)
        markers.markers.append(make_segment_marker(stamp, map_frame, world.segments,
                                                   namespace="world_walls"))
        return markers


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``ros2 run agv_hw_sim agv_sim``."""
    return run_node(
        AgvSimNode,
        executable="agv_sim",
        description=__doc__ or "",
        configs=[SimConfig],
        argv=argv,
    )


if __name__ == "__main__":
    raise SystemExit(main())
