"""agv_sim + backstepping_tracker as separate processes over DDS (sim time, faster than real).

* Perfect pose (``pose_topic:=/ground_truth``): on the figure eight and the default loop the
  true pose stays within 2 cm of the reference after the first 5 s. /ground_truth and
  /reference_pose are compared at the same sim-time stamps (reference interpolated).
* Killing the pose source: the tracker reads its pose through a relay in the probe; when
  the relay stops, the tracker must publish zero within pose_timeout + one control period
  (sim time, from the command stamps), keep publishing zero, and resume from the paused
  reference when the pose comes back. Gains change at run time; bad ones are rejected.
* Contradictory parameters: the node refuses to start, naming the parameter.

Every duration is sim time read from message stamps.
"""

from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters

from agv_control.trajectories import make_trajectory
from agv_msgs_py import conventions as cv
from agv_msgs_py.conversions import odometry_to_planar, path_to_array, stamp_to_ns

pytestmark = pytest.mark.integration

START_TIMEOUT_S = 30.0  # wall: process start + discovery on a loaded machine
GT, REF, CMD = cv.TOPIC_GROUND_TRUTH, cv.TOPIC_REFERENCE_POSE, cv.TOPIC_CMD_VEL
RELAY = "/relay_pose"
START_DELAY_S = 3.0  # sim: lets the probe discover /reference_pose before the AGV moves


def stamp_s(msg: Any) -> float:
    return stamp_to_ns(msg.header.stamp) * 1e-9


def start_stack(launch: Any, probe: Any, rtf: float, traj: dict[str, Any],
                tracker: dict[str, Any], sim: dict[str, Any] | None = None) -> Any:
    """Start agv_sim at the trajectory's start pose and the tracker on sim time."""
    start = make_trajectory(traj["trajectory"], **{k: v for k, v in traj.items()
                                                   if k != "trajectory"}).start_pose()
    probe.watch(GT, Odometry)
    probe.watch(REF, PoseStamped)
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
    the ground-truth stamps. Returns (errors, t_start, t_end).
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
    sel = (t_gt >= max(t_start + skip_s, t_ref[0])) & (t_gt <= t_ref[-1])
    ref_at = np.column_stack([np.interp(t_gt[sel], t_ref, xy_ref[:, 0]),
                              np.interp(t_gt[sel], t_ref, xy_ref[:, 1])])
    return np.hypot(*(xy_gt[sel] - ref_at).T), t_start, float(t_ref[-1])


@pytest.mark.parametrize(("traj", "rtf"), [
    ({"trajectory": "figure_eight", "length_m": 6.0, "width_m": 3.0}, 2.0),  # 40 s of sim time
    ({"trajectory": "rounded_rectangle"}, 2.0),  # the default demo loop, 70 s of sim time
], ids=["figure_eight", "default_loop"])
def test_perfect_pose_tracking_within_2cm(launch: Any, probe: Any, traj: dict[str, Any],
                                          rtf: float) -> None:
    duration = make_trajectory(traj["trajectory"], **{k: v for k, v in traj.items()
                                                      if k != "trajectory"}).duration_s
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

    def finished() -> bool:
        return stamp_s(probe.messages(REF)[-1]) > t0 + START_DELAY_S + duration + 1.0

    probe.wait_for(finished, 3.0 * duration / rtf + 30.0, "the end of the trajectory")
    assert tracker.alive, tracker.log_text()
    errs, t_start, t_end = position_errors(probe, skip_s=5.0)
    assert errs.size > 0.8 * 50 * (duration - 5.0)  # compared over (nearly) the whole run
    print(f"{traj['trajectory']}: max {1e3 * errs.max():.2f} mm, rms "
          f"{1e3 * math.sqrt(np.mean(errs**2)):.2f} mm over {t_end - t_start:.1f} s sim")
    gap = float(np.max(np.diff([stamp_s(m) for m in probe.messages(REF)])))
    assert errs.max() < 0.02, (f"max error {errs.max():.3f} m; longest gap between commands "
                               f"{gap:.2f} s sim (nominal 0.02: > 0.1 means the machine "
                               f"could not run real_time_factor {rtf})")
    # the latched path arrived and starts at the reference's start
    path = path_to_array(probe.messages(cv.TOPIC_REFERENCE_PATH)[-1])
    first_ref = probe.messages(REF)[0].pose.position
    assert np.hypot(path[0, 0] - first_ref.x, path[0, 1] - first_ref.y) < 1e-6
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

    probe.node.create_subscription(Odometry, GT, relay_cb, cv.RELIABLE_QOS)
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
    clock_step = 0.005 * rtf  # agv_sim advances /clock in 5 ms wall ticks
    print(f"zero command {1e3 * latency:.1f} ms (sim) after the last pose "
          f"(bound {1e3 * (timeout + 1 / rate):.0f} ms + clock step {1e3 * clock_step:.0f} ms)")
    assert timeout < latency <= timeout + 1.0 / rate + clock_step + 1e-6
    moving_before = [c for c in cmds if stamp_s(c) < stamp_s(first_zero)]
    assert all(c.twist.linear.x > 0.0 for c in moving_before)  # no early stop either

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
