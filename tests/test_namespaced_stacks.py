"""Two AGV stacks side by side in one ROS domain: namespaces /agv1 and /agv2, frame prefixes
agv1/ and agv2/, each on its own trajectory, one TF tree, one /clock (agv1's simulator; agv2's
follows it)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import LaserScan

from agv_control.trajectories import trajectory_from_parameters
from agv_msgs_py import conventions as cv
from agv_msgs_py.conversions import odometry_to_planar, pose_to_pose2d, stamp_to_ns
from bringup import supervisor as sv

pytestmark = [pytest.mark.integration, pytest.mark.slow]

tf2_msgs = pytest.importorskip("tf2_msgs.msg")

START_TIMEOUT_S = 60.0
RATE = 1.0  # agv1's simulator sets the pace for both (8 nodes on 2 cores)
RUN_S = 8.0  # sim seconds of tracking checked
SETTLE_S = 5.0  # the first seconds of the trajectory are left out, as the demo's metrics do
FIGURE_EIGHT = {"trajectory": "figure_eight", "length_m": 6.0, "width_m": 3.0}
ROBOTS = {"agv1": {}, "agv2": FIGURE_EIGHT}
NODES = ("agv_sim", "landmark_detector", "ekf_slam", "backstepping_tracker")


def robot_specs(trajectory: dict[str, Any]) -> list[sv.NodeSpec]:
    """The stack without the recorder, started where its trajectory starts."""
    stack = sv.load_stack(sv.DEFAULT_PARAMS_FILE)
    tracker = {**stack["backstepping_tracker"], **trajectory}
    start = trajectory_from_parameters(tracker).start_pose()
    initial = {"initial_x_m": float(start[0]), "initial_y_m": float(start[1]),
               "initial_yaw_rad": float(start[2])}
    extra = {"agv_sim": {**initial, "real_time_factor": RATE}, "ekf_slam": initial,
             "backstepping_tracker": dict(trajectory)}
    return [sv.NodeSpec(s.name, s.package, s.executable, s.publishes,
                        {**s.params, **extra.get(s.name, {})}) for s in sv.default_stack()
            if s.name in NODES]


def test_two_namespaced_stacks_track_their_own_trajectories_in_one_graph(
        ros_domain: int, probe: Any, tmp_path: Path) -> None:
    topics = {"ground_truth": Odometry, "reference_pose": PoseStamped, "cmd_vel": TwistStamped,
              "tracking_error": Vector3Stamped, "slam/odom": Odometry, "scan": LaserScan}
    for ns in ROBOTS:
        for name, typ in topics.items():
            probe.watch(f"/{ns}/{name}", typ)
    probe.watch(cv.TOPIC_TF, tf2_msgs.TFMessage)
    probe.watch(cv.TOPIC_TF_STATIC, tf2_msgs.TFMessage)
    probe.watch(cv.TOPIC_DIAGNOSTICS, DiagnosticArray)

    sups = {ns: sv.Supervisor(robot_specs(traj), domain_id=ros_domain,
                              log_dir=tmp_path / ns, namespace=f"/{ns}",
                              shared_params={"robot.frame_prefix": f"{ns}/"},
                              follow_clock=(ns != "agv1"), start_timeout_s=START_TIMEOUT_S)
            for ns, traj in ROBOTS.items()}
    with sups["agv1"] as s1, sups["agv2"] as s2:
        s1.start()
        s2.start()

        def tracked(ns: str) -> float:
            refs = probe.messages(f"/{ns}/reference_pose")
            return (stamp_to_ns(refs[-1].header.stamp) - stamp_to_ns(refs[0].header.stamp)) \
                * 1e-9 if len(refs) > 1 else 0.0

        s2.wait_until(lambda: all(tracked(ns) > SETTLE_S + RUN_S for ns in ROBOTS),
                      (SETTLE_S + RUN_S) / RATE + 60.0, "both AGVs tracking")
        clock_publishers = probe.node.count_publishers(cv.TOPIC_CLOCK)
        fqns = s1.probe.node_fqns() if s1.probe else set()
        s2.stop()
        s1.stop()
        unclean = s1.unclean_stops() + s2.unclean_stops()

    report = []
    paths = {}
    for ns, traj in ROBOTS.items():
        tracker = {**sv.load_stack(sv.DEFAULT_PARAMS_FILE)["backstepping_tracker"], **traj}
        path = trajectory_from_parameters(tracker).sample_path(0.01)[:, :2]
        refs = probe.messages(f"/{ns}/reference_pose")
        t0 = stamp_to_ns(refs[0].header.stamp) * 1e-9
        late = [m for m in probe.messages(f"/{ns}/ground_truth")
                if stamp_to_ns(m.header.stamp) * 1e-9 > t0 + SETTLE_S]
        truth = np.array([odometry_to_planar(m).pose[:2] for m in late])
        # the true path lies on this robot's own trajectory (and not on the other's)
        off_own = np.min(np.linalg.norm(truth[:, None] - path[None], axis=2), axis=1)
        paths[ns] = truth
        err = np.array([math.hypot(m.vector.x, m.vector.y)
                        for m in probe.messages(f"/{ns}/tracking_error")
                        if stamp_to_ns(m.header.stamp) * 1e-9 > t0 + SETTLE_S] or [math.inf])
        cmds = probe.messages(f"/{ns}/cmd_vel")
        odom, scan = probe.messages(f"/{ns}/slam/odom")[-1], probe.messages(f"/{ns}/scan")[-1]
        report.append(f"{ns}: {len(truth)} true poses, max {1e3 * off_own.max():.1f} mm off its "
                      f"trajectory, tracking |e| median {1e3 * np.median(err):.1f} / max {1e3 * err.max():.1f} mm, {len(cmds)} "
                      f"commands (frame {cmds[-1].header.frame_id}), odom {odom.header.frame_id}"
                      f" -> {odom.child_frame_id}, scan in {scan.header.frame_id}, ref at "
                      f"{np.round(pose_to_pose2d(refs[-1].pose), 2)}")
        # 50 Hz nominal; a clock follower on a loaded machine skips time (fewer poses)
        assert len(truth) > 10 * RUN_S and off_own.max() < 0.03, report[-1]
        # the tracker's own error (SLAM pose propagated to the command time vs reference) grows
        # when a loaded machine delays poses (measured median 2-3 mm idle, 26 mm at load 17);
        # the true path above is the independent check
        assert err.size > 5 * RUN_S and float(np.median(err)) < 0.05, report[-1]
        # driving (0.5 m/s cruise; an overloaded machine slows the loop: [overload])
        assert max(abs(c.twist.linear.x) for c in cmds) > 0.1
        assert {c.header.frame_id for c in cmds} == {f"{ns}/base_link"}
        assert (odom.header.frame_id, odom.child_frame_id) == ("map", f"{ns}/base_link")
        assert scan.header.frame_id == f"{ns}/laser"
    # the two robots drove different paths in the one shared map frame
    gap = np.min(np.linalg.norm(paths["agv1"][:, None] - paths["agv2"][None], axis=2))
    edges = {(t.header.frame_id, t.child_frame_id) for m in probe.messages(cv.TOPIC_TF)
             for t in m.transforms}
    static = {(t.header.frame_id, t.child_frame_id) for m in probe.messages(cv.TOPIC_TF_STATIC)
              for t in m.transforms}
    hw = {st.hardware_id for m in probe.messages(cv.TOPIC_DIAGNOSTICS) for st in m.status}
    print("\n" + "\n".join(report) + f"\nclosest approach of the two true paths {gap:.2f} m; "
          f"/tf edges {sorted(edges)}; /tf_static {sorted(static)}; diagnostics hardware_id "
          f"{sorted(hw)}; /clock publishers {clock_publishers}")
    assert gap > 0.5
    for ns in ROBOTS:
        assert {("map", f"{ns}/odom"), (f"{ns}/odom", f"{ns}/base_link")} <= edges
        assert (f"{ns}/base_link", f"{ns}/laser") in static
        assert {f"/{ns}/{n}" for n in NODES} <= fqns
    assert hw == set(ROBOTS)
    assert clock_publishers == 1  # one clock source: agv1's simulator
    assert unclean == []
