"""agv_sim + landmark_detector + ekf_slam as processes; then slam_offline on the recorded bag.

Design notes: ``docs/design.md`` (tests/test_slam_topics.py).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseArray, Twist
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as NavPath

from agv_msgs_py import conventions as cv
from agv_msgs_py.conventions import FRAME_MAP
from agv_msgs_py.conversions import make_twist, odometry_to_planar, path_to_array, stamp_to_ns
from agv_msgs_py.mcap_io import deserialize, read_messages
from agv_slam.detector_base import DetectorConfig
from agv_slam.offline import replay
from agv_slam.slam_config import SlamConfig
from tests.support.evaluation import demo_trajectory, lap_config

pytestmark = pytest.mark.integration

RTF = 2.5  # sim seconds per wall second
DRIVE_S = 24.0  # sim time driven: the first straight, a corner, most of the next straight
START_TIMEOUT_S = 40.0  # wall: process start + discovery on a loaded machine
SLAM_PARAMS = {"use_sim_time": True, "initial_x_m": 0.0, "initial_y_m": -3.0,
               "initial_yaw_rad": 0.0, "timing.detection_latency_s": 0.3}
SLAM_PATH_SPACING_M = SlamConfig().outputs.path_min_spacing_m
RECORDED = (cv.TOPIC_JOINT_STATES, cv.TOPIC_SCAN, cv.TOPIC_LANDMARKS, cv.TOPIC_SLAM_ODOM,
            cv.TOPIC_GROUND_TRUTH)


def _planar(msgs: list[Odometry]) -> dict[int, np.ndarray]:
    out = {}
    for m in msgs:
        p = odometry_to_planar(m)
        out[p.stamp_ns] = p.pose
    return out


def _sim_time(probe: Any) -> float:
    gt = probe.messages(cv.TOPIC_GROUND_TRUTH)
    return odometry_to_planar(gt[-1]).stamp_ns * 1e-9 if gt else 0.0


def test_live_slam_tracks_ground_truth_and_offline_replay_reproduces_it(
        launch: Any, probe: Any, tmp_path: Path) -> None:
    bag = tmp_path / "run.mcap"
    probe.watch(cv.TOPIC_GROUND_TRUTH, Odometry)
    probe.watch(cv.TOPIC_SLAM_ODOM, Odometry)
    probe.watch(cv.TOPIC_SLAM_LANDMARKS, PoseArray)
    probe.watch(cv.TOPIC_SLAM_STATUS, DiagnosticStatus)
    probe.watch(cv.TOPIC_SLAM_PATH, NavPath)
    cmd = probe.publisher(cv.TOPIC_CMD_VEL, Twist)
    recorder = launch("agv_hw_sim", "record", params={
        "use_sim_time": True, "output": str(bag),
        "topics": list(RECORDED)})
    slam = launch("agv_slam", "ekf_slam", params=SLAM_PARAMS)
    detector = launch("agv_slam", "landmark_detector", params={"use_sim_time": True})
    # The sim starts the clock: first wait until the recorder, the detector and ekf_slam
    # are on the graph, so they see the run from its first message.
    def nodes_up() -> bool:
        names = {n for n, _ in probe.node.get_node_names_and_namespaces()}
        return {"record", "ekf_slam", "landmark_detector"} <= names

    probe.wait_for(nodes_up, START_TIMEOUT_S, "record, ekf_slam and landmark_detector")
    sim = launch("agv_hw_sim", "agv_sim", params={"real_time_factor": RTF, "cmd_timeout_s": 2.0,
                                                   "seed": 4})
    probe.wait_for_count(cv.TOPIC_SLAM_ODOM, 1, START_TIMEOUT_S)
    # The AGV stands still until the recorder receives every topic (it subscribes after
    # discovering the publishers, which takes a while on a loaded machine): the bag then
    # starts at rest at the initial pose, where slam_offline starts too.
    probe.wait_for(lambda: all(f"first message on {t}" in recorder.log_text()
                               for t in RECORDED),
                   START_TIMEOUT_S, "the recorder receiving every topic")

    traj = demo_trajectory()
    t0 = _sim_time(probe)
    n_gt = len(probe.messages(cv.TOPIC_GROUND_TRUTH))
    while (t := _sim_time(probe) - t0) < DRIVE_S:
        ref = traj.sample(t)
        cmd.publish(make_twist(ref.v, ref.w))
        n_gt += 1
        probe.wait_for(lambda n=n_gt: len(probe.messages(cv.TOPIC_GROUND_TRUTH)) >= n, 10.0,
                       "/ground_truth advancing")
    for _ in range(3):
        cmd.publish(make_twist(0.0, 0.0))
    t_end = _sim_time(probe)
    probe.wait_for(lambda: max(_planar(probe.messages(cv.TOPIC_SLAM_ODOM))) * 1e-9 >= t_end,
                   15.0, "/slam/odom catching up with the sim")
    assert slam.alive and detector.alive and sim.alive
    sim.stop()
    assert recorder.stop() == 0

    # --- one /slam/odom per stamp ------------------------------------------------------
    per_stamp = Counter(odometry_to_planar(m).stamp_ns
                        for m in probe.messages(cv.TOPIC_SLAM_ODOM))
    assert max(per_stamp.values()) == 1, [t for t, n in per_stamp.items() if n > 1][:5]

    # --- live estimate vs ground truth at the same stamps -----------------------------
    gt = _planar(probe.messages(cv.TOPIC_GROUND_TRUTH))
    live = _planar(probe.messages(cv.TOPIC_SLAM_ODOM))
    common = sorted(set(gt) & set(live))
    assert len(common) >= 500  # ≥ 10 s of matched 50 Hz stamps (startup may lose some)
    err = np.array([live[t][:2] - gt[t][:2] for t in common])
    dist = np.hypot(err[:, 0], err[:, 1])
    rmse = float(np.sqrt(np.mean(dist ** 2)))
    assert rmse <= 0.03 and dist.max() <= 0.06, (rmse, dist.max())
    moved = np.hypot(*(gt[common[-1]][:2] - gt[common[0]][:2]))
    assert moved > 5.0  # it really drove (straight + corner)
    lms = probe.messages(cv.TOPIC_SLAM_LANDMARKS)
    assert lms and len(lms[-1].poses) >= 4

    # --- /slam/path (encoded as CDR bytes): published estimates, in order, spaced apart ---
    path = probe.messages(cv.TOPIC_SLAM_PATH)[-1]
    assert path.header.frame_id == FRAME_MAP and len(path.poses) >= 10
    stamps = [stamp_to_ns(p.header.stamp) for p in path.poses]
    assert stamps == sorted(stamps) and all(p.header.frame_id == FRAME_MAP for p in path.poses)
    xy = path_to_array(path)
    assert all(np.allclose(xy[i, :2], live[t][:2], atol=1e-12, rtol=0.0)
               for i, t in enumerate(stamps) if t in live)
    assert sum(t in live for t in stamps) >= 0.9 * len(stamps)
    steps = np.hypot(*np.diff(xy[:, :2], axis=0).T)
    assert steps.min() >= SLAM_PATH_SPACING_M - 1e-9, steps.min()

    # --- slam_offline on the recorded bag ------------------------------------------------
    # The recorder is a separate subscriber that may join a little later than the probe:
    # every matched stamp from its first recorded joint state on must be in the bag.
    recorded = {m.publish_time_ns for m in read_messages(bag, [cv.TOPIC_JOINT_STATES])}
    assert recorded, "the bag holds no joint states"
    first, last = min(recorded), max(recorded)
    inside = [t for t in common if first <= t <= last]
    assert len(inside) >= 500 and all(t in recorded for t in inside)
    live_in_bag = [t for t in live if first <= t <= last]
    # ekf_slam's own count (the probe may miss messages on a loaded machine): estimates
    # held for an expected detection, and those dropped because it came too late
    status = {kv.key: kv.value for kv in probe.messages(cv.TOPIC_SLAM_STATUS)[-1].values}
    held, dropped = int(status["estimates_held"]), int(status["held_superseded"])
    print(f"one /slam/odom per stamp: {len(per_stamp)} stamps received; {held} held for a "
          f"detection, {dropped} of them dropped, of {len(recorded)} recorded joint states")
    # Over DDS the mechanism works when held estimates are released by their detection (the
    # exact hold/release rules are agv_slam/test/test_pipeline.py's). The share dropped is
    # the detector's latency against the joint-state interval — 8 ms of wall time at this
    # test's 2.5x — so it is the machine's load, not a property of the code (a quarter to a
    # half of the held ones on this machine); bench/bench_live.py measures it.
    assert held > 0 and dropped < held
    cfg = lap_config(timing__detection_latency_s=0.3)
    for source in ("bag", "scan"):
        out = tmp_path / f"offline_{source}.mcap"
        res = replay(str(bag), str(out), cfg, DetectorConfig(), landmarks=source)
        off = {}
        for bm in read_messages(out, topics=[cv.TOPIC_SLAM_ODOM]):
            p = odometry_to_planar(deserialize(bm))
            assert p.stamp_ns not in off, f"offline ({source}): two /slam/odom at {p.stamp_ns}"
            off[p.stamp_ns] = p.pose
        both = sorted(set(off) & set(live))
        assert len(both) >= 0.95 * len(live_in_bag) and len(both) >= 500
        diff = np.array([np.hypot(*(off[t][:2] - live[t][:2])) for t in both])
        assert diff.max() <= 0.01, (source, diff.max())
        print(f"offline ({source}): max |offline - live| = {diff.max() * 1000:.2f} mm, "
              f"{res.speed_x_real_time:.0f}x real time")
    print(f"live: RMSE {rmse * 100:.2f} cm, max {dist.max() * 100:.2f} cm over "
          f"{len(common)} stamps, {len(lms[-1].poses)} landmarks")
