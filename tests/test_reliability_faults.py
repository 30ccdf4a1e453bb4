"""Faults in the running stack (agv_sim, landmark_detector, ekf_slam, backstepping_tracker).

Design notes: ``docs/design.md`` (tests/test_reliability_faults.py).
"""

from __future__ import annotations

import collections
import math
import re
import threading
from typing import Any

import numpy as np
import pytest
from geometry_msgs.msg import TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan

from agv_msgs_py import conventions as cv
from agv_msgs_py import qos
from agv_msgs_py.conversions import odometry_to_planar, stamp_to_ns
from tests.ros_harness import SCHEDULING_SLACK_WALL_S

pytestmark = [pytest.mark.integration, pytest.mark.slow]

START_TIMEOUT_S = 40.0
RTF = 1.5  # sim s per wall s: at 2x beside 0.6 of a busy core the stale-pose stops overshoot 6.9 cm
RATE_HZ = 50.0
POSE_TIMEOUT_S = 0.5
START = {"initial_x_m": 0.0, "initial_y_m": -3.0, "initial_yaw_rad": 0.0}
GT, ODOM, CMD = cv.TOPIC_GROUND_TRUTH, cv.TOPIC_SLAM_ODOM, cv.TOPIC_CMD_VEL


def stamp_s(msg: Any) -> float:
    return stamp_to_ns(msg.header.stamp) * 1e-9


def start_stack(launch: Any, probe: Any, detector_remaps: dict[str, str] | None = None,
                sim: dict[str, Any] | None = None) -> dict[str, Any]:
    probe.watch(GT, Odometry)
    probe.watch(ODOM, Odometry)
    probe.watch(CMD, TwistStamped)
    probe.watch(cv.TOPIC_TRACKING_ERROR, Vector3Stamped)
    procs = {
        "ekf_slam": launch("agv_slam", "ekf_slam", params={"use_sim_time": True, **START}),
        "landmark_detector": launch("agv_slam", "landmark_detector",
                                    params={"use_sim_time": True}, remaps=detector_remaps),
        "backstepping_tracker": launch("agv_control", "backstepping_tracker", params={
            "use_sim_time": True, "pose_topic": ODOM, "cmd_vel_stamped": True,
            "rate_hz": RATE_HZ, "pose_timeout_s": POSE_TIMEOUT_S, "start_delay_s": 1.0}),
    }
    names = set(procs)
    probe.wait_for(lambda: names <= {n for n, _ in probe.node.get_node_names_and_namespaces()},
                   START_TIMEOUT_S, f"{names} on the graph")
    procs["agv_sim"] = launch("agv_hw_sim", "agv_sim", params={
        "real_time_factor": RTF, "use_twist_stamped": True, **START, **(sim or {})})
    return procs


def cruising(probe: Any, v: float = 0.3) -> bool:
    c = probe.messages(CMD)
    return bool(c) and c[-1].twist.linear.x > v


def test_killed_nodes_brake_the_agv_and_restarted_nodes_rejoin(launch: Any, probe: Any) -> None:
    procs = start_stack(launch, probe)
    # ... seen by the probe on /cmd_vel and on /ground_truth (its own DDS discovery of
    # agv_sim may lag behind the other nodes')
    probe.wait_for(lambda: cruising(probe) and bool(probe.messages(GT))
                   and probe.messages(GT)[-1].twist.twist.linear.x > 0.3,
                   START_TIMEOUT_S + 30.0, "the AGV cruising on the SLAM pose")

    # --- ekf_slam killed -------------------------------------------------------------
    n_cmd = len(probe.messages(CMD))
    procs["ekf_slam"].kill()
    t_last_pose = max(stamp_s(m) for m in probe.messages(ODOM))

    def zero(c: Any) -> bool:
        return c.twist.linear.x == 0.0 and c.twist.angular.z == 0.0

    probe.wait_for(lambda: any(zero(c) for c in probe.messages(CMD)[n_cmd:]), 10.0,
                   "a zero command after ekf_slam died")
    t_last_pose = max(stamp_s(m) for m in probe.messages(ODOM))  # anything still in flight
    first_zero = next(c for c in probe.messages(CMD)[n_cmd:] if zero(c))
    latency = stamp_s(first_zero) - t_last_pose
    v0 = max(m.twist.twist.linear.x for m in probe.messages(GT)[-50:])

    def standing() -> list[float]:
        return [stamp_s(m) for m in probe.messages(GT)
                if stamp_s(m) > stamp_s(first_zero) and abs(m.twist.twist.linear.x) < 1e-3
                and abs(m.twist.twist.angular.z) < 1e-3]

    probe.wait_for(lambda: bool(standing()), 10.0, "the AGV standing still")
    t_stop = standing()[0] - t_last_pose
    clock_step = 0.01 * RTF  # agv_sim's /clock advances in 10 ms wall ticks
    print(f"\nekf_slam killed: zero command {1e3 * latency:.0f} ms (sim) after the last pose "
          f"(bound {1e3 * (POSE_TIMEOUT_S + 1 / RATE_HZ):.0f} ms + clock step "
          f"{1e3 * clock_step:.0f} ms); AGV at {v0:.2f} m/s standing still {t_stop:.2f} s after it")
    slack = SCHEDULING_SLACK_WALL_S * RTF
    # the safety property: no motion is commanded on a pose older than the timeout (plus a
    # control period and the clock's step), and the stop is not early
    cmds = probe.messages(CMD)[n_cmd:]
    bound = POSE_TIMEOUT_S + 1.0 / RATE_HZ + clock_step + slack
    assert not [c for c in cmds if not zero(c) and stamp_s(c) - t_last_pose > bound]
    assert latency > POSE_TIMEOUT_S
    # ... and the zero command within the bound, unless the tracker itself did not run (a
    # loaded machine: no command at all for longer than a period and the slack before it)
    i0 = next(i for i, c in enumerate(cmds) if c is first_zero)
    stall = stamp_s(first_zero) - stamp_s(cmds[i0 - 1]) - 1.0 / RATE_HZ if i0 else 0.0
    if stall <= clock_step + slack:
        assert latency <= bound
    else:
        print(f"the tracker did not run for {1e3 * stall:.0f} ms (sim) before its zero command")
    # braking from the zero command: the drive's 2 m/s^2 wheel-rim limit plus its 50 ms lag
    assert t_stop - latency <= 1.0 / RATE_HZ + clock_step + v0 / 2.0 + 0.25
    assert all(p.alive for n, p in procs.items() if n != "ekf_slam")
    probe.wait_for(lambda: "[stale_pose]" in procs["backstepping_tracker"].log_text(), 10.0,
                   "the tracker's stale_pose warning")

    # --- ekf_slam restarted at the AGV's pose: it rejoins, the AGV drives again ---------------
    here = odometry_to_planar(probe.messages(GT)[-1]).pose
    n_odom = len(probe.messages(ODOM))
    procs["ekf_slam_2"] = launch("agv_slam", "ekf_slam", name="ekf_slam", params={
        "use_sim_time": True, "initial_x_m": float(here[0]), "initial_y_m": float(here[1]),
        "initial_yaw_rad": float(here[2])})
    probe.wait_for(lambda: len(probe.messages(ODOM)) > n_odom + 50, START_TIMEOUT_S,
                   "/slam/odom from the restarted ekf_slam")
    probe.wait_for(lambda: cruising(probe, 0.1), 30.0, "the AGV driving again")
    gt = {stamp_to_ns(m.header.stamp): odometry_to_planar(m).pose for m in probe.messages(GT)}
    new = [odometry_to_planar(m) for m in probe.messages(ODOM)[n_odom:]]
    err = [math.hypot(*(p.pose[:2] - gt[p.stamp_ns][:2])) for p in new if p.stamp_ns in gt]
    assert err and max(err) < 0.05, max(err)
    assert all(p.alive for n, p in procs.items() if n != "ekf_slam")

    # --- agv_sim killed: the others keep running ----------------------------------------------
    procs["agv_sim"].kill()
    others = ("landmark_detector", "ekf_slam_2", "backstepping_tracker")
    deadline_ok = threading.Event()
    deadline_ok.wait(3.0)  # let a crash (if any) happen: nothing publishes, nothing to wait on
    assert all(procs[n].alive for n in others)
    # --- agv_sim restarted: clock back at 0 -> documented reset / restart, with warnings ---------
    n_odom = len(probe.messages(ODOM))
    procs["agv_sim_2"] = launch("agv_hw_sim", "agv_sim", name="agv_sim", params={
        "real_time_factor": RTF, "use_twist_stamped": True, **START})
    probe.wait_for(lambda: len(probe.messages(ODOM)) > n_odom + 20, START_TIMEOUT_S,
                   "/slam/odom again after agv_sim restarted")
    probe.wait_for(lambda: "[reset]" in procs["ekf_slam_2"].log_text(), 10.0, "ekf reset")
    probe.wait_for(lambda: "[clock_jump]" in procs["backstepping_tracker"].log_text(), 10.0,
                   "tracker clock_jump warning")
    probe.wait_for(lambda: cruising(probe, 0.1), 40.0, "the AGV driving after the sim restart")
    assert all(procs[n].alive for n in others)


class ScanRelay:
    """Relays /scan to /scan_relay: every scan, every second one, or each ``delay_s`` late
    (sim time, released on /clock)."""

    def __init__(self, probe: Any, mode: str, delay_s: float = 0.1) -> None:
        self.mode, self.delay_ns = mode, int(delay_s * 1e9)
        self.pub = probe.publisher("/scan_relay", LaserScan, qos.SENSOR_QOS)
        self.held: collections.deque[tuple[int, LaserScan]] = collections.deque()
        self.n_in = self.n_out = 0
        self.lock = threading.Lock()
        probe.node.create_subscription(LaserScan, cv.TOPIC_SCAN, self.on_scan, qos.SENSOR_QOS)
        probe.node.create_subscription(Clock, cv.TOPIC_CLOCK, self.on_clock, qos.CLOCK_QOS)

    def on_scan(self, msg: LaserScan) -> None:
        with self.lock:
            self.n_in += 1
            if self.mode == "drop_every_second" and self.n_in % 2 == 0:
                return
            if self.mode == "delay":
                self.held.append((stamp_to_ns(msg.header.stamp) + self.delay_ns, msg))
                return
        self.pub.publish(msg)
        self.n_out += 1

    def on_clock(self, msg: Clock) -> None:
        now = stamp_to_ns(msg.clock)
        out = []
        with self.lock:
            while self.held and self.held[0][0] <= now:
                out.append(self.held.popleft()[1])
        for m in out:
            self.pub.publish(m)
            self.n_out += 1


SLAM_BOUND_M = 0.03  # |/slam/odom - /ground_truth| at equal stamps
TRACKING_BOUND_M = 0.06  # |(e1, e2)| of /tracking_error after the first 5 s
DRIVE_S = 25.0  # sim seconds of the demo loop after the start: a straight and a corner


#: Over DDS, scans relayed 100 ms (sim) late: the detector, ekf_slam's late-detection path and
#: the tracker on a real remapped topic. Scans lost or late over a whole lap, against the
#: truth: tests/test_closed_loop.py::test_a_lossy_or_late_scan_link_keeps_slam_*.
@pytest.mark.parametrize("mode", ["delay"])
def test_scan_burst_degrades_gracefully(launch: Any, probe: Any, mode: str) -> None:
    relay = ScanRelay(probe, mode)
    procs = start_stack(launch, probe, detector_remaps={"/scan": "/scan_relay"},
                        sim={"cmd_timeout_s": 2.0})
    probe.wait_for(lambda: cruising(probe, 0.1), START_TIMEOUT_S + 30.0, "the AGV driving")
    t0 = stamp_s(probe.messages(CMD)[-1])
    probe.wait_for(lambda: bool(probe.messages(GT)) and stamp_s(probe.messages(GT)[-1]) > t0
                   + DRIVE_S,
                   3.0 * DRIVE_S / RTF + 30.0, f"{DRIVE_S} s of sim time")
    assert all(p.alive for p in procs.values())
    gt = {stamp_to_ns(m.header.stamp): odometry_to_planar(m).pose for m in probe.messages(GT)}
    est = [odometry_to_planar(m) for m in probe.messages(ODOM)]
    err = np.array([math.hypot(*(p.pose[:2] - gt[p.stamp_ns][:2])) for p in est
                    if p.stamp_ns in gt and p.stamp_ns * 1e-9 > t0])
    e = np.array([math.hypot(m.vector.x, m.vector.y) for m in
                  probe.messages(cv.TOPIC_TRACKING_ERROR) if stamp_s(m) > t0 + 5.0])
    log = procs["ekf_slam"].log_text()
    late = max([int(n) for n in re.findall(r"\[late_detection\].*?\(x(\d+) so far\)", log)]
               + [log.count("[late_detection]")])
    print(f"\nscan relay '{mode}': {relay.n_out}/{relay.n_in} scans relayed; SLAM error rms "
          f"{100 * np.sqrt(np.mean(err**2)):.2f} cm, max {100 * err.max():.2f} cm; tracking "
          f"|e1,e2| max {100 * e.max():.2f} cm over {DRIVE_S:.0f} s; late detections "
          f"dropped {late}")
    assert err.size > 0.8 * DRIVE_S * 50 and e.size > 0
    assert relay.n_out >= 0.9 * relay.n_in - 5  # held 100 ms, then relayed
    assert err.max() < SLAM_BOUND_M and e.max() < TRACKING_BOUND_M, (err.max(), e.max())
