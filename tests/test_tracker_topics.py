"""agv_sim + backstepping_tracker as separate processes over DDS (sim time, faster than real).

Design notes: ``docs/design.md`` (tests/test_tracker_topics.py).
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters

from agv_control.trajectories import make_trajectory
from agv_hw_sim.sim_node import MAX_CATCH_UP_CLOCK_WALL_S, MIN_TICK_S
from agv_msgs_py import conventions as cv
from agv_msgs_py import qos
from agv_msgs_py.conversions import (
    make_odometry,
    odometry_to_planar,
    path_to_array,
    pose_to_pose2d,
    stamp_to_ns,
)
from agv_msgs_py.geometry import wrap_angle
from tests.ros_harness import SCHEDULING_SLACK_WALL_S, assert_covers

pytestmark = pytest.mark.integration

START_TIMEOUT_S = 30.0  # wall: process start + discovery on a loaded machine
GT, REF, CMD = cv.TOPIC_GROUND_TRUTH, cv.TOPIC_REFERENCE_POSE, cv.TOPIC_CMD_VEL
ERR = cv.TOPIC_TRACKING_ERROR
RELAY = "/relay_pose"
START_DELAY_S = 3.0  # sim: lets the probe discover /reference_pose before the AGV moves
#: Longest stretch of sim time the probe may miss of a 50 Hz topic [s]: a probe starved of
#: CPU for up to 1 s of wall time at real_time_factor 2 loses what the publisher's keep-last
#: history no longer holds (0.78 s sim measured beside the in-process tests on 2 cores); a
#: longer unobserved stretch of the run is not allowed.
MAX_GAP_S = 2.0


def stamp_s(msg: Any) -> float:
    return stamp_to_ns(msg.header.stamp) * 1e-9


def trajectory_of(traj: dict[str, Any]) -> Any:
    """The trajectory the tracker builds from the parameters ``traj``."""
    return make_trajectory(traj["trajectory"], **{k: v for k, v in traj.items()
                                                  if k != "trajectory"})


def start_stack(launch: Any, probe: Any, rtf: float, traj: dict[str, Any],
                tracker: dict[str, Any], sim: dict[str, Any] | None = None) -> Any:
    """Start agv_sim at the trajectory's start pose and the tracker on sim time."""
    start = trajectory_of(traj).start_pose()
    probe.watch(GT, Odometry)
    probe.watch(REF, PoseStamped)
    probe.watch(ERR, Vector3Stamped)
    probe.watch(cv.TOPIC_REFERENCE_PATH, Path)
    launch("agv_hw_sim", "agv_sim", params={
        "real_time_factor": rtf, "initial_x_m": float(start[0]), "initial_y_m": float(start[1]),
        "initial_yaw_rad": float(start[2]), **(sim or {})})
    probe.wait_for_count(GT, 1, START_TIMEOUT_S)
    return launch("agv_control", "backstepping_tracker",
                  params={"use_sim_time": True, **traj, **tracker})


def position_errors(probe: Any, skip_s: float) -> tuple[np.ndarray, float, float]:
    """|true − reference| at each /ground_truth stamp ``skip_s`` after the trajectory started.

    The start is the first /ground_truth stamp that moved (the AGV starts exactly at the
    reference's start and the trajectory starts at rest); the reference is interpolated at
    the ground-truth stamps, which must cover the rest of the run (``MAX_GAP_S``). Returns
    (errors, t_start, t_end).
    """
    gts = probe.messages(GT)
    t_gt = np.array([stamp_s(m) for m in gts])
    planar = [odometry_to_planar(m) for m in gts]
    xy_gt = np.array([p.pose[:2] for p in planar])
    moving = np.flatnonzero(np.hypot(*(xy_gt - xy_gt[0]).T) > 1e-5)
    assert moving.size, "the AGV never moved"
    t_start = float(t_gt[max(moving[0] - 1, 0)])
    refs = probe.messages(REF)
    t_ref = np.array([stamp_s(m) for m in refs])
    xy_ref = np.array([[m.pose.position.x, m.pose.position.y] for m in refs])
    t_from = max(t_start + skip_s, t_ref[0])
    sel = (t_gt >= t_from) & (t_gt <= t_ref[-1])
    ref_at = np.column_stack([np.interp(t_gt[sel], t_ref, xy_ref[:, 0]),
                              np.interp(t_gt[sel], t_ref, xy_ref[:, 1])])
    assert_covers(t_gt[sel], t_from, t_ref[-1], MAX_GAP_S,
                  "/ground_truth compared with /reference_pose")
    return np.hypot(*(xy_gt[sel] - ref_at).T), t_start, float(t_ref[-1])


def arc(pose: np.ndarray, v: float, w: float, dt: float) -> np.ndarray:
    """Unicycle (paper Eq. 1) with constant (v, ω) over dt, exact arc."""
    x, y, th = pose
    if abs(w * dt) < 1e-9:
        return np.array([x + v * dt * math.cos(th + 0.5 * w * dt),
                         y + v * dt * math.sin(th + 0.5 * w * dt), th + w * dt])
    return np.array([x + v / w * (math.sin(th + w * dt) - math.sin(th)),
                     y - v / w * (math.cos(th + w * dt) - math.cos(th)), th + w * dt])


def eq3_error(ref: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Tracking error of paper Eq. (3): the world error rotated into the AGV frame."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    dx, dy = ref[0] - pose[0], ref[1] - pose[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, wrap_angle(ref[2] - pose[2])])


def check_tracking_error(probe: Any, t_from: float, pose_timeout_s: float
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Each /tracking_error after ``t_from`` against Eq. (3) recomputed from the
    /reference_pose of its stamp and the /ground_truth pose the tracker had, propagated to
    the stamp like the tracker's latency compensation. Which pose it had is not known from
    outside (on a loaded machine sim-time poses reach the tracker up to ~0.1 s early or
    late against its /clock), so every pose within ``pose_timeout_s`` is a candidate and
    the best one counts. Returns (errors checked N×3, their mismatch [m or rad])."""
    refs = {stamp_to_ns(m.header.stamp): pose_to_pose2d(m.pose) for m in probe.messages(REF)}
    gts = [odometry_to_planar(m) for m in probe.messages(GT)]
    gt_ns = np.array([g.stamp_ns for g in gts])
    window_ns = int(pose_timeout_s * 1e9)
    checked, mismatch, stamps = [], [], []
    for msg in probe.messages(ERR):
        t_ns = stamp_to_ns(msg.header.stamp)
        if t_ns * 1e-9 < t_from or t_ns not in refs:
            continue
        e = np.array([msg.vector.x, msg.vector.y, msg.vector.z])
        lo, hi = np.searchsorted(gt_ns, [t_ns - window_ns, t_ns + window_ns])
        best = math.inf
        for g in gts[lo:hi]:
            pose = arc(g.pose, g.linear_velocity, g.angular_velocity, (t_ns - g.stamp_ns) * 1e-9)
            best = min(best, float(np.max(np.abs(eq3_error(refs[t_ns], pose) - e))))
        checked.append(e)
        stamps.append(t_ns * 1e-9)
        mismatch.append(best)
    assert checked, "no /tracking_error with a matching /reference_pose"
    assert_covers(stamps, t_from, max(stamps), MAX_GAP_S, "/tracking_error checked")
    return np.array(checked), np.array(mismatch)


@pytest.mark.parametrize(("traj", "rtf"), [
    ({"trajectory": "figure_eight", "length_m": 2.5, "width_m": 1.25}, 2.0),  # 18 s of sim time
], ids=["figure_eight"])  # the wiring; the accuracy over whole laps: tests/test_closed_loop.py
def test_perfect_pose_tracking_within_2cm(launch: Any, probe: Any, traj: dict[str, Any],
                                          rtf: float) -> None:
    shape = trajectory_of(traj)
    duration = shape.duration_s
    # [rad/s] the reference's peak turn rate (1.92 on this figure eight)
    peak_w = float(np.max(np.abs(shape.sample_many(np.linspace(0.0, duration, 2000))[:, 4])))
    # pose_timeout_s 1.0: on a loaded 2-core machine agv_sim sometimes catches up a late
    # wall tick in one batch, so a pose can be a few hundred ms (sim) old when the tracker
    # ticks; stopping for it is tested below, here it would only measure the CPU.
    # Same reason for the sim's cmd_timeout_s: a tracker starved of CPU for 0.2 s wall must
    # not make agv_sim brake (its command timeout is tested in test_sim_topics.py).
    # start_delay_s: the probe discovers /reference_pose before the AGV moves.
    tracker = start_stack(launch, probe, rtf, traj, {"pose_topic": GT, "pose_timeout_s": 1.0,
                                                     "start_delay_s": START_DELAY_S},
                          sim={"cmd_timeout_s": 2.0})
    probe.wait_for_count(REF, 1, START_TIMEOUT_S)
    t0 = stamp_s(probe.messages(REF)[0])  # at or after the trajectory start

    def finished() -> bool:  # the reference and the truth the probe has both past the end
        t_end = t0 + START_DELAY_S + duration + 1.0
        return min(stamp_s(probe.messages(REF)[-1]), stamp_s(probe.messages(GT)[-1])) > t_end

    probe.wait_for(finished, 3.0 * duration / rtf + 30.0, "the end of the trajectory")
    assert tracker.alive, tracker.log_text()
    errs, t_start, t_end = position_errors(probe, skip_s=5.0)
    # compared over the whole run (no gap > MAX_GAP_S); at least half the 50 Hz stamps
    assert errs.size > 0.5 * 50 * (duration - 5.0)
    print(f"{traj['trajectory']}: max {1e3 * errs.max():.2f} mm, rms "
          f"{1e3 * math.sqrt(np.mean(errs**2)):.2f} mm over {t_end - t_start:.1f} s sim")
    gap = float(np.max(np.diff([stamp_s(m) for m in probe.messages(REF)])))
    assert errs.max() < 0.02, (f"max error {errs.max():.3f} m; longest gap between commands "
                               f"{gap:.2f} s sim (nominal 0.02: > 0.1 means the machine "
                               f"could not run real_time_factor {rtf})")
    # /tracking_error is Eq. (3) of what the tracker saw, and small after convergence
    e, mismatch = check_tracking_error(probe, t_start + 5.0, pose_timeout_s=1.0)
    exact = mismatch < 1e-7
    print(f"/tracking_error after 5 s: {int(exact.sum())} of {len(e)} reproduced exactly "
          f"(worst {mismatch.max():.1e}); max |e1| {1e3 * np.abs(e[:, 0]).max():.2f} mm, "
          f"|e2| {1e3 * np.abs(e[:, 1]).max():.2f} mm, |e3| {np.abs(e[:, 2]).max():.4f} rad")
    assert len(e) > 0.5 * 50 * (duration - 5.0)
    # every message is Eq. (3) of the published reference and a recorded pose; a rare one
    # may come from a pose the probe's own record lost on a loaded machine: bounded, few
    assert np.mean(exact) > 0.99 and mismatch.max() < 2e-3, np.sort(mismatch)[-5:]
    # heading: one catch-up batch of agv_sim steps the AGV on a command that old (0.04 s sim
    # at rtf 2) while the reference turns on, so |e3| may reach peak_w x that lag (0.077 rad);
    # in process, without the batches, this run's |e3| stays under 0.01 rad
    assert np.max(np.hypot(e[:, 0], e[:, 1])) < 0.02
    assert np.max(np.abs(e[:, 2])) < peak_w * MAX_CATCH_UP_CLOCK_WALL_S * rtf
    # the latched path arrived and starts at the reference's start
    path = path_to_array(probe.messages(cv.TOPIC_REFERENCE_PATH)[-1])
    # (the trajectory's own start: on a loaded machine the probe may match the tracker's
    # /reference_pose only after the AGV started)
    start = shape.start_pose()
    assert np.hypot(path[0, 0] - start[0], path[0, 1] - start[1]) < 1e-6
    # after the end the AGV stands still where the trajectory ends
    last = odometry_to_planar(probe.messages(GT)[-1])
    assert abs(last.linear_velocity) < 1e-3 and abs(last.angular_velocity) < 1e-3


def _set_parameter(probe: Any, name: str, value: float) -> Any:
    client = probe.node.create_client(SetParameters, "/backstepping_tracker/set_parameters")
    assert client.wait_for_service(timeout_sec=START_TIMEOUT_S)
    req = SetParameters.Request(parameters=[ParameterMsg(
        name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value))])
    done = threading.Event()
    fut = client.call_async(req)
    fut.add_done_callback(lambda _f: done.set())
    assert done.wait(10.0), "set_parameters timed out"
    return fut.result().results[0]


def test_pose_loss_stops_within_timeout_and_resumes(launch: Any, probe: Any) -> None:
    rtf, timeout, rate = 3.0, 0.25, 50.0
    traj = {"trajectory": "rounded_rectangle"}
    probe.watch(CMD, TwistStamped)
    relay_pub = probe.publisher(RELAY, Odometry)
    relay = {"on": True, "last_stamp": math.nan}

    def relay_cb(msg: Odometry) -> None:
        if relay["on"]:
            relay_pub.publish(msg)
            relay["last_stamp"] = stamp_s(msg)

    probe.node.create_subscription(Odometry, GT, relay_cb, qos.RELIABLE_QOS)
    start_stack(launch, probe, rtf, traj,
                {"pose_topic": RELAY, "cmd_vel_stamped": True, "pose_timeout_s": timeout,
                 "rate_hz": rate}, sim={"use_twist_stamped": True})

    def cruising() -> bool:
        cmds = probe.messages(CMD)
        return bool(cmds) and cmds[-1].twist.linear.x > 0.3

    probe.wait_for(cruising, START_TIMEOUT_S, "the tracker driving at cruise speed")

    # run-time gains: accepted when valid, rejected with the reason otherwise
    assert _set_parameter(probe, "k1", 2.5).successful
    bad = _set_parameter(probe, "k2", -1.0)
    assert not bad.successful and "k2" in bad.reason

    relay["on"] = False  # the pose source dies; the sim keeps running
    n_cmd = len(probe.received(CMD))

    def zero_after_loss() -> bool:
        return any(c.twist.linear.x == 0.0 and c.twist.angular.z == 0.0
                   for c in probe.messages(CMD)[n_cmd:])

    probe.wait_for(zero_after_loss, 10.0, "a zero command after the pose stopped")
    t_last_pose = relay["last_stamp"]
    cmds = probe.messages(CMD)[n_cmd:]
    first_zero = next(c for c in cmds if c.twist.linear.x == 0.0 and c.twist.angular.z == 0.0)
    latency = stamp_s(first_zero) - t_last_pose
    clock_step = MIN_TICK_S * rtf  # agv_sim advances /clock in MIN_TICK_S wall ticks
    print(f"zero command {1e3 * latency:.1f} ms (sim) after the last pose "
          f"(bound {1e3 * (timeout + 1 / rate):.0f} ms + clock step {1e3 * clock_step:.0f} ms)")
    assert timeout < latency <= timeout + 1.0 / rate + clock_step + SCHEDULING_SLACK_WALL_S * rtf
    moving_before = [c for c in cmds if stamp_s(c) < stamp_s(first_zero)]
    early = [(stamp_s(c), c.twist.linear.x, c.twist.angular.z) for c in moving_before
             if not c.twist.linear.x > 0.0]
    assert not early, f"early stop: {early[:5]}, last pose {t_last_pose:.3f}"  # no early stop

    # zero is held (published continuously) while the pose stays away
    n_zero = len(probe.received(CMD))
    probe.wait_for_count(CMD, n_zero + 25, 10.0)
    held = probe.messages(CMD)[n_zero:]
    assert all(c.twist.linear.x == 0.0 and c.twist.angular.z == 0.0 for c in held)
    ref_paused = probe.messages(REF)[-1].pose.position

    # the pose comes back: tracking resumes from the paused reference, no jump ahead
    n_ref = len(probe.received(REF))
    relay["on"] = True
    probe.wait_for(lambda: probe.messages(CMD)[-1].twist.linear.x > 0.05, 10.0, "resumed motion")
    refs = probe.messages(REF)[n_ref:]
    jump = math.hypot(refs[0].pose.position.x - ref_paused.x, refs[0].pose.position.y
                      - ref_paused.y)
    assert jump < 0.5 * 2.0 / rate  # at most a couple of periods of cruise


def test_contradictory_parameters_are_refused(launch: Any) -> None:
    proc = launch("agv_control", "backstepping_tracker",
                  params={"max_wheel_speed_rad_s": 4.0})
    assert proc.proc.wait(timeout=START_TIMEOUT_S) == 2
    log = proc.log_text()
    assert "max_wheel_speed_rad_s" in log and "refusing to start" in log


def _publish_poses(probe: Any, pub: Any, pose: np.ndarray, n: int, period_s: float) -> None:
    """``n`` fresh poses (stamped with the system clock, the tracker's wall clock) at a fixed
    pace: the pose source of the latency test (pacing a source is not waiting on a result)."""
    t_next = time.monotonic()
    for _ in range(n):
        pub.publish(make_odometry(time.time_ns(), cv.FRAME_MAP, cv.FRAME_BASE_LINK, pose))
        t_next += period_s
        delay = t_next - time.monotonic()
        if delay > 0.0:
            time.sleep(delay)


def _latencies(probe: Any, since: float) -> np.ndarray:
    """For each pose the probe received after ``since``: the first /cmd_vel after it [s]."""
    t_cmd = np.array([r.t_recv for r in probe.received(CMD)])
    out = []
    for r in probe.received(RELAY):
        if r.t_recv < since:
            continue
        k = int(np.searchsorted(t_cmd, r.t_recv))
        if k < len(t_cmd):
            out.append(t_cmd[k] - r.t_recv)
    return np.array(out)


def test_pose_to_cmd_vel_latency(launch: Any, probe: Any) -> None:
    """Wall clock, no simulator: the probe feeds poses and times pose → /cmd_vel by its own
    receive times (one clock, one process)."""
    rate, n_poses = 50.0, 100
    # RELAY first: when the probe finds a pose and a command both waiting (it was busy), its
    # executor takes them in subscription order, so the receive times keep the causal order
    probe.watch(RELAY, Odometry)
    probe.watch(CMD, Twist)
    probe.watch(ERR, Vector3Stamped)
    pub = probe.publisher(RELAY, Odometry)
    tracker = launch("agv_control", "backstepping_tracker", params={
        "pose_topic": RELAY, "rate_hz": rate, "trajectory": "line", "length_m": 50.0,
        # the pose stands at the start while the reference runs on: the following-error
        # stop (tests/test_safety_topics.py) is not what this test times
        "max_following_error_m": 0.0, "max_heading_error_rad": 0.0})
    probe.wait_for_count(CMD, 5, START_TIMEOUT_S)  # commands flow (zero: no pose yet)
    start = make_trajectory("line", length_m=50.0).start_pose()

    def discovered() -> bool:  # the tracker's subscription matched the probe's publisher
        return pub.get_subscription_count() > 0

    probe.wait_for(discovered, START_TIMEOUT_S, "the tracker subscribing to the relay")
    _publish_poses(probe, pub, start, 10, 0.01)  # warm-up (first-use costs)

    # 1) poses at 100 Hz: each is answered at once, by one command
    t0 = time.monotonic()
    n_cmd0 = len(probe.received(CMD))
    _publish_poses(probe, pub, start, n_poses, 0.01)
    probe.wait_for(lambda: probe.received(CMD)[-1].t_recv > probe.received(RELAY)[-1].t_recv,
                   5.0, "the command after the last pose")
    lat = _latencies(probe, t0)
    cmds = [r for r in probe.received(CMD)[n_cmd0:] if r.t_recv <= probe.received(RELAY)[-1].t_recv
            + 0.001]
    window = probe.received(RELAY)[-1].t_recv - t0
    med, p99 = 1e3 * np.median(lat), 1e3 * np.percentile(lat, 99)
    print(f"pose -> /cmd_vel median {med:.2f} ms, p99 {p99:.2f} ms, max "
          f"{1e3 * lat.max():.2f} ms over {len(lat)} poses; {len(cmds) / window:.0f} commands/s")
    assert tracker.alive, tracker.log_text()
    assert len(lat) >= 0.9 * n_poses  # best effort: a pose may drop on a loaded machine
    assert med < 5.0, f"median pose -> /cmd_vel {med:.2f} ms"
    # one command per pose: the watchdog (period 20 ms) never had to fire
    assert len(cmds) <= len(lat) + 3

    # 2) poses at 10 Hz: the watchdog keeps /cmd_vel at >= rate_hz with tracking commands
    n_cmd, n_err = len(probe.received(CMD)), len(probe.received(ERR))
    t1 = time.monotonic()
    _publish_poses(probe, pub, start, 10, 0.1)
    span = time.monotonic() - t1
    slow = [r.t_recv for r in probe.received(CMD)[n_cmd:]]
    n_tracking = len(probe.received(ERR)) - n_err  # /tracking_error: only while tracking
    gaps = np.diff(slow)
    print(f"slow poses (10 Hz): {len(slow) / span:.0f} commands/s, largest gap "
          f"{1e3 * gaps.max():.1f} ms, {n_tracking} tracking")
    # the watchdog's commands: 3x+ the pose rate even when the loaded machine starves the
    # tracker for a while (a tick after a pose skips: gaps up to two periods)
    assert len(slow) >= 0.6 * rate * span
    assert np.median(gaps) < 1.0 / rate + 0.005
    assert n_tracking >= 0.8 * len(slow)


def test_a_path_on_goal_path_is_followed_and_a_malformed_one_refused(launch: Any,
                                                                     probe: Any) -> None:
    """/goal_path while the AGV stands at the end of a short line: a malformed path (one
    pose) is refused with its reason and changes nothing; an L path is followed from the
    AGV's pose to its end (within 5 cm of the truth), /reference_path becomes it."""
    from agv_msgs_py.conversions import make_path

    traj = {"trajectory": "line", "length_m": 1.0}
    tracker = start_stack(launch, probe, 2.0, traj, {"pose_topic": GT, "pose_timeout_s": 1.0},
                          sim={"cmd_timeout_s": 2.0})
    pub = probe.publisher(cv.TOPIC_GOAL_PATH, Path)
    probe.wait_for(lambda: probe.node.count_subscribers(cv.TOPIC_GOAL_PATH) > 0,
                   START_TIMEOUT_S, "the tracker's /goal_path subscription")
    probe.wait_for_count(cv.TOPIC_REFERENCE_PATH, 1, START_TIMEOUT_S)
    start = make_trajectory("line", length_m=1.0).start_pose()
    end = start[:2] + np.array([math.cos(start[2]), math.sin(start[2])])

    def standing_at(xy: np.ndarray) -> bool:
        gt = probe.messages(GT)
        last = odometry_to_planar(gt[-1]) if gt else None
        return (last is not None and abs(last.linear_velocity) < 1e-3
                and float(np.hypot(*(last.pose[:2] - xy))) < 0.05)

    probe.wait_for(lambda: standing_at(end), 60.0, "the AGV at the line's end")
    n_paths = len(probe.messages(cv.TOPIC_REFERENCE_PATH))
    pub.publish(make_path(0, "map", [[end[0] + 1.0, end[1], 0.0]]))
    probe.wait_for(lambda: "[path_rejected]" in tracker.log_text(), 10.0, "the refusal")
    assert "at least 2 distinct poses" in tracker.log_text()
    assert len(probe.messages(cv.TOPIC_REFERENCE_PATH)) == n_paths  # nothing changed
    goal = np.array([[end[0] + 1.0, end[1]], [end[0] + 2.0, end[1]],
                     [end[0] + 2.0, end[1] + 1.0]])  # an L: 0.22 m at its corner
    pub.publish(make_path(0, "map", np.column_stack([goal, np.zeros(3)])))
    probe.wait_for(lambda: "[path] following" in tracker.log_text(), 10.0, "the new path")
    probe.wait_for(lambda: standing_at(goal[-1]), 60.0, "the AGV at the path's end")
    new = path_to_array(probe.messages(cv.TOPIC_REFERENCE_PATH)[-1])
    assert np.hypot(*(new[-1, :2] - goal[-1])) < 1e-6
    assert np.hypot(*(new[0, :2] - end)) < 0.05  # joined from where the AGV stood
    assert tracker.alive


def test_the_follow_path_action_tracks_a_goal_is_preempted_and_cancels(launch: Any,
                                                                       probe: Any) -> None:
    """The follow_path action over DDS (agv_interfaces/action/FollowPath), the AGV standing
    at the end of a short line: a goal with a NaN pose ends at once INVALID_PATH with the
    reason; a goal A under way is preempted by a goal B (A ends PREEMPTED, the AGV never
    stops at the switch); B ends REACHED within 5 cm of its last pose, its feedback counting
    the distance down while tracking; a goal C is cancelled at speed: it ends CANCELED with
    the AGV at rest, having slowed no faster than max_linear_accel_m_s2 (the accuracy over a
    whole run: tests/test_closed_loop.py::test_paths_given_at_run_time_meet_the_demo_targets)."""
    from rclpy.action import ActionClient

    from agv_control.follow_path import GoalCode
    from agv_interfaces.action import FollowPath
    from agv_msgs_py.conversions import make_follow_path_goal, make_path

    for code in GoalCode:  # the pure core's codes are the action's constants
        assert getattr(FollowPath.Result, code.name) == code.value
    traj = {"trajectory": "line", "length_m": 0.5}
    accel = 1.0  # max_linear_accel_m_s2 (the default)
    start_stack(launch, probe, 2.0, traj, {"pose_topic": GT, "pose_timeout_s": 1.0,
                                           "max_linear_accel_m_s2": accel},
                sim={"cmd_timeout_s": 2.0})
    client = ActionClient(probe.node, FollowPath, cv.ACTION_FOLLOW_PATH)
    probe.wait_for(client.server_is_ready, START_TIMEOUT_S, "the follow_path action server")

    def truth() -> Any:
        return odometry_to_planar(probe.messages(GT)[-1])

    def standing() -> bool:
        return bool(probe.messages(GT)) and abs(truth().linear_velocity) < 1e-3

    def ahead(dist: float, side: float = 0.0) -> np.ndarray:
        p = truth().pose
        c, s = math.cos(p[2]), math.sin(p[2])
        return p[:2] + dist * np.array([c, s]) + side * np.array([-s, c])

    def path_of(points: list[np.ndarray]) -> Path:
        pts = np.asarray(points, dtype=float)
        return make_path(0, "map", np.column_stack([pts, np.zeros(len(pts))]))

    feedback: dict[str, list[Any]] = {"A": [], "B": [], "C": []}

    def send(name: str, path: Path) -> Any:
        fut = client.send_goal_async(make_follow_path_goal(path),
                                     feedback_callback=lambda m: feedback[name].append(m.feedback))
        probe.wait_for(fut.done, 10.0, f"goal {name} answered")
        handle = fut.result()
        assert handle.accepted
        return handle, handle.get_result_async()

    probe.wait_for(lambda: len(probe.messages(GT)) > 10 and standing()
                   and truth().pose[0] > 0.4, 60.0, "the AGV at the line's end")
    _, bad = send("bad", path_of([ahead(1.0), np.array([math.nan, 0.0]), ahead(2.0)]))
    probe.wait_for(bad.done, 10.0, "the malformed goal's result")
    assert bad.result().result.code == FollowPath.Result.INVALID_PATH
    assert "pose 1 is not finite" in bad.result().result.reason

    _, res_a = send("A", path_of([ahead(1.0), ahead(3.0), ahead(4.0, 1.5), ahead(4.0, 3.0)]))
    probe.wait_for(lambda: truth().linear_velocity > 0.3, 30.0, "goal A under way")
    n_gt = len(probe.messages(GT))
    goal_b = [ahead(1.0), ahead(2.0, 0.3), ahead(3.0, 0.3)]
    _, res_b = send("B", path_of(goal_b))
    probe.wait_for(res_a.done, 10.0, "goal A's result")
    assert res_a.result().result.code == FollowPath.Result.PREEMPTED
    probe.wait_for(res_b.done, 60.0, "goal B's result")
    b = res_b.result().result
    assert b.code == FollowPath.Result.REACHED, b.reason
    assert b.distance_to_goal_m < 0.05
    assert np.hypot(*(truth().pose[:2] - goal_b[-1])) < 0.05
    switch = [odometry_to_planar(m).linear_velocity for m in probe.messages(GT)[n_gt:n_gt + 25]]
    assert min(switch) > 0.2  # under way through the switch (0.5 s at 50 Hz)
    fb = [f for f in feedback["B"] if f.state == "tracking"]
    assert len(fb) >= 5
    remaining = [f.distance_remaining_m for f in fb]
    assert remaining[0] > 2.0 and np.all(np.diff(remaining) <= 1e-9)
    assert max(math.hypot(f.tracking_error.x, f.tracking_error.y) for f in fb) < 0.05

    handle_c, res_c = send("C", path_of([ahead(1.0), ahead(5.0)]))
    probe.wait_for(lambda: truth().linear_velocity > 0.4, 30.0, "goal C at speed")
    n_gt = len(probe.messages(GT))
    cancel = handle_c.cancel_goal_async()
    probe.wait_for(cancel.done, 10.0, "the cancel's answer")
    assert len(cancel.result().goals_canceling) == 1
    probe.wait_for(res_c.done, 10.0, "goal C's result")
    assert res_c.result().result.code == FollowPath.Result.CANCELED
    probe.wait_for(standing, 10.0, "the AGV at rest after the cancel")
    braking = [odometry_to_planar(m) for m in probe.messages(GT)[n_gt:]]
    t = np.array([o.stamp_ns for o in braking]) * 1e-9
    v = np.array([o.linear_velocity for o in braking])
    # over 0.1 s (5 samples at 50 Hz): a late tracker callback on a loaded machine makes one
    # larger command step that the drive follows at its own, higher limit for a sample
    k = min(5, len(v) - 1)
    decel = -float(np.min((v[k:] - v[:-k]) / (t[k:] - t[:-k])))
    print(f"\nfollow_path: B reached {100 * b.distance_to_goal_m:.1f} cm from its end, "
          f"{len(fb)} feedback, {min(switch):.2f} m/s at the switch; C cancelled at "
          f"{v[0]:.2f} m/s, stopped in {t[-1] - t[0]:.2f} s, peak deceleration {decel:.2f} m/s^2")
    assert v[0] > 0.35 and decel <= 1.1 * accel
