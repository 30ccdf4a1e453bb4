"""~/reset (std_srvs/Trigger) of ekf_slam and backstepping_tracker on a live stack."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseArray
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from std_srvs.srv import Trigger

from agv_msgs_py import conventions as cv
from agv_msgs_py.conversions import diagnostic_values, odometry_to_planar

pytestmark = pytest.mark.integration

STACK_YAML = Path(__file__).resolve().parents[1] / "bringup" / "stack.yaml"
START_TIMEOUT_S = 60.0
INITIAL = np.array([0.0, -3.0, 0.0])  # stack.yaml's initial_* = the demo loop's start


def reset_client(probe: Any, node: str) -> Any:
    """A client of /<node>/reset whose service is discovered (DDS discovery of a service
    can take seconds of wall time on a loaded machine: wait for it before the moment the
    call must happen)."""
    client = probe.node.create_client(Trigger, f"/{node}/reset")
    assert client.wait_for_service(timeout_sec=START_TIMEOUT_S), node
    return client


def call_reset(probe: Any, node: str, client: Any = None) -> tuple[Any, float]:
    """Call /<node>/reset (through ``client`` if given); (response, monotonic time of the
    call: what comes after it in the probe may be the reset's doing)."""
    if client is None:
        client = reset_client(probe, node)
    t_call = time.monotonic()
    fut = client.call_async(Trigger.Request())
    probe.wait_for(fut.done, 10.0, f"{node} reset response")
    return fut.result(), t_call


def after(probe: Any, topic: str, t: float) -> list[Any]:
    return [r.msg for r in probe.received(topic) if r.t_recv > t]


def test_ekf_reset_empties_the_map_and_restarts_at_the_initial_pose(launch: Any,
                                                                    probe: Any) -> None:
    for topic, typ in ((cv.TOPIC_GROUND_TRUTH, Odometry), (cv.TOPIC_SLAM_ODOM, Odometry),
                       (cv.TOPIC_SLAM_LANDMARKS, PoseArray),
                       (cv.TOPIC_SLAM_STATUS, DiagnosticStatus)):
        probe.watch(topic, typ)
    for pkg, exe in (("agv_hw_sim", "agv_sim"), ("agv_slam", "landmark_detector"),
                     ("agv_slam", "ekf_slam"), ("agv_control", "backstepping_tracker")):
        launch(pkg, exe, name=exe, params_file=STACK_YAML)

    def truth() -> np.ndarray:
        return odometry_to_planar(probe.messages(cv.TOPIC_GROUND_TRUTH)[-1]).pose

    def n_landmarks() -> int:
        lms = probe.messages(cv.TOPIC_SLAM_LANDMARKS)
        return len(lms[-1].poses) if lms else 0

    probe.wait_for(lambda: bool(probe.messages(cv.TOPIC_GROUND_TRUTH)) and truth()[0] > 1.0
                   and n_landmarks() >= 4, START_TIMEOUT_S, "1 m driven on a mapped hall")
    n_before, here = n_landmarks(), truth()
    res, t_res = call_reset(probe, "ekf_slam")
    # the filter's count may be ahead of the last map the probe received
    assert res.success and "landmarks cleared" in res.message, res.message
    assert int(res.message.split()[2]) >= n_before, res.message
    probe.wait_for(lambda: any(len(m.poses) == 0 for m in
                               after(probe, cv.TOPIC_SLAM_LANDMARKS, t_res)),
                   10.0, "an empty /slam/landmarks after the reset")
    # the odometry received since the call: the estimates before the reset (near the AGV;
    # as many as a loaded machine had queued), then the restarted ones (from the initial pose)
    def since_reset() -> list[np.ndarray]:
        return [odometry_to_planar(m).pose for m in after(probe, cv.TOPIC_SLAM_ODOM, t_res)]

    def restart_index() -> int | None:
        near = [i for i, p in enumerate(since_reset())
                if math.hypot(*(p[:2] - INITIAL[:2])) < 0.5]
        return near[0] if near else None

    probe.wait_for(lambda: restart_index() is not None, 10.0,
                   "a /slam/odom at the initial pose after the reset")
    k = restart_index()
    assert k is not None
    probe.wait_for(lambda: len(since_reset()) >= k + 50, 10.0,
                   "50 /slam/odom after the restart")
    poses = since_reset()
    first = poses[k]
    probe.wait_for(lambda: any(diagnostic_values(m).get("resets") == "1"
                               for m in after(probe, cv.TOPIC_SLAM_STATUS, t_res)),
                   10.0, "/slam/status counting the reset")
    print(f"\nreset with {n_before} landmarks, AGV at {np.round(here, 3)}: first estimate "
          f"after it {np.round(first, 4)} (initial {INITIAL}); {res.message}")
    # the estimate restarted at the initial pose (plus at most a few joint states of motion),
    # not where the AGV stands
    assert math.hypot(*(first[:2] - INITIAL[:2])) < 0.05 and abs(first[2] - INITIAL[2]) < 0.05
    assert math.hypot(*(here[:2] - INITIAL[:2])) > 1.0
    assert all(math.hypot(*(p[:2] - here[:2])) < 0.5 for p in poses[:k])  # before: the AGV's
    assert all(math.hypot(*(p[:2] - INITIAL[:2])) < 0.5 for p in poses[k:])  # after: restarted


def test_tracker_reset_restarts_the_trajectory(launch: Any, probe: Any) -> None:
    """Near the start the trajectory restarts from 0 s; mid-loop the start check (the AGV
    more than max_rejoin_offset_m from the trajectory's start) stops the AGV, which then
    re-joins at the nearest trajectory point: a reset never drives the AGV to the start."""
    probe.watch(cv.TOPIC_TRACKER_STATUS, DiagnosticStatus)
    probe.watch(cv.TOPIC_REFERENCE_PATH, PathMsg)
    probe.watch(cv.TOPIC_GROUND_TRUTH, Odometry)
    launch("agv_hw_sim", "agv_sim", name="agv_sim", params_file=STACK_YAML)
    tracker = launch("agv_control", "backstepping_tracker", name="backstepping_tracker",
                     params_file=STACK_YAML,
                     params={"backstepping_tracker:pose_topic": cv.TOPIC_GROUND_TRUTH,
                             # the probe sees the whole start (DDS discovery takes ~1 s)
                             "backstepping_tracker:start_delay_s": 2.0,
                             # "near the start" up to 1 m: a loaded machine delivers the
                             # reset at 2.8-3.0 s of trajectory, past the default 0.5 m;
                             # mid-loop is ~2.5 m
                             "backstepping_tracker:max_rejoin_offset_m": 1.0})
    # discovered before the AGV starts (a service's discovery can take seconds)
    reset = reset_client(probe, "backstepping_tracker")

    def status(msgs: list[Any]) -> list[tuple[str, float]]:
        return [(diagnostic_values(m)["status"], float(diagnostic_values(m)["trajectory_time_s"]),
                 diagnostic_values(m)["cause"]) for m in msgs]

    def tracking_beyond(t_min: float, since: float = 0.0) -> bool:
        return any(st == "tracking" and tau > t_min
                   for st, tau, _ in status(after(probe, cv.TOPIC_TRACKER_STATUS, since)))

    def driven_m() -> float:  # from the first true pose the probe received [m]
        gt = probe.messages(cv.TOPIC_GROUND_TRUTH)
        if not gt:
            return 0.0
        first, last = odometry_to_planar(gt[0]).pose, odometry_to_planar(gt[-1]).pose
        return float(np.hypot(*(last[:2] - first[:2])))

    # --- near the start (a few cm driven): back to trajectory time 0, no stop -----------------
    # (/ground_truth at 50 Hz, not the 1 Hz /tracker/status: the reset follows the start)
    probe.wait_for(lambda: driven_m() > 0.02, START_TIMEOUT_S, "the AGV starting to drive")
    n_paths = len(probe.messages(cv.TOPIC_REFERENCE_PATH))
    res, t_res = call_reset(probe, "backstepping_tracker", reset)
    assert res.success and "trajectory restarted" in res.message, res.message
    # A status published just before the reset may reach the probe after its response (two
    # DDS channels, no order between them; seen under load: tau 2.72 s received 0.14 s after
    # the response), so wait for the restarted trajectory's status, then for tracking on.
    def restarted_at() -> float | None:
        return next((r.t_recv for r in probe.received(cv.TOPIC_TRACKER_STATUS)
                     if r.t_recv > t_res and status([r.msg])[0][1] < 0.5), None)

    probe.wait_for(lambda: restarted_at() is not None, 20.0,
                   "a /tracker/status of the restarted trajectory (< 0.5 s)")
    t_restarted = restarted_at()
    assert t_restarted is not None
    probe.wait_for(lambda: tracking_beyond(1.0, t_restarted), 20.0, "tracking again past 1 s")
    near = status(after(probe, cv.TOPIC_TRACKER_STATUS, t_res))
    probe.wait_for(lambda: len(probe.messages(cv.TOPIC_REFERENCE_PATH)) > n_paths, 10.0,
                   "/reference_path published again")
    assert min(tau for _, tau, _ in near) < 0.5 and all(st != "fault" for st, _, _ in near), (
        near, [(round(r.t_recv - t_res, 2), status([r.msg]))
               for r in probe.received(cv.TOPIC_TRACKER_STATUS)])

    # --- mid-loop (about 2 m driven): the start check stops it, it re-joins where it is ------
    probe.wait_for(lambda: tracking_beyond(6.0, t_res), START_TIMEOUT_S, "6 s into it")
    here = odometry_to_planar(probe.messages(cv.TOPIC_GROUND_TRUTH)[-1]).pose
    res2, t_res2 = call_reset(probe, "backstepping_tracker", reset)
    assert res2.success
    probe.wait_for(lambda: tracking_beyond(4.0, t_res2), 30.0, "re-joined past 4 s")
    mid = status(after(probe, cv.TOPIC_TRACKER_STATUS, t_res2))
    faults = [m for m in after(probe, cv.TOPIC_TRACKER_STATUS, t_res2)
              if diagnostic_values(m)["cause"] == "off_path"]
    print(f"\ntracker reset near the start: {res.message}, then {near[:3]}; mid-loop at "
          f"{np.round(here, 2)}: {res2.message}, then {mid[:4]}")
    assert faults, mid
    assert tracker.alive


