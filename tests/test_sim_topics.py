"""agv_sim as a real process over DDS: encoders vs ground truth, cmd timeout, NaN commands.

Sim time runs at ``RTF`` × real time; every duration below is sim time, read from the
stamps the node publishes.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from ament_index_python.packages import get_package_share_directory
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState, LaserScan
from visualization_msgs.msg import Marker, MarkerArray

from agv_hw_sim.lidar import LidarConfig, beam_angles, raycast, sensor_pose_in_map
from agv_hw_sim.world import default_world
from agv_msgs_py import conventions as cv
from agv_msgs_py.conversions import (
    make_twist,
    make_twist_stamped,
    odometry_to_planar,
    scan_ranges,
    stamp_to_ns,
    wheel_state,
)
from agv_msgs_py.diff_drive import integrate_wheel_angles, wheel_rates_to_twist
from agv_msgs_py.robot import ENCODER_TICKS_PER_REV, WHEEL_RADIUS_M, WHEEL_SEPARATION_M
from agv_msgs_py.robot_description import RobotDescription

pytestmark = pytest.mark.integration

RTF = 4.0
GT = cv.TOPIC_GROUND_TRUTH
JS = cv.TOPIC_JOINT_STATES
START_TIMEOUT_S = 30.0  # wall: process start + discovery on a loaded machine
R, S = WHEEL_RADIUS_M, 0.5 * WHEEL_SEPARATION_M
TICK = 2.0 * math.pi / ENCODER_TICKS_PER_REV


def sim_time(msg: Any) -> float:
    return stamp_to_ns(msg.header.stamp) * 1e-9


def start_sim(launch: Any, probe: Any, **params: Any) -> Any:
    probe.watch(GT, Odometry)
    probe.watch(JS, JointState)
    proc = launch("agv_hw_sim", "agv_sim", params={"real_time_factor": RTF, **params})
    probe.wait_for_count(GT, 1, START_TIMEOUT_S)
    return proc


def drive(probe: Any, pub: Any, duration_s: float, make_cmd: Any, every: int = 5) -> float:
    """Publish ``make_cmd()`` after every ``every``-th /ground_truth message (50 Hz sim)
    for ``duration_s`` of sim time; returns the latest sim time seen at the last publish."""
    t_end = sim_time(probe.messages(GT)[-1]) + duration_s
    t_published = math.nan
    while True:
        n = len(probe.received(GT))
        t_seen = sim_time(probe.messages(GT)[-1])
        if t_seen >= t_end:
            return t_published
        pub.publish(make_cmd())
        t_published = t_seen
        probe.wait_for_count(GT, n + every, 10.0)


def settle(probe: Any, pub: Any, make_cmd: Any, v: float, w: float, every: int = 5) -> None:
    """Publish ``make_cmd()`` until /ground_truth moves at (v, ω): covers DDS discovery of
    the new publisher and the drive's acceleration."""
    def moving() -> bool:
        t = probe.messages(GT)[-1].twist.twist
        return abs(t.linear.x - v) < 1e-6 and abs(t.angular.z - w) < 1e-6

    deadline_msgs = 50 * 30  # 30 s of sim time at most
    n0 = len(probe.received(GT))
    while not moving():
        n = len(probe.received(GT))
        assert n - n0 < deadline_msgs, f"the AGV never reached v={v}, w={w}"
        pub.publish(make_cmd())
        probe.wait_for_count(GT, n + every, 10.0)


def gt_after(probe: Any, t0: float) -> list[tuple[float, float]]:
    """(sim time, true V) of /ground_truth messages stamped after ``t0``."""
    return [(sim_time(m), m.twist.twist.linear.x) for m in probe.messages(GT) if sim_time(m) > t0]


def test_encoders_reproduce_ground_truth_and_scans_match_raycast(launch: Any, probe: Any
                                                                 ) -> None:
    probe.watch(cv.TOPIC_SCAN, LaserScan)
    probe.watch(cv.TOPIC_WORLD_MARKERS, MarkerArray)
    start_sim(launch, probe, cmd_timeout_s=2.0, seed=3)
    pub = probe.publisher(cv.TOPIC_CMD_VEL, Twist)
    settle(probe, pub, lambda: make_twist(0.5, 0.0), 0.5, 0.0)
    script = [(1.5, 0.5, 0.0), (2.0, 0.4, 0.4), (1.5, 0.3, -0.5), (1.0, 0.0, 0.8),
              (0.5, 0.0, 0.0)]
    for duration, v, w in script:
        drive(probe, pub, duration, lambda v=v, w=w: make_twist(v, w))

    gts = {stamp_to_ns(m.header.stamp): odometry_to_planar(m) for m in probe.messages(GT)}
    wheels = [wheel_state(m, cv.LEFT_WHEEL_JOINT, cv.RIGHT_WHEEL_JOINT)
              for m in probe.messages(JS)]
    pairs = [(gts[w.stamp_ns], w) for w in wheels if w.stamp_ns in gts]
    assert len(pairs) > 0.9 * 6.5 * 50  # 50 Hz over the script, few or no losses
    truth = np.array([g.pose for g, _ in pairs])
    left = np.array([w.left_position for _, w in pairs])
    right = np.array([w.right_position for _, w in pairs])
    dr = integrate_wheel_angles(truth[0], right, left, R, S)

    # Heading is linear in the wheel angles: error ≤ r/(2s) · 2 ticks, never accumulating.
    heading_bound = R / (2 * S) * 2 * TICK
    dth = np.arctan2(np.sin(dr[:, 2] - truth[:, 2]), np.cos(dr[:, 2] - truth[:, 2]))
    assert np.abs(dth).max() <= heading_bound + 1e-9
    path = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(truth[:, :2], axis=0).T))])
    pos_err = np.hypot(*(dr[:, :2] - truth[:, :2]).T)
    assert path[-1] > 1.8  # 0.75 + 0.8 + 0.45 m
    assert np.all(pos_err <= path * heading_bound + 2 * R * TICK + 1e-4), pos_err.max()
    # The joint velocities are the true wheel rates behind the ground-truth twist.
    for g, w in pairs:
        v, om = wheel_rates_to_twist(w.right_velocity, w.left_velocity, R, S)
        assert (v, om) == pytest.approx((g.linear_velocity, g.angular_velocity), abs=1e-9)

    # Scans: frame, beams, stamps on the sim clock, ranges = ray casting ± noise.
    scans = probe.messages(cv.TOPIC_SCAN)
    assert len(scans) > 0.5 * 6.5 * 25  # best effort: some may be lost under load
    cfg, world = LidarConfig(), default_world()
    checked = 0
    for scan in scans:
        assert scan.header.frame_id == cv.FRAME_LASER
        assert len(scan.ranges) == 361
        g = gts.get(stamp_to_ns(scan.header.stamp))
        if g is None:
            continue
        expected = raycast(world, sensor_pose_in_map(g.pose, RobotDescription().laser_mount_pose),
                           beam_angles(cfg), cfg.max_range_m)
        got = scan_ranges(scan).astype(float)
        both = np.isfinite(expected) & np.isfinite(got)
        assert both.sum() > 300
        assert np.abs(got[both] - expected[both]).max() < 6 * cfg.range_sigma_m
        checked += 1
    assert checked > 20

    markers = probe.wait_for_count(cv.TOPIC_WORLD_MARKERS, 1, 5.0)[0].markers
    rods = [m for m in markers if m.type == Marker.CYLINDER]
    walls = [m for m in markers if m.type == Marker.LINE_LIST]
    assert len(rods) == len(world.rods)
    assert len(walls) == 1 and len(walls[0].points) == 2 * len(world.segments)


def test_cmd_vel_timeout_brakes(launch: Any, probe: Any) -> None:
    # default cmd_timeout_s = 0.5, at real time: at RTF's 4x a 0.1 s wall stall of the probe
    # or of the simulator (a loaded machine) is 0.4 s of sim time without a command, close to
    # the timeout measured here (a fresh-clone CI run saw braking 0.16 s after the last one)
    start_sim(launch, probe, real_time_factor=1.0)
    pub = probe.publisher(cv.TOPIC_CMD_VEL, Twist)
    settle(probe, pub, lambda: make_twist(0.5, 0.0), 0.5, 0.0)
    t_last = drive(probe, pub, 0.5, lambda: make_twist(0.5, 0.0))
    assert probe.messages(GT)[-1].twist.twist.linear.x == pytest.approx(0.5, abs=1e-6)
    probe.wait_for(lambda: any(abs(v) < 1e-3 for _, v in gt_after(probe, t_last)), 15.0,
                   "the AGV to stop after the last /cmd_vel")
    after = gt_after(probe, t_last)
    t_brake = next(t for t, v in after if v < 0.5 - 1e-4)
    t_stop = next(t for t, v in after if abs(v) < 1e-3)
    delay, brake = t_brake - t_last, t_stop - t_brake
    print(f"timeout: braking began {delay:.3f} s (sim) after the last command, "
          f"stopped {brake:.3f} s later")
    # The last command arrived at or after t_last (the probe's view lags the sim by
    # DDS latency × RTF, ~0.3 s under load); braking starts one timeout later, within a
    # 20 ms joint-states period.
    assert 0.5 - 0.02 <= delay <= 0.5 + 1.0
    # From 5 rad/s at 20 rad/s² (0.25 s) plus the 50 ms motor lag's tail.
    assert 0.2 <= brake <= 0.25 + 5 * 0.05 + 0.05


def test_non_finite_commands_are_ignored(launch: Any, probe: Any) -> None:
    proc = start_sim(launch, probe)
    pub = probe.publisher(cv.TOPIC_CMD_VEL, Twist)
    settle(probe, pub, lambda: make_twist(0.3, 0.1), 0.3, 0.1)
    t_valid = drive(probe, pub, 0.3, lambda: make_twist(0.3, 0.1))
    bad = iter([(math.nan, 0.0), (0.2, math.inf), (-math.inf, math.nan)] * 1000)
    drive(probe, pub, 2.0, lambda: make_twist(*next(bad)), every=2)
    after = gt_after(probe, t_valid)
    assert all(math.isfinite(m.pose.pose.position.x) and math.isfinite(m.twist.twist.linear.x)
               for m in probe.messages(GT))
    # Non-finite commands neither change the motion (it stays the valid command's until the
    # timeout brakes it: one fall to rest, no other set-point) ...
    v_after = np.array([v for _, v in after])
    peak = int(np.argmax(v_after))
    assert v_after[peak] == pytest.approx(0.3, abs=1e-6), v_after[:peak + 1]
    assert np.all(np.diff(v_after[peak:]) <= 1e-9), v_after[peak:]
    # ... nor refresh the timeout: the AGV brakes ~0.5 s after the last valid command (earlier
    # if the newest valid commands were still queued when the flood of bad ones replaced
    # them: the sim's /cmd_vel queue keeps the last 10).
    assert any(abs(v) < 1e-3 for t, v in after if t <= t_valid + 0.5 + 0.6 + 0.55)
    assert proc.alive
    log = proc.log_text()
    assert "non_finite_cmd" in log
    assert log.count("non_finite_cmd") <= 2  # throttled: once per cause per 5 s


def test_twist_stamped_mode_with_the_shipped_params_file(launch: Any, probe: Any) -> None:
    probe.watch(GT, Odometry)
    probe.watch(JS, JointState)
    shipped = Path(get_package_share_directory("agv_hw_sim")) / "config" / "agv_sim.yaml"
    launch("agv_hw_sim", "agv_sim", params_file=shipped,
           params={"real_time_factor": RTF, "use_twist_stamped": True})
    probe.wait_for_count(GT, 1, START_TIMEOUT_S)
    pub = probe.publisher(cv.TOPIC_CMD_VEL, TwistStamped)
    settle(probe, pub, lambda: make_twist_stamped(0, "base_link", 0.4, -0.2), 0.4, -0.2)
    last = probe.messages(GT)[-1].twist.twist
    assert (last.linear.x, last.angular.z) == pytest.approx((0.4, -0.2), abs=1e-6)
    js = wheel_state(probe.messages(JS)[-1], cv.LEFT_WHEEL_JOINT, cv.RIGHT_WHEEL_JOINT)
    assert (js.right_velocity, js.left_velocity) == pytest.approx(((0.4 - S * 0.2) / R,
                                                                   (0.4 + S * 0.2) / R),
                                                                  abs=1e-4)


def test_bad_parameter_refuses_to_start(launch: Any) -> None:
    proc = launch("agv_hw_sim", "agv_sim", params={"laser.rate_hz": 500.0})
    assert proc.proc.wait(timeout=30.0) == 2
    assert "laser.rate_hz" in proc.log_text()
