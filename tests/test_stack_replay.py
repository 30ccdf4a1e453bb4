"""Replay: ``play`` of the sample bag into landmark_detector + ekf_slam reproduces it.

Design notes: ``docs/design.md`` (tests/test_stack_replay.py).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from geometry_msgs.msg import PoseArray
from nav_msgs.msg import Odometry

from agv_msgs_py import conventions as cv
from agv_msgs_py.conversions import landmark_array_to_points, odometry_to_planar, stamp_to_ns
from agv_msgs_py.mcap_io import bag_summary, deserialize, read_messages
from bringup import supervisor as sv

REPO_ROOT = Path(__file__).resolve().parents[1]

pytestmark = [pytest.mark.integration, pytest.mark.slow]

BAG = REPO_ROOT / "bags" / "demo_loop.mcap"
RATE = 2.0  # playback speed: at 3x, with 0.6 of a core busy elsewhere, ekf_slam lost 3 % of the joint states
TOLERANCE_M = 0.02
#: Bag seconds played (of 92): two straights, two corners, 11 rods mapped; the whole bag
#: replayed and reproduced in process: agv_slam/test/test_offline.py.
PLAYBACK_DURATION_S = 40.0
#: Recorded output compared up to this long before the end of the played part [s]: what ekf_slam
#: published just after its last input is not waited for.
END_MARGIN_S = 0.5
PLAYED = [cv.TOPIC_CLOCK, cv.TOPIC_SCAN, cv.TOPIC_JOINT_STATES]
START_TIMEOUT_S = 60.0


def recorded(bag: Path, until_ns: int
             ) -> tuple[dict[int, np.ndarray], np.ndarray, np.ndarray, set[int]]:
    """Recorded /slam/odom poses by stamp [ns], the last /slam/landmarks, the first true pose,
    the /scan stamps [ns], of what was logged up to ``until_ns``."""
    odom: dict[int, np.ndarray] = {}
    landmarks = np.zeros((0, 2))
    first_truth = None
    scans: set[int] = set()
    topics = [cv.TOPIC_SLAM_ODOM, cv.TOPIC_SLAM_LANDMARKS, cv.TOPIC_GROUND_TRUTH, cv.TOPIC_SCAN]
    for bm in read_messages(bag, topics):
        if bm.log_time_ns > until_ns:
            break
        msg = deserialize(bm)
        if bm.topic == cv.TOPIC_SCAN:
            scans.add(stamp_to_ns(msg.header.stamp))
        elif bm.topic == cv.TOPIC_SLAM_ODOM:
            o = odometry_to_planar(msg)
            odom[o.stamp_ns] = o.pose
        elif bm.topic == cv.TOPIC_SLAM_LANDMARKS:
            landmarks = landmark_array_to_points(msg)
        elif first_truth is None:
            first_truth = odometry_to_planar(msg).pose
    assert first_truth is not None, f"{bag}: no /ground_truth"
    return odom, landmarks, first_truth, scans


def test_play_into_detector_and_ekf_reproduces_the_recorded_slam_odom(
        ros_domain: int, probe: Any, launch: Any, tmp_path: Path) -> None:
    assert BAG.is_file(), f"{BAG} is missing: make it with `make sample-bag`"
    summary = bag_summary(BAG)
    assert set(PLAYED) <= set(summary["topics"])
    first_ns = next(iter(read_messages(BAG, PLAYED))).log_time_ns
    until_ns = first_ns + round((PLAYBACK_DURATION_S - END_MARGIN_S) * 1e9)
    rec_odom, rec_landmarks, start, scan_stamps = recorded(BAG, until_ns)
    assert len(rec_odom) > 1000 and len(rec_landmarks) >= 10
    last_stamp = max(rec_odom)

    probe.watch(cv.TOPIC_SLAM_ODOM, Odometry)
    probe.watch(cv.TOPIC_SLAM_LANDMARKS, PoseArray)
    initial = {"initial_x_m": float(start[0]), "initial_y_m": float(start[1]),
               "initial_yaw_rad": float(start[2])}
    specs = [replace(s, params={**s.params, **initial}) if s.name == "ekf_slam" else s
             for s in sv.default_stack() if s.name in ("landmark_detector", "ekf_slam")]
    with sv.Supervisor(specs, domain_id=ros_domain, log_dir=tmp_path / "logs",
                       start_timeout_s=START_TIMEOUT_S) as sup:
        sup.start()
        play = launch("agv_hw_sim", "play", params={
            "input": str(BAG), "rate": RATE, "topics": PLAYED, "publish_clock": False,
            "wait_for_subscribers": True, "playback_duration_s": PLAYBACK_DURATION_S})

        def replayed_to_the_end() -> bool:
            odom = probe.messages(cv.TOPIC_SLAM_ODOM)
            return bool(odom) and odometry_to_planar(odom[-1]).stamp_ns >= last_stamp

        budget = PLAYBACK_DURATION_S / RATE + START_TIMEOUT_S
        sup.wait_until(replayed_to_the_end, budget, "the replayed /slam/odom up to the "
                       "last recorded stamp", missing=lambda: [
                           f"{len(probe.messages(cv.TOPIC_SLAM_ODOM))} /slam/odom so far"])
        play.proc.wait(timeout=30.0)
        assert play.proc.returncode == 0, play.log_text()[-2000:]
        probe.wait_for(lambda: bool(probe.messages(cv.TOPIC_SLAM_LANDMARKS)), 10.0,
                       "/slam/landmarks")
        logs = {n: p.log_tail(40) for n, p in sup.processes.items()}
    assert sup.unclean_stops() == []
    assert "on 3 topics" in play.log_text()  # /clock, /scan, /joint_states and nothing else

    replayed = {}
    for m in probe.messages(cv.TOPIC_SLAM_ODOM):
        assert (m.header.frame_id, m.child_frame_id) == (cv.FRAME_MAP, cv.FRAME_BASE_LINK)
        o = odometry_to_planar(m)
        replayed[o.stamp_ns] = o.pose
    common = sorted(set(rec_odom) & set(replayed))
    coverage = len(common) / len(rec_odom)
    # A joint state sharing a scan's stamp has its estimate held for that scan's detection
    # and dropped if the next joint state comes first (one /slam/odom per stamp): how many
    # depends on the detector's latency against a joint-state period at this replay rate.
    # The others are published at once and must all come back.
    plain = [t for t in rec_odom if t not in scan_stamps]
    plain_coverage = sum(t in replayed for t in plain) / len(plain)
    held = len(rec_odom) - len(plain)
    held_back = sum(t in replayed for t in rec_odom if t in scan_stamps)
    d = np.array([rec_odom[t] - replayed[t] for t in common])
    pos = np.hypot(d[:, 0], d[:, 1])
    yaw = np.abs((d[:, 2] + math.pi) % (2 * math.pi) - math.pi)
    new_map = landmark_array_to_points(probe.messages(cv.TOPIC_SLAM_LANDMARKS)[-1])
    lm_err = np.min(np.linalg.norm(rec_landmarks[:, None] - new_map[None], axis=2), axis=1)
    # rods of the world (not box corners the detector took for one: those move with the view)
    from agv_hw_sim.world import default_world

    rods = np.asarray(default_world().rod_positions)
    on_rod = np.min(np.linalg.norm(rec_landmarks[:, None] - rods[None], axis=2), axis=1) < 0.1
    print(f"\nreplay of {PLAYBACK_DURATION_S:g} s at {RATE:g}x: {len(common)} of {len(rec_odom)} recorded /slam/odom matched "
          f"by stamp ({100 * coverage:.1f} %: {100 * plain_coverage:.1f} % of the {len(plain)} "
          f"at stamps without a scan, {held_back} of the {held} held for a scan); |diff| RMSE {1e3 * np.sqrt(np.mean(pos**2)):.2f} "
          f"mm, max {1e3 * pos.max():.2f} mm, yaw max {math.degrees(yaw.max()):.3f} deg; "
          f"landmarks {len(new_map)} replayed vs {len(rec_landmarks)} recorded ({on_rod.sum()} "
          f"on rods), max {1e3 * lm_err[on_rod].max():.2f} mm on rods, all [mm]: "
          f"{np.round(1e3 * lm_err, 1).tolist()}\nekf_slam log tail:\n{logs['ekf_slam']}")
    assert plain_coverage >= 0.99
    assert coverage >= 0.8  # the held ones: most come back (released by their detection)
    assert pos.max() <= TOLERANCE_M
    assert yaw.max() <= 0.01
    assert on_rod.sum() >= 10 and lm_err[on_rod].max() <= TOLERANCE_M
