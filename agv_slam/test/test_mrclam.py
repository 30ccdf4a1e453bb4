"""MRCLAM converter: times rebuilt on the 50 Hz grid, exact wheel angles, barcodes dropped."""

from __future__ import annotations

import lzma
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from agv_msgs_py.cdr import decode_pose_array
from agv_msgs_py.conversions import odometry_to_planar, wheel_state
from agv_msgs_py.mcap_io import deserialize, read_messages
from agv_msgs_py.robot_description import RobotDescription
from agv_slam import mrclam as mc
from agv_slam.mrclam_convert import (
    TOPIC_LANDMARKS_TRUTH,
    bag_config,
    convert,
    main,
    slam_config,
)
from agv_slam.slam_config import SlamConfig, TimingConfig
from agv_slam.slam_pipeline import SlamPipeline

S = 1_000_000_000
MS = 1_000_000

#: A robot as the 50 Hz copy prints it: rows 0.02 s apart, 0.1 s resolution from 1000 s on.
ODOMETRY = """\
999.96 0.1 0.5
999.98 0.2 -1
1000 0 0
1000 0.05 0.25
1000 0 0
1000.1 0 0
"""
GROUND_TRUTH = """\
999.96 1.0 2.0 0.5
999.98 1.002 2.0 0.51
1000 1.006 2.0 0.49
1000 1.006 2.0 0.49
1000 1.007 2.0 0.495
1000.1 1.007 2.0 0.5
"""
MEASUREMENTS = """\
999.96 90 2.0 0.0
999.98 14 3.0 0.5
999.98 72 1.0 -1.5
1000 5 4.0 3.0
1000.1 27 2.5 0.25
"""
LANDMARKS = """\
# Subject #    x [m]    y [m]    x std-dev [m]    y std-dev [m]
  6 	 5.7 	 4.9 	 0.0003 	 0.0004
  7 	 -1.25 	 0.5 	 0.0001 	 0.0003
"""


def _dataset(base: Path, measurements: str = MEASUREMENTS, xz: bool = False) -> Path:
    d = base / "ds"
    d.mkdir(parents=True)
    files = {"Robot1_Odometry.dat": ODOMETRY, "Robot1_Groundtruth.dat": GROUND_TRUTH,
             "Robot1_Measurement.dat": measurements, "Landmark_Groundtruth.dat": LANDMARKS}
    for name, text in files.items():
        if xz:
            (d / (name + ".xz")).write_bytes(lzma.compress(text.encode()))
        else:
            (d / name).write_text(text)
    return d


def test_printed_time_keeps_five_significant_digits() -> None:
    assert mc.printed_time(999.98) == 999.98
    assert mc.printed_time(1000.04) == 1000.0
    assert mc.printed_time(1000.06) == 1000.1
    assert mc.printed_time(12.72) == 12.72


def test_grid_times_rebuild_the_rows_that_share_a_printed_time() -> None:
    printed = [999.96, 999.98, 1000, 1000, 1000, 1000.1, 1000.1, 1000.1, 1000.1, 1000.1, 1000.2]
    t = mc.grid_times(printed)
    assert t.tolist() == [999_960 * MS + 20 * MS * k for k in range(11)]
    with pytest.raises(mc.MrclamError, match="row 5: printed time 1000.1 s"):
        mc.grid_times([999.96, 999.98, 1000, 1000, 1000.1])  # a row missing before it


def test_frame_time_is_the_middle_of_the_rounding_bin() -> None:
    assert mc.frame_time_ns(12.72) == 12_720 * MS  # exact below 1000 s
    assert mc.frame_time_ns(999.98) == 999_980 * MS
    assert mc.frame_time_ns(1000.1) == 1_000_100 * MS  # 1000.06 ... 1000.14
    assert mc.frame_time_ns(1000) == 1_000_020 * MS  # 1000.00, .02, .04 (999.98 prints as is)
    assert mc.frame_time_ns(1500) == 1_500_000 * MS  # 1499.96 ... 1500.04
    assert mc.frame_time_ns(12.71) == 12_710 * MS  # off the grid: kept


def test_wheel_angles_integrate_the_held_rates_exactly() -> None:
    # r = 0.05 m, 2s = 0.4 m: (v ± 0.2 ω) / 0.05.
    rate_r, rate_l = mc.wheel_rates([0.1, 0.2, 0.0], [0.5, -1.0, 0.0], 0.05, 0.4)
    assert rate_r.tolist() == pytest.approx([4.0, 0.0, 0.0])
    assert rate_l.tolist() == pytest.approx([0.0, 8.0, 0.0])
    phi_r, phi_l = mc.wheel_angles([0, 20 * MS, 40 * MS], rate_r, rate_l)
    assert phi_r.tolist() == pytest.approx([0.0, 0.08, 0.08], abs=1e-15)
    assert phi_l.tolist() == pytest.approx([0.0, 0.0, 0.16], abs=1e-15)
    with pytest.raises(mc.MrclamError, match="r > 0"):
        mc.wheel_rates([0.1], [0.0], 0.0, 0.4)


def test_dead_reckoning_is_the_exact_arc() -> None:
    # 2 s at v = 0.5, ω = π/4 from (1, 0, π/2): a quarter circle of radius R = 2/π about
    t = [0, 2 * S, 3 * S]
    p = mc.dead_reckoning(t, [0.5, math.pi / 4, 0.0], [math.pi / 4, 0.0, 0.0],
                          (1.0, 0.0, math.pi / 2))
    rad = 0.5 / (math.pi / 4)
    # (1 − R, 0), the centre on the left of the start heading, ending at (1 − R, R).
    assert p[1, :2] == pytest.approx([1.0 - rad, rad])
    assert abs(p[1, 2]) == pytest.approx(math.pi)
    assert p[2, :2] == pytest.approx(p[1, :2] + [-math.pi / 4, 0.0])  # then straight along π


def test_detection_sets_group_frames_and_drop_barcodes(tmp_path: Path) -> None:
    rec = mc.load_robot(_dataset(tmp_path), 1)
    assert [d.stamp_ns for d in rec.detections] == [999_960 * MS, 999_980 * MS,
                                                     1_000_020 * MS, 1_000_100 * MS]
    assert [d.points.shape[0] for d in rec.detections] == [1, 2, 1, 1]
    np.testing.assert_allclose(rec.detections[1].points,
                               [[3 * math.cos(0.5), 3 * math.sin(0.5)],
                                [math.cos(-1.5), math.sin(-1.5)]], rtol=0, atol=1e-15)
    assert rec.n_measurements == 5
    assert rec.odom_stamps_ns.tolist() == [999_960 * MS + 20 * MS * k for k in range(6)]
    with pytest.raises(mc.MrclamError, match="measurement row 2: time 999.9 s before"):
        mc.detection_sets([999.96, 999.9], [1.0, 1.0], [0.0, 0.0])


def test_bag_holds_hand_derived_wheel_angles_frames_truth(tmp_path: Path) -> None:
    cfg = replace(SlamConfig(), robot=RobotDescription(wheel_radius_m=0.05,
                                                       wheel_separation_m=0.4,
                                                       laser_frame="camera"))
    out = tmp_path / "r1.mcap"
    rec, counts = convert(_dataset(tmp_path, xz=True), 1, out, cfg)
    assert (counts.joint_states, counts.landmark_sets, counts.detections,
            counts.ground_truth) == (6, 4, 5, 6)
    states = [wheel_state(deserialize(b), cfg.robot.left_wheel_joint, cfg.robot.right_wheel_joint)
              for b in read_messages(out, topics=["/joint_states"])]
    # rates (v ± 0.2 ω)/0.05 held for 0.02 s: right 4, 0, 0, 2, 0; left 0, 8, 0, 0, 0 rad/s
    assert [s.right_position for s in states] == pytest.approx(
        [0.0, 0.08, 0.08, 0.08, 0.12, 0.12], abs=1e-12)
    assert [s.left_position for s in states] == pytest.approx(
        [0.0, 0.0, 0.16, 0.16, 0.16, 0.16], abs=1e-12)
    assert states[3].right_velocity == pytest.approx(2.0)
    assert [s.stamp_ns for s in states] == rec.odom_stamps_ns.tolist()
    frames = [decode_pose_array(b.data) for b in read_messages(out, topics=["/landmarks"])]
    assert [f.header.frame_id for f in frames] == ["camera"] * 4
    assert frames[2].header.stamp_ns == 1_000_020 * MS
    np.testing.assert_allclose(frames[2].points_xy(), [[4 * math.cos(3.0), 4 * math.sin(3.0)]])
    assert np.all(frames[1].poses[:, 2:6] == 0.0) and np.all(frames[1].poses[:, 6] == 1.0)
    gt = [odometry_to_planar(deserialize(b)) for b in read_messages(out,
                                                                   topics=["/ground_truth"])]
    assert gt[1].pose.tolist() == pytest.approx([1.002, 2.0, 0.51])
    assert gt[4].stamp_ns == 1_000_040 * MS
    truth = [decode_pose_array(b.data) for b in read_messages(out, topics=[TOPIC_LANDMARKS_TRUTH])]
    assert len(truth) == 1
    np.testing.assert_array_equal(truth[0].points_xy(), [[5.7, 4.9], [-1.25, 0.5]])


def test_other_barcodes_give_the_same_bag(tmp_path: Path) -> None:
    """Nothing of the barcode reaches the bag: renumbered measurements, identical bytes."""
    cfg = slam_config(None)
    # same file name: the rosbag2 metadata record names the file
    a, b = tmp_path / "a" / "r1.mcap", tmp_path / "b" / "r1.mcap"
    a.parent.mkdir()
    b.parent.mkdir()
    convert(_dataset(tmp_path / "x"), 1, a, cfg)
    t, _, rng, brg = zip(*(ln.split() for ln in MEASUREMENTS.splitlines()), strict=True)
    other = "".join(f"{ti} {43 + k} {ri} {bi}\n"
                    for k, (ti, ri, bi) in enumerate(zip(t, rng, brg, strict=True)))
    convert(_dataset(tmp_path / "y", other), 1, b, cfg)
    assert a.read_bytes() == b.read_bytes()


def test_pipeline_on_the_bag_is_the_dead_reckoning(tmp_path: Path) -> None:
    """Without landmarks the EKF's exact-arc prediction of the wheel angles reproduces the
    exact integral of (v, ω): the virtual drive loses nothing."""
    cfg = replace(slam_config(None), timing=TimingConfig(detection_latency_s=0.0))
    rec, _ = convert(_dataset(tmp_path), 1, tmp_path / "r.mcap", cfg)
    pipe = SlamPipeline(cfg)
    poses = []
    for bm in read_messages(tmp_path / "r.mcap", topics=["/joint_states"]):
        ws = wheel_state(deserialize(bm), cfg.robot.left_wheel_joint, cfg.robot.right_wheel_joint)
        est = pipe.on_wheel_state(ws.stamp_ns, ws.left_position, ws.right_position)
        poses.append(est.pose)
    np.testing.assert_allclose(poses, mc.dead_reckoning(rec.odom_stamps_ns, rec.v_m_s,
                                                        rec.w_rad_s), rtol=0, atol=1e-12)


def test_calibrated_slam_geometry_scales_the_virtual_drive(tmp_path: Path) -> None:
    """The bag is written with the ``mrclam_to_mcap`` section's geometry, the SLAM given its
    own: wheels 0.9 of the radius and a half track 1.2 times as wide make the SLAM's dead
    reckoning roll 0.9 and turn 0.9 / 1.2 = 0.75 of what (v, omega) commands."""
    params = tmp_path / "p.yaml"
    params.write_text(
        "mrclam_to_mcap:\n  ros__parameters:\n    robot:\n      wheel_radius_m: 0.05\n"
        "      wheel_separation_m: 1.0\n"
        "ekf_slam:\n  ros__parameters:\n    timing:\n      detection_latency_s: 0.0\n    robot:\n"
        "      wheel_radius_m: 0.045\n      wheel_separation_m: 1.2\n", encoding="utf-8")
    bag_cfg, cfg = bag_config(params), slam_config(params)
    assert (bag_cfg.robot.wheel_radius_m, bag_cfg.robot.wheel_separation_m) == (0.05, 1.0)
    assert (cfg.robot.wheel_radius_m, cfg.robot.wheel_separation_m) == (0.045, 1.2)
    assert bag_cfg.timing.detection_latency_s == cfg.timing.detection_latency_s == 0.0  # the rest shared
    rec, _ = convert(_dataset(tmp_path), 1, tmp_path / "r.mcap", bag_cfg)
    pipe = SlamPipeline(cfg)
    poses = []
    for bm in read_messages(tmp_path / "r.mcap", topics=["/joint_states"]):
        ws = wheel_state(deserialize(bm), cfg.robot.left_wheel_joint, cfg.robot.right_wheel_joint)
        poses.append(pipe.on_wheel_state(ws.stamp_ns, ws.left_position, ws.right_position).pose)
    scaled = mc.dead_reckoning(rec.odom_stamps_ns, 0.9 * rec.v_m_s, 0.75 * rec.w_rad_s)
    np.testing.assert_allclose(poses, scaled, rtol=0, atol=1e-12)


def test_bad_files_raise_mrclam_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                      ) -> None:
    d = _dataset(tmp_path, measurements="12.0 5 1.0\n")
    with pytest.raises(mc.MrclamError, match="data row 1 has 3 columns, expected 4"):
        mc.load_robot(d, 1)
    with pytest.raises(mc.MrclamError, match="robot must be one of"):
        mc.load_robot(d, 6)
    with pytest.raises(mc.MrclamError, match="Robot2_Odometry.dat: no such file"):
        mc.load_robot(d, 2)
    assert main([str(d), "1", str(tmp_path / "o.mcap")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("mrclam_to_mcap: error:") and "columns" in err
