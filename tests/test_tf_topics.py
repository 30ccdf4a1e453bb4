"""The REP 105 TF tree live on DDS: agv_sim + landmark_detector + ekf_slam, a probe and a recorder.

Design notes: ``docs/design.md`` (tests/test_tf_topics.py).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from geometry_msgs.msg import PoseArray, Twist
from nav_msgs.msg import Odometry
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import LaserScan

from agv_msgs_py import conventions as cv
from agv_msgs_py.conversions import (
    make_twist,
    odometry_to_planar,
    stamp_to_ns,
    tf_message_available,
    tf_message_to_planar,
)
from agv_msgs_py.geometry import compose, quaternion_to_yaw, wrap_angle
from agv_msgs_py.tf import StampedTransform, TransformBuffer, between

pytestmark = pytest.mark.integration

RTF = 2.0
START_TIMEOUT_S = 40.0
MOUNT = (0.45, 0.05, 0.1)  # a laser off the axis and turned: every term of the mount counts
START = (0.0, -3.0, 0.0)
TOLERANCE_S = 0.1  # ekf_slam's default transform_tolerance_s
SLAM_PARAMS = {"use_sim_time": True, "initial_x_m": START[0], "initial_y_m": START[1],
               "initial_yaw_rad": START[2], "robot.laser_mount_x_m": MOUNT[0],
               "robot.laser_mount_y_m": MOUNT[1], "robot.laser_mount_yaw_rad": MOUNT[2],
               "timing.detection_latency_s": 0.3, "timing.transform_tolerance_s": TOLERANCE_S}
SIM_PARAMS = {"real_time_factor": RTF, "cmd_timeout_s": 2.0, "seed": 3,
              "initial_x_m": START[0], "initial_y_m": START[1], "initial_yaw_rad": START[2],
              "robot.laser_mount_x_m": MOUNT[0], "robot.laser_mount_y_m": MOUNT[1],
              "robot.laser_mount_yaw_rad": MOUNT[2]}


def _poses_by_stamp(msgs: list[Odometry], first: bool = True) -> dict[int, np.ndarray]:
    """Pose per header stamp; ``first``: the first message of a stamp (ekf_slam publishes a
    corrected estimate again at the same stamp, /tf goes with the first)."""
    out: dict[int, np.ndarray] = {}
    for m in msgs:
        p = odometry_to_planar(m)
        if not first or p.stamp_ns not in out:
            out[p.stamp_ns] = p.pose
    return out


def _buffer(probe: Any) -> TransformBuffer:
    buf = TransformBuffer(cache_ns=120_000_000_000)
    for m in probe.messages(cv.TOPIC_TF_STATIC):
        buf.set_transforms(tf_message_to_planar(m), static=True)
    for m in probe.messages(cv.TOPIC_TF):
        buf.set_transforms(tf_message_to_planar(m))
    return buf


def _sim_time_ns(probe: Any) -> int:
    gt = probe.messages(cv.TOPIC_GROUND_TRUTH)
    return stamp_to_ns(gt[-1].header.stamp) if gt else 0


def _pose_err(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    return float(np.hypot(*(a[:2] - b[:2]))), abs(wrap_angle(float(a[2] - b[2])))


def _rosbags_transforms(path: Path) -> tuple[list[StampedTransform], list[StampedTransform],
                                             dict[int, np.ndarray]]:
    """(/tf_static, /tf, first /slam/odom pose per stamp) of a bag, decoded by rosbags."""
    store = get_typestore(Stores.ROS2_JAZZY)
    static: list[StampedTransform] = []
    dynamic: list[StampedTransform] = []
    odom: dict[int, np.ndarray] = {}

    def planar(t: Any) -> StampedTransform:
        tr, q = t.transform.translation, t.transform.rotation
        return StampedTransform(t.header.stamp.sec * 1_000_000_000 + t.header.stamp.nanosec,
                                t.header.frame_id, t.child_frame_id,
                                (tr.x, tr.y, quaternion_to_yaw(q.x, q.y, q.z, q.w)))

    with RosbagsReader(path) as reader:
        conns = [c for c in reader.connections
                 if c.topic in (cv.TOPIC_TF, cv.TOPIC_TF_STATIC, cv.TOPIC_SLAM_ODOM)]
        for conn, _t, raw in reader.messages(connections=conns):
            msg = store.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == cv.TOPIC_SLAM_ODOM:
                st = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                q = msg.pose.pose.orientation
                odom.setdefault(st, np.array([msg.pose.pose.position.x, msg.pose.pose.position.y,
                                              quaternion_to_yaw(q.x, q.y, q.z, q.w)]))
            else:
                assert conn.msgtype == "tf2_msgs/msg/TFMessage"
                (static if conn.topic == cv.TOPIC_TF_STATIC else dynamic).extend(
                    planar(t) for t in msg.transforms)
    return static, dynamic, odom


@pytest.mark.skipif(not tf_message_available(), reason="needs tf2_msgs (make build makes it)")
def test_tf_tree_live_lookup_matches_ground_truth_and_bag_holds_the_chain(
        launch: Any, probe: Any, tmp_path: Path) -> None:
    from tf2_msgs.msg import TFMessage

    for topic, cls in ((cv.TOPIC_TF, TFMessage), (cv.TOPIC_TF_STATIC, TFMessage),
                       (cv.TOPIC_SCAN, LaserScan), (cv.TOPIC_GROUND_TRUTH, Odometry),
                       (cv.TOPIC_SLAM_ODOM, Odometry), (cv.TOPIC_SLAM_LANDMARKS, PoseArray)):
        probe.watch(topic, cls)
    cmd = probe.publisher(cv.TOPIC_CMD_VEL, Twist)
    slam = launch("agv_slam", "ekf_slam", params=SLAM_PARAMS)
    detector = launch("agv_slam", "landmark_detector", params={"use_sim_time": True})
    probe.wait_for(lambda: {"ekf_slam", "landmark_detector"} <= {
        n for n, _ in probe.node.get_node_names_and_namespaces()}, START_TIMEOUT_S,
        "ekf_slam and landmark_detector on the graph")
    probe.wait_for_count(cv.TOPIC_TF_STATIC, 1, START_TIMEOUT_S)
    static = tf_message_to_planar(probe.messages(cv.TOPIC_TF_STATIC)[0])
    assert [(t.parent, t.child) for t in static] == [(cv.FRAME_BASE_LINK, cv.FRAME_LASER)]
    assert np.allclose(static[0].pose, MOUNT, atol=1e-12)
    # The recorder starts after /tf_static was latched, and on sim time subscribes only once
    # agv_sim's /clock has started: transient-local must still bring /tf_static.
    bag = tmp_path / "tf.mcap"
    recorder = launch("agv_hw_sim", "record", params={"use_sim_time": True, "output": str(bag),
                                                       "flush_period_s": 1.0})
    sim = launch("agv_hw_sim", "agv_sim", params=SIM_PARAMS)
    probe.wait_for(lambda: "first message on /tf_static" in recorder.log_text(),
                   START_TIMEOUT_S, "the recorder receiving the latched /tf_static")
    probe.wait_for(lambda: "first message on /tf\n" in recorder.log_text()
                   and "first message on /scan" in recorder.log_text(),
                   START_TIMEOUT_S, "the recorder receiving /tf and /scan")

    # --- phase A: standing at the known start; SLAM converged on the rods in view ---------
    probe.wait_for(lambda: any(len(m.poses) >= 4 for m in probe.messages(
        cv.TOPIC_SLAM_LANDMARKS)), START_TIMEOUT_S, "4 landmarks in the map")
    t_conv = _sim_time_ns(probe) + 2_000_000_000

    def usable_scan_stamps() -> list[int]:
        """Scan stamps after convergence with /ground_truth, /slam/odom and /tf (both
        dynamic edges, map → odom future-dated) at or past them. A stamp can be missing
        when a reliable writer overwrote a sample the loaded probe had not yet taken."""
        tf = probe.messages(cv.TOPIC_TF)
        if not tf:
            return []
        newest = stamp_to_ns(tf[-1].transforms[1].header.stamp)
        have = {stamp_to_ns(m.header.stamp) for m in probe.messages(cv.TOPIC_GROUND_TRUTH)} & {
            stamp_to_ns(m.header.stamp) for m in probe.messages(cv.TOPIC_SLAM_ODOM)}
        return [t for s in probe.messages(cv.TOPIC_SCAN)
                if t_conv <= (t := stamp_to_ns(s.header.stamp)) < newest and t in have]

    last_check = [0.0]

    def enough() -> bool:  # the probe wakes this on every message: look 5 times a second
        if time.monotonic() - last_check[0] < 0.2:
            return False
        last_check[0] = time.monotonic()
        return len(usable_scan_stamps()) >= 25

    probe.wait_for(enough, 60.0, "25 scans after convergence with ground truth, estimate, /tf")
    scan_stamps = usable_scan_stamps()
    buf = _buffer(probe)
    gt = _poses_by_stamp(probe.messages(cv.TOPIC_GROUND_TRUTH))
    slam_at = _poses_by_stamp(probe.messages(cv.TOPIC_SLAM_ODOM), first=False)
    assert {s.header.frame_id for s in probe.messages(cv.TOPIC_SCAN)} == {cv.FRAME_LASER}
    errs_gt, errs_slam = [], []
    for t in scan_stamps:
        laser = buf.lookup(cv.FRAME_MAP, cv.FRAME_LASER, t)
        errs_gt.append(_pose_err(laser, compose(gt[t], MOUNT)))
        errs_slam.append(_pose_err(laser, compose(slam_at[t], MOUNT)))
    pos_gt = max(e[0] for e in errs_gt)
    yaw_gt = max(e[1] for e in errs_gt)
    assert pos_gt < 1e-3 and yaw_gt < 2e-3, (pos_gt, yaw_gt)
    # The lookup is the SLAM pose ∘ mount; map → odom is future-dated by the tolerance, so
    # it may lag the newest correction by that much: sub-millimetre while standing.
    assert max(e[0] for e in errs_slam) < 0.5e-3
    print(f"standing: map -> laser at {len(errs_gt)} scan stamps vs ground truth o mount: "
          f"max {pos_gt * 1e3:.3f} mm, {yaw_gt * 1e3:.3f} mrad")

    # --- phase B: a short drive (open loop), then standing again -------------------------
    # Driven until the truth has moved 1 m (about 3 s at 0.4 m/s), not for a fixed time: a
    # probe that publishes late makes the simulator brake on the stale command
    # (cmd_timeout_s), and the same seconds cover less ground.
    t0 = _sim_time_ns(probe)
    start = _poses_by_stamp(probe.messages(cv.TOPIC_GROUND_TRUTH))[t0]
    n_gt = len(probe.messages(cv.TOPIC_GROUND_TRUTH))
    drive_deadline = time.monotonic() + 60.0

    def travelled() -> float:
        last = probe.messages(cv.TOPIC_GROUND_TRUTH)[-1].pose.pose.position
        return float(np.hypot(last.x - start[0], last.y - start[1]))

    while travelled() < 1.0:
        assert time.monotonic() < drive_deadline, f"drove {travelled():.2f} m of 1 m in 60 s"
        cmd.publish(make_twist(0.4, 0.3))
        n_gt += 1
        probe.wait_for(lambda n=n_gt: len(probe.messages(cv.TOPIC_GROUND_TRUTH)) >= n, 10.0,
                       "/ground_truth advancing")
    for _ in range(3):
        cmd.publish(make_twist(0.0, 0.0))
    t1 = _sim_time_ns(probe) + 1_000_000_000
    probe.wait_for(lambda: _sim_time_ns(probe) >= t1 + 2 * round(TOLERANCE_S * 1e9), 10.0,
                   "the AGV stopping")
    assert slam.alive and detector.alive and sim.alive
    sim.stop()
    assert recorder.stop() == 0

    gt = _poses_by_stamp(probe.messages(cv.TOPIC_GROUND_TRUTH))
    first = _poses_by_stamp(probe.messages(cv.TOPIC_SLAM_ODOM))
    chain_err, n_checked = 0.0, 0
    tf_msgs = probe.messages(cv.TOPIC_TF)
    for m in tf_msgs:
        mo, ob = tf_message_to_planar(m)
        assert (mo.parent, mo.child, ob.parent, ob.child) == (
            cv.FRAME_MAP, cv.FRAME_ODOM, cv.FRAME_ODOM, cv.FRAME_BASE_LINK)
        assert mo.stamp_ns - ob.stamp_ns == round(TOLERANCE_S * 1e9)  # future-dated
        if ob.stamp_ns in first:
            chain_err = max(chain_err, *_pose_err(compose(mo.pose, ob.pose), first[ob.stamp_ns]))
            n_checked += 1
    assert n_checked >= max(200, 0.9 * len(tf_msgs)), (n_checked, len(tf_msgs))
    assert chain_err < 1e-9, chain_err
    buf = _buffer(probe)
    moved = between(buf.lookup(cv.FRAME_ODOM, cv.FRAME_BASE_LINK, t0),
                    buf.lookup(cv.FRAME_ODOM, cv.FRAME_BASE_LINK, t1))
    truth = between(gt[t0], gt[t1])
    assert np.hypot(*truth[:2]) > 0.8  # it drove 1 m and then braked to a stop
    dr_pos, dr_yaw = _pose_err(moved, truth)  # odom -> base_link = the encoders' dead reckoning
    assert dr_pos < 0.02 and dr_yaw < 0.02, (dr_pos, dr_yaw)
    print(f"drive: {n_checked} /tf messages compose to /slam/odom within {chain_err:.1e}; "
          f"dead reckoning over {np.hypot(*truth[:2]):.2f} m off by {dr_pos * 1e3:.1f} mm")

    # --- the recorded bag, read with rosbags -----------------------------------------------
    b_static, b_tf, b_odom = _rosbags_transforms(bag)
    assert [(t.parent, t.child) for t in b_static] == [(cv.FRAME_BASE_LINK, cv.FRAME_LASER)]
    assert np.allclose(b_static[0].pose, MOUNT, atol=1e-12)
    bag_buf = TransformBuffer(cache_ns=120_000_000_000)
    bag_buf.set_transforms(b_static, static=True)
    bag_buf.set_transforms(b_tf)
    pairs = [(a, b) for a, b in zip(b_tf[::2], b_tf[1::2], strict=True)]
    assert len(pairs) >= 200
    worst, n_bag = 0.0, 0
    for mo, ob in pairs:
        assert (mo.child, ob.child) == (cv.FRAME_ODOM, cv.FRAME_BASE_LINK)
        if ob.stamp_ns in b_odom:
            worst = max(worst, *_pose_err(compose(mo.pose, ob.pose), b_odom[ob.stamp_ns]))
            n_bag += 1
    assert n_bag >= 0.9 * len(pairs) and worst < 1e-9, (n_bag, len(pairs), worst)
    t_check = max(t for t in b_odom if t <= pairs[-1][1].stamp_ns - 10 * 20_000_000)
    laser = bag_buf.lookup(cv.FRAME_MAP, cv.FRAME_LASER, t_check)
    assert _pose_err(laser, compose(b_odom[t_check], MOUNT))[0] < 1e-3
