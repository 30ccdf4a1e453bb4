"""Maps that last: a map made by slam_offline from bags/demo_loop.mcap, then the whole stack
over DDS with ekf_slam in localization mode on it (from the start pose, or relocalized from
the first scans), the map saved on shutdown; ~/save_map and /initialpose on a small stack."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from std_srvs.srv import Trigger

from agv_control.trajectories import trajectory_from_parameters
from agv_msgs_py import conventions as cv
from agv_msgs_py.conversions import (
    landmark_array_to_points,
    make_header,
    odometry_to_planar,
    stamp_to_ns,
)
from agv_msgs_py.geometry import yaw_to_quaternion
from agv_msgs_py.mcap_io import deserialize, read_messages
from agv_slam import offline
from agv_slam.map_file import load_map
from bringup import demo, report
from bringup import metrics as mt
from bringup import supervisor as sv

REPO_ROOT = Path(__file__).resolve().parents[1]
DEMO_BAG = REPO_ROOT / "bags" / "demo_loop.mcap"

pytestmark = [pytest.mark.integration, pytest.mark.slow]

RATE = 2.0
#: What the AGV drives on the saved map: the demo loop's first straight (6 m, ~15 s of sim
#: time), where the wiring shows; the whole lap localized on a saved map, from a known start
#: and relocalized: tests/test_closed_loop.py::test_localization_on_a_saved_map_*.
FIRST_STRAIGHT = {"trajectory": "line", "length_m": 6.0, "origin_y_m": -3.0}
START_TIMEOUT_S = 60.0
SLAM_MAX_M = 0.01  # the target: SLAM pose error vs /ground_truth
#: Wall seconds for the run (8 s at 2x), with room for stale-pose pauses on a busy machine.
RUN_TIMEOUT_S = 120.0


@pytest.fixture(scope="module")
def demo_map(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """slam_offline on the recorded demo lap, its final map saved (map frame = world)."""
    out = tmp_path_factory.mktemp("map")
    slam_cfg, det_cfg = offline.load_configs(str(sv.DEFAULT_PARAMS_FILE))
    slam_cfg = dataclasses.replace(
        slam_cfg, map=dataclasses.replace(slam_cfg.map, save_file=str(out / "demo_map.yaml")))
    offline.replay(str(DEMO_BAG), str(out / "offline.mcap"), slam_cfg, det_cfg)
    return out / "demo_map.yaml"


#: The pose unknown (initial σ wider than any hall), no prior: global relocalization from
#: the first scans, over DDS. The
#: lap from a known start pose on a saved map (and from an unknown one) is asserted in
#: process: tests/test_closed_loop.py::test_localization_on_a_saved_map_tracks_the_lap_*.
CASES: dict[str, dict[str, Any]] = {
    "relocalized": {"initial_sigma_xy_m": 1e3, "initial_sigma_yaw_rad": math.pi},
}


@pytest.mark.parametrize("case", list(CASES))
def test_localization_on_a_saved_map_relocalizes_and_tracks(case: str, demo_map: Path,
                                                          ros_domain: int,
                                                          tmp_path: Path) -> None:
    the_map = load_map(demo_map)
    saved = tmp_path / "saved_on_shutdown.yaml"
    args = demo.parse_args(["--rate", str(RATE), "--output", str(tmp_path),
                            "--domain-id", str(ros_domain), "--start-timeout",
                            str(START_TIMEOUT_S), "--timeout", str(RUN_TIMEOUT_S),
                            "--no-live-view"])
    stack = sv.load_stack(sv.DEFAULT_PARAMS_FILE)
    plan = demo.make_plan(args, stack)
    ekf = {"mode": "localization", "map.file": str(demo_map), "map.save_file": str(saved),
           **CASES[case]}
    traj = trajectory_from_parameters({**stack["backstepping_tracker"], **FIRST_STRAIGHT})
    assert np.allclose(traj.start_pose(), plan.start_pose)  # the initial poses stand
    extra = {"ekf_slam": ekf, "backstepping_tracker": FIRST_STRAIGHT}
    plan = dataclasses.replace(
        plan, duration_s=float(traj.duration_s),
        end_pose=tuple(float(v) for v in traj.sample(traj.duration_s).pose),
        specs=[dataclasses.replace(s, params={**s.params, **extra.get(s.name, {})})
               for s in plan.specs])
    try:
        wall_s = demo.run_stack(plan, args, sv.DEFAULT_PARAMS_FILE)
    finally:
        log = (tmp_path / "logs" / "ekf_slam.log")
        print("----- ekf_slam.log -----\n" + (log.read_text(errors="replace")
                                               if log.exists() else "(none)")[-3000:])
    run = report.load_run(plan.bag)
    err = mt.pose_errors_vs_truth(run.slam.t, run.slam.poses, run.ground_truth.t,
                                  run.ground_truth.poses)
    ok = np.isfinite(err.position_m)
    maps = [landmark_array_to_points(deserialize(bm))
            for bm in read_messages(plan.bag, [cv.TOPIC_SLAM_LANDMARKS])]
    track = mt.tracking_errors(run.reference.t, run.reference.poses, run.ground_truth.t,
                               run.ground_truth.poses)
    t_first = float(run.slam.t[0] - run.ground_truth.t[0])
    print(f"\n[{case}] {RATE:g}x, wall {wall_s:.1f} s; first /slam/odom {t_first:.2f} s (sim) "
          f"after the first /ground_truth; SLAM error over {int(ok.sum())} poses: rms "
          f"{1e3 * mt.rmse(err.position_m):.2f} mm, max {1e3 * mt.finite_max(err.position_m):.2f} "
          f"mm, yaw rms {np.degrees(mt.rmse(err.yaw_rad)):.3f} deg; tracking max "
          f"{1e2 * mt.finite_max(track.position_m):.2f} cm; {len(maps)} /slam/landmarks "
          f"messages, sizes {sorted({len(m) for m in maps})}")

    assert ok.sum() > 20 * plan.duration_s
    assert mt.finite_max(err.position_m) <= SLAM_MAX_M
    # the map is fixed: every published map is the loaded one, bit for bit
    assert maps and all(np.array_equal(m, the_map.landmarks) for m in maps)
    # saved on shutdown: the same map, with the pose where the AGV stopped
    back = load_map(saved)
    assert np.array_equal(back.landmarks, the_map.landmarks)
    assert np.array_equal(back.covariance, the_map.covariance)
    assert back.robot_pose is not None
    assert np.hypot(*(back.robot_pose[:2] - run.ground_truth.poses[-1, :2])) < SLAM_MAX_M
    if case == "relocalized":  # from the first scans, while the AGV waits standing
        found = re.search(r"relocalized at \(([-\d.]+), ([-\d.]+), ([-\d.]+)\).* (\d+) scans "
                          r"and ([\d.]+) s after", (tmp_path / "logs" / "ekf_slam.log").read_text())
        assert found, "no relocalization logged"
        print(f"relocalized after {found[4]} scans, {found[5]} s of sim time, at "
              f"({found[1]}, {found[2]}, {found[3]}); the AGV stood at {plan.start_pose}")
        assert float(found[5]) <= 5.0
        assert np.hypot(float(found[1]) - plan.start_pose[0],
                        float(found[2]) - plan.start_pose[1]) < SLAM_MAX_M
    # it drove to the end on that pose (tracking accuracy under load: test_stack_closed_loop)
    assert np.linalg.norm(run.reference.poses[-1, :2] - np.asarray(plan.end_pose[:2])) < 2e-3
    assert mt.finite_max(track.position_m) < 0.3


def test_initialpose_then_save_map_over_the_service(demo_map: Path, ros_domain: int,
                                                    probe: Any, tmp_path: Path) -> None:
    """agv_sim standing + ekf_slam localizing without a pose: nothing published until an
    /initialpose comes; then /slam/odom there, and ~/save_map writes the map with it."""
    out = tmp_path / "via_service.yaml"
    start = (2.0, -3.0, 0.0)
    specs = [s for s in sv.default_stack() if s.name in ("agv_sim", "ekf_slam")]
    over = {"agv_sim": {"initial_x_m": start[0], "initial_y_m": start[1],
                        "initial_yaw_rad": start[2], "real_time_factor": 1.0},
            "ekf_slam": {"mode": "localization", "map.file": str(demo_map),
                         "map.save_file": str(out), "initial_sigma_xy_m": 1e3,
                         "initial_sigma_yaw_rad": math.pi}}
    specs = [dataclasses.replace(s, params={**s.params, **over[s.name]}) for s in specs]
    probe.watch(cv.TOPIC_SLAM_ODOM, Odometry)
    probe.watch(cv.TOPIC_GROUND_TRUTH, Odometry)
    with sv.Supervisor(specs, domain_id=ros_domain, log_dir=tmp_path / "logs",
                       start_timeout_s=START_TIMEOUT_S) as sup:
        sup.start()
        probe.wait_for(lambda: len(probe.messages(cv.TOPIC_GROUND_TRUTH)) > 50, 30.0,
                       "/ground_truth flowing")
        assert probe.messages(cv.TOPIC_SLAM_ODOM) == []  # no detector: no relocalization
        pub = probe.publisher(cv.TOPIC_INITIAL_POSE, PoseWithCovarianceStamped)
        msg = PoseWithCovarianceStamped()
        msg.header = make_header(0, cv.FRAME_MAP)
        msg.pose.pose.position.x, msg.pose.pose.position.y = start[0], start[1]
        q = yaw_to_quaternion(start[2])
        o = msg.pose.pose.orientation
        o.x, o.y, o.z, o.w = q
        cov = np.zeros((6, 6))
        cov[0, 0] = cov[1, 1] = 1e-4
        cov[5, 5] = 1e-4
        msg.pose.covariance = cov.reshape(-1).tolist()

        def published() -> bool:
            pub.publish(msg)  # until the node has matched the publisher and taken it
            return bool(probe.messages(cv.TOPIC_SLAM_ODOM))

        probe.wait_for(published, 30.0, "/slam/odom after /initialpose")
        first = odometry_to_planar(probe.messages(cv.TOPIC_SLAM_ODOM)[0])
        client = probe.node.create_client(Trigger, "/ekf_slam/save_map")
        assert client.wait_for_service(timeout_sec=30.0)
        fut = client.call_async(Trigger.Request())
        probe.wait_for(fut.done, 30.0, "the ~/save_map response")
        res = fut.result()
        sup.stop()
    print(f"\nfirst /slam/odom {np.round(first.pose, 4)} at stamp "
          f"{stamp_to_ns(probe.messages(cv.TOPIC_SLAM_ODOM)[0].header.stamp) * 1e-9:.2f} s; "
          f"~/save_map: success={res.success}, '{res.message}'")
    assert np.allclose(first.pose, start, atol=0.02)
    assert res.success and str(out) in res.message
    back = load_map(out)
    assert np.array_equal(back.landmarks, load_map(demo_map).landmarks)
    assert back.robot_pose is not None and np.allclose(back.robot_pose[:2], start[:2], atol=0.02)
