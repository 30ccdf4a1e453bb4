"""The demo stack survives an ekf_slam kill and picks up a restarted one.

Design notes: ``docs/design.md`` (tests/test_stack_restart.py).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from geometry_msgs.msg import PoseArray, PoseStamped, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry

from agv_msgs_py import conventions as cv
from agv_msgs_py.conversions import (
    landmark_array_to_points,
    odometry_to_planar,
    pose_to_pose2d,
    stamp_to_ns,
)
from agv_msgs_py.geometry import compose, transform_points
from bringup import demo
from bringup import metrics as mt
from bringup import supervisor as sv

REPO_ROOT = Path(__file__).resolve().parents[1]

pytestmark = [pytest.mark.integration, pytest.mark.slow]

#: 1.5x, the demo's rate (2.5x needs ~1.6 of the 2 cores: on a loaded machine the probe
#: then sees the AGV cruising late, and the kill comes later on the straight).
RATE = 1.5
START_TIMEOUT_S = 60.0
GT, ODOM, REF, CMD = (cv.TOPIC_GROUND_TRUTH, cv.TOPIC_SLAM_ODOM, cv.TOPIC_REFERENCE_POSE,
                      cv.TOPIC_CMD_VEL)
#: Sim seconds a loaded machine may add to the tracker's reaction: the sim's clock runs on
#: while the tracker process waits for a core (100 ms of wall time at 2.5x). On an idle
#: machine the reaction is within pose_timeout + one control period + one clock step
#: (measured 510 ms for 545 ms), the bound tests/test_reliability_faults.py asserts
#: (there with ros_harness.SCHEDULING_SLACK_WALL_S).
SCHEDULING_SLACK_S = 0.1 * RATE
RESUMED_S = 15.0  # sim seconds of tracking after the restart
SETTLED_S = 10.0  # ... of which the last 5 s must be back on the reference


def stamp_s(msg: Any) -> float:
    return stamp_to_ns(msg.header.stamp) * 1e-9


def inverse(pose: np.ndarray) -> np.ndarray:
    """(x, y, θ)⁻¹: the parent frame's pose seen from ``pose``."""
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    return np.array([-c * x - s * y, s * x - c * y, -th])


def test_ekf_slam_killed_the_tracker_brakes_and_a_restarted_one_is_picked_up(
        ros_domain: int, probe: Any, tmp_path: Path) -> None:
    args = demo.parse_args(["--rate", str(RATE), "--output", str(tmp_path),
                            "--domain-id", str(ros_domain), "--no-live-view"])
    stack = sv.load_stack(sv.DEFAULT_PARAMS_FILE)
    plan = demo.make_plan(args, stack)
    # The restarted ekf_slam anchors a new map at the initial pose, the trajectory's start,
    # while the tracker's reference is paused ~5 s into it: the re-join window reaches 2 s
    # back (RESYNC_BACK_S), whose point lies 0.5-0.8 m from the start when the kill comes as
    # the AGV reaches cruise speed, farther when the probe sees that late (on a loaded
    # machine at 2.5x, beyond 1.5 m). The off-path limit is widened to the whole first straight (x_kill < 4 m
    # is asserted) so the test checks the pickup, not where on it the kill happened.
    specs = [dataclasses.replace(s, params={**s.params, "max_rejoin_offset_m": 4.0})
             if s.name == "backstepping_tracker" else s
             for s in plan.specs if s.name != "record"]
    ekf_spec = next(s for s in specs if s.name == "ekf_slam")
    tracker = stack["backstepping_tracker"]
    pose_timeout_s, period_s = float(tracker["pose_timeout_s"]), 1.0 / float(tracker["rate_hz"])
    clock_step_s = 0.01 * RATE  # agv_sim advances /clock in 10 ms wall ticks
    initial = np.array([ekf_spec.params[k] for k in ("initial_x_m", "initial_y_m",
                                                     "initial_yaw_rad")], dtype=float)
    for topic, typ in ((GT, Odometry), (ODOM, Odometry), (REF, PoseStamped), (CMD, TwistStamped),
                       (cv.TOPIC_SLAM_LANDMARKS, PoseArray),
                       (cv.TOPIC_TRACKING_ERROR, Vector3Stamped)):
        probe.watch(topic, typ)

    def speed() -> float:
        gt = probe.messages(GT)
        return gt[-1].twist.twist.linear.x if gt else 0.0

    with sv.Supervisor(specs, domain_id=ros_domain, log_dir=tmp_path / "logs",
                       start_timeout_s=START_TIMEOUT_S) as sup:
        sup.start()
        sup.wait_until(lambda: speed() > 0.45, START_TIMEOUT_S, "the AGV cruising on /slam/odom")
        x_kill = odometry_to_planar(probe.messages(GT)[-1]).pose[0]
        assert x_kill < 4.0, "not on the first straight any more"

        # --- kill ekf_slam ------------------------------------------------------------------
        n_ref, n_cmd = len(probe.messages(REF)), len(probe.messages(CMD))
        sup.processes["ekf_slam"].proc.kill()
        with pytest.raises(sv.NodeDied, match="node 'ekf_slam' died"):
            sup.wait_until(lambda: False, 10.0, "ekf_slam's death")

        def paused() -> list[Any]:  # references that did not advance over a clock step
            refs = probe.messages(REF)[n_ref - 1:]
            return [b for a, b in zip(refs, refs[1:], strict=False) if stamp_s(b) > stamp_s(a)
                    and np.array_equal(pose_to_pose2d(a.pose), pose_to_pose2d(b.pose))]

        sup.wait_until(lambda: bool(paused()), 10.0, "the tracker's reference pausing")
        t_last_pose = max(stamp_s(m) for m in probe.messages(ODOM))
        latency = stamp_s(paused()[0]) - t_last_pose
        sup.wait_until(lambda: any(c.twist.linear.x == 0.0 and c.twist.angular.z == 0.0
                                   for c in probe.messages(CMD)[n_cmd:]), 10.0, "zero /cmd_vel")
        v0 = max(m.twist.twist.linear.x for m in probe.messages(GT)[-60:])

        def standing() -> list[float]:
            return [stamp_s(m) for m in probe.messages(GT) if stamp_s(m) > t_last_pose
                    and abs(m.twist.twist.linear.x) < 1e-3 and abs(m.twist.twist.angular.z) < 1e-3]

        sup.wait_until(lambda: bool(standing()), 10.0, "the AGV standing still")
        t_stop = standing()[0] - t_last_pose
        # the stack keeps running without SLAM: 2 s of sim time, the AGV stays put
        sup.wait_until(lambda: stamp_s(probe.messages(GT)[-1]) > t_last_pose + t_stop + 2.0,
                       20.0, "sim time going on without ekf_slam")
        assert all(p.alive for n, p in sup.processes.items() if n != "ekf_slam")
        still = [m for m in probe.messages(GT) if stamp_s(m) > t_last_pose + t_stop]
        assert max(abs(m.twist.twist.linear.x) for m in still) < 1e-3
        ref_now = pose_to_pose2d(probe.messages(REF)[-1].pose)
        assert np.array_equal(ref_now, pose_to_pose2d(paused()[0].pose))  # still paused

        # --- restart it with its stack parameters ---------------------------------------------
        t_restart = stamp_s(probe.messages(GT)[-1])
        here = odometry_to_planar(probe.messages(GT)[-1]).pose  # where the AGV stands
        sup.restart("ekf_slam")  # the supervisor watches the new process from now on

        def new_odom() -> list[Any]:
            return [m for m in probe.messages(ODOM) if stamp_s(m) > t_restart]

        sup.wait_until(lambda: bool(new_odom()), START_TIMEOUT_S, "/slam/odom of the new ekf_slam")
        t_new = stamp_s(new_odom()[0])
        sup.wait_until(lambda: stamp_s(probe.messages(GT)[-1]) > t_new + RESUMED_S,
                       RESUMED_S / RATE + 60.0, f"{RESUMED_S:g} s of sim time after the restart")
        logs = {n: p.log_tail(12) for n, p in sup.processes.items()}
        sup.stop()
        assert sup.unclean_stops() == []

    gt = {stamp_to_ns(m.header.stamp): odometry_to_planar(m).pose for m in probe.messages(GT)}
    # The new ekf_slam starts while the AGV stands at ``here``: the tracker cannot move it
    # before the first new /slam/odom. The probe may see that first estimate late (its
    # subscription matches the new publisher after DDS discovery, ~1-2 s of wall time on a
    # loaded machine, while the tracker may already drive), so the fresh start is checked
    # through the frame it implies: every new estimate is T applied to the truth.
    first_new = odometry_to_planar(new_odom()[0])
    world_in_new_map = compose(initial, inverse(here))  # T: world -> new map frame
    new = [odometry_to_planar(m) for m in new_odom()]
    err = np.array([np.hypot(*(o.pose[:2] - compose(world_in_new_map, gt[o.stamp_ns])[:2]))
                    for o in new if o.stamp_ns in gt])
    lms = [m for m in probe.messages(cv.TOPIC_SLAM_LANDMARKS) if stamp_s(m) > t_restart]
    from agv_hw_sim.world import default_world

    rods_new = transform_points(world_in_new_map, np.asarray(default_world().rod_positions))
    lm = landmark_array_to_points(lms[-1]) if lms else np.zeros((0, 2))
    lm_err = np.min(np.linalg.norm(lm[:, None] - rods_new[None], axis=2), axis=1)
    # tracking in the new frame: the true pose moved by T vs the reference, last 5 s
    t_gt = np.array(sorted(gt)) * 1e-9
    poses_gt = np.array([gt[k] for k in sorted(gt)])
    late = [m for m in probe.messages(REF) if stamp_s(m) > t_new + SETTLED_S]
    truth_at_ref = mt.interpolate_poses([stamp_s(m) for m in late], t_gt, poses_gt)
    track = np.array([np.hypot(*(pose_to_pose2d(m.pose)[:2]
                                 - compose(world_in_new_map, p)[:2]))
                      for m, p in zip(late, truth_at_ref, strict=True) if np.all(np.isfinite(p))])
    resumed = [m for m in probe.messages(REF) if stamp_s(m) > t_new]
    moved = np.hypot(*(resumed[-1].pose.position.x - resumed[0].pose.position.x,
                       resumed[-1].pose.position.y - resumed[0].pose.position.y))
    print(f"\nekf_slam killed at x = {x_kill:.2f} m: reference paused {1e3 * latency:.0f} ms "
          f"(sim) after the last /slam/odom (bound {1e3 * (pose_timeout_s + period_s):.0f} ms "
          f"+ clock step {1e3 * clock_step_s:.0f} ms); AGV at {v0:.2f} m/s stood still after "
          f"{t_stop:.2f} s\nrestarted at true pose {np.round(here, 3)} (initial {initial}); first "
          f"estimate received {np.round(first_new.pose, 4)} at sim "
          f"{first_new.stamp_ns * 1e-9 - t_restart:.2f} s after the restart: new map = world moved by "
          f"{np.round(world_in_new_map, 3)}; |new odom - T(truth)| max {1e3 * err.max():.1f} mm;"
          f" {len(lm)} new landmarks, max {1e3 * (lm_err.max() if lm.size else math.nan):.1f} "
          f"mm from T(rods); reference moved {moved:.2f} m; tracking in the new frame, last "
          f"{RESUMED_S - SETTLED_S:g} s: max {1e3 * track.max():.1f} mm\n"
          + "\n".join(f"--- {n}\n{t}" for n, t in logs.items() if n != "agv_sim"))

    # braking
    assert pose_timeout_s < latency <= (pose_timeout_s + period_s + clock_step_s
                                        + SCHEDULING_SLACK_S)
    # ... then the drive's 2 m/s^2 wheel-rim deceleration limit plus its 50 ms lag
    assert t_stop <= latency + v0 / 2.0 + 0.25
    # fresh start at the initial-pose parameters, far from where the AGV really is:
    # estimates received while it still stood there are the initial pose itself
    assert np.hypot(*(here[:2] - initial[:2])) > 0.5
    at_rest = [o for o in new if o.stamp_ns in gt
               and np.hypot(*(gt[o.stamp_ns][:2] - here[:2])) < 1e-3]
    for o in at_rest:
        assert np.hypot(*(o.pose[:2] - initial[:2])) < 0.01 and abs(o.pose[2] - initial[2]) < 0.01
    # a consistent SLAM in the re-anchored map frame
    assert err.size > 20 * RESUMED_S and err.max() < 0.03
    near = lm_err < 0.3  # the new map's rods (not box corners taken for one)
    assert near.sum() >= 3 and lm_err[near].max() < 0.03
    # tracking resumed: the reference advanced, the AGV follows it in the new frame
    assert moved > 3.0, logs.get("backstepping_tracker")
    assert track.size > 100 and track.max() < 0.03
