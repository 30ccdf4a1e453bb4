"""TUM export of report.py, checked with evo (an independent APE implementation) on synthetic bags."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from bringup import metrics as mt
from bringup import tum

MS = 1_000_000
EVO_APE = Path(sys.executable).with_name("evo_ape")  # pinned in requirements.txt
#: Rigid error of the synthetic SLAM estimate: rotation about the origin, then translation.
ERR_YAW, ERR_T = math.radians(1.0), np.array([0.03, -0.04])
PREDICTION_EXTRA_M = 0.02  # the predictions published before each correction are 2 cm further off


# --- tum.py ------------------------------------------------------------------------------
def test_tum_lines_round_trip_planar_poses() -> None:
    t = [0.02, 1.5, 1e9 + 0.123456789]
    poses = [[1.0, -3.0, 0.0], [0.25, 2.0, math.pi - 1e-9], [-4.0, 0.5, -math.pi / 2]]
    text = tum.format_tum(t, poses)
    first = text.splitlines()[0].split()
    assert first == ["0.020000000", "1.000000000", "-3.000000000", "0.000000000",
                     "0.000000000000", "0.000000000000", "0.000000000000", "1.000000000000"]
    q = tum.quaternion_from_yaw([math.pi / 2])
    assert q[0] == pytest.approx([0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)])


def test_tum_file_round_trip_and_bad_files(tmp_path: Path) -> None:
    t = np.array([0.0, 0.5, 1.0])
    poses = np.array([[0.0, 0.0, 0.1], [1.0, 2.0, 3.0], [2.0, -1.0, -3.1]])
    path = tmp_path / "x.tum"
    assert tum.write_tum(path, t, poses) == 3
    t2, p2 = tum.read_tum(path)
    np.testing.assert_allclose(t2, t, atol=1e-9)
    np.testing.assert_allclose(p2, poses, atol=1e-9)
    (tmp_path / "bad.tum").write_text("0 1 2 3\n")
    with pytest.raises(tum.TumError, match="4 columns, expected 8"):
        tum.read_tum(tmp_path / "bad.tum")
    with pytest.raises(tum.TumError, match="finite"):
        tum.format_tum([0.0], [[math.nan, 0.0, 0.0]])
    with pytest.raises(tum.TumError, match="2 poses for 1 stamps"):
        tum.format_tum([0.0], [[0, 0, 0], [0, 0, 0]])


def test_last_pose_per_stamp_keeps_the_correction() -> None:
    t = [1.0, 1.0, 2.0, 3.0, 3.0, 3.0]
    poses = [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0], [4, 0, 0], [5, 0, 0]]
    ts, ps = tum.last_pose_per_stamp(t, poses)
    np.testing.assert_array_equal(ts, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(ps[:, 0], [1, 2, 5])
    with pytest.raises(tum.TumError, match="non-decreasing"):
        tum.last_pose_per_stamp([2.0, 1.0], [[0, 0, 0], [0, 0, 0]])


# --- report.py + evo -----------------------------------------------------------------------
def truth_at(t_s: np.ndarray) -> np.ndarray:
    """A 20 s drive: x = 0.25 t, y = −3 + 0.5 sin(0.3 t), heading along the path."""
    x, y = 0.25 * t_s, -3.0 + 0.5 * np.sin(0.3 * t_s)
    return np.column_stack([x, y, np.arctan2(0.15 * np.cos(0.3 * t_s), 0.25)])


def rigid_error(p: np.ndarray) -> np.ndarray:
    c, s = math.cos(ERR_YAW), math.sin(ERR_YAW)
    xy = p[:, :2] @ np.array([[c, -s], [s, c]]).T + ERR_T
    return np.column_stack([xy, p[:, 2] + ERR_YAW])


def write_run_bag(path: Path, slam_offset_ms: int) -> tuple[np.ndarray, np.ndarray]:
    """/ground_truth at 50 Hz; /slam/odom at 25 Hz, ``slam_offset_ms`` after the truth
    stamps, = the truth moved rigidly (ERR_YAW, ERR_T), a 2 cm worse prediction first at the
    same stamp. Returns the SLAM correction stamps [s] and poses."""
    from agv_msgs_py.conversions import make_odometry
    from agv_msgs_py.mcap_io import McapWriter

    t_gt = np.arange(0, 1001) * 0.02
    t_slam = np.arange(5, 496) * 0.04 + slam_offset_ms * 1e-3
    est = rigid_error(truth_at(t_slam))
    with McapWriter(path) as w:
        for ts, p in zip(t_gt, truth_at(t_gt), strict=True):
            ns = round(ts * 1e9)
            w.write_message("/ground_truth", make_odometry(ns, "map", "base_link", p), ns + MS)
        for ts, p in zip(t_slam, est, strict=True):
            ns = round(ts * 1e9)
            pred = p + np.array([PREDICTION_EXTRA_M, 0.0, 0.0])
            w.write_message("/slam/odom", make_odometry(ns, "map", "base_link", pred), ns + MS)
            w.write_message("/slam/odom", make_odometry(ns, "map", "base_link", p), ns + 2 * MS)
    return t_slam, est


def evo_ape(ref: Path, est: Path, tmp_path: Path, *extra: str) -> dict[str, float]:
    """``evo_ape tum ref est [extra]`` as a process; its stats.json (full precision)."""
    assert EVO_APE.exists(), f"{EVO_APE}: evo is pinned in requirements.txt (make venv)"
    out = tmp_path / f"ape_{len(list(tmp_path.glob('ape_*.zip')))}.zip"
    env = {**os.environ, "HOME": str(tmp_path), "MPLBACKEND": "Agg"}  # evo's settings dir
    res = subprocess.run([str(EVO_APE), "tum", str(ref), str(est), *extra, "--save_results",
                          str(out), "--no_warnings"], capture_output=True, text=True,
                         timeout=120, env=env)
    assert res.returncode == 0, res.stdout + res.stderr
    with zipfile.ZipFile(out) as z:
        return json.loads(z.read("stats.json"))


def run_report(tmp_path: Path, slam_offset_ms: int) -> tuple[dict, Path, np.ndarray, np.ndarray]:
    from bringup import report

    bag = tmp_path / "run.mcap"
    t_slam, est = write_run_bag(bag, slam_offset_ms)
    assert report.main([str(bag), "--out", str(tmp_path / "rep"),
                        "--tum", str(tmp_path / "tum")]) in (0, 3)
    m = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    return m, tmp_path / "tum", t_slam, est


def test_evo_ape_equals_metrics_ate_on_the_export(tmp_path: Path) -> None:
    """SLAM stamps on the truth's stamps (as in the live stack): evo's nearest-time
    association pairs them exactly; its APE RMSE is metrics' SLAM pose RMSE of the export."""
    m, d, t_slam, est = run_report(tmp_path, slam_offset_ms=0)
    gt_file, slam_file = d / "ground_truth.tum", d / "slam.tum"
    t_gt, gt = tum.read_tum(gt_file)
    t_s, slam = tum.read_tum(slam_file)
    assert len(t_gt) == m["tum"]["ground_truth_poses"] == 1001
    assert len(t_s) == m["tum"]["slam_poses"] == len(t_slam)  # one pose per stamp
    np.testing.assert_allclose(slam, est, atol=1e-8)  # the corrections, not the predictions
    # Hand-derived: the rigid error moves each point p by (R − I) p + t.
    moved = rigid_error(truth_at(t_slam))[:, :2] - truth_at(t_slam)[:, :2]
    expected = math.sqrt(float(np.mean(np.sum(moved**2, axis=1))))
    assert m["tum"]["slam_ape_rmse_m"] == pytest.approx(expected, abs=1e-9)
    # metrics.json's slam_pose RMSE is over every /slam/odom message (predictions too).
    with_pred = moved + np.array([PREDICTION_EXTRA_M, 0.0])
    both = math.sqrt((float(np.sum(moved**2)) + float(np.sum(with_pred**2))) / (2 * len(moved)))
    assert m["slam_pose"]["rmse_m"] == pytest.approx(both, abs=1e-9)
    assert m["slam_pose"]["samples"] == 2 * len(t_slam)

    stats = evo_ape(gt_file, slam_file, tmp_path)
    assert abs(stats["rmse"] - m["tum"]["slam_ape_rmse_m"]) < 1e-6
    # Aligned (Umeyama, no scale): the error is rigid, so alignment removes it.
    aligned = evo_ape(gt_file, slam_file, tmp_path, "--align")
    assert aligned["rmse"] < 1e-6 < stats["rmse"]


def test_evo_interpolation_matches_metrics_between_truth_stamps(tmp_path: Path) -> None:
    """SLAM stamps 10 ms after the truth's: metrics interpolates the truth linearly, and so
    does ``evo_ape --sync_method interpolation`` (positions linear, yaw by slerp)."""
    m, d, _t_slam, _est = run_report(tmp_path, slam_offset_ms=10)
    stats = evo_ape(d / "ground_truth.tum", d / "slam.tum", tmp_path,
                    "--sync_method", "interpolation", "--t_max_diff", "0.05")
    assert abs(stats["rmse"] - m["tum"]["slam_ape_rmse_m"]) < 1e-6
    t_gt, gt = tum.read_tum(d / "ground_truth.tum")
    t_s, slam = tum.read_tum(d / "slam.tum")
    direct = mt.pose_errors_vs_truth(t_s, slam, t_gt, gt).summary()["rmse_m"]
    assert direct == pytest.approx(m["tum"]["slam_ape_rmse_m"], abs=1e-8)


def test_evo_aligned_ape_equals_metrics_aligned_ate(tmp_path: Path) -> None:
    m, d, _t, _e = run_report(tmp_path, slam_offset_ms=0)
    t_gt, gt = tum.read_tum(d / "ground_truth.tum")
    t_s, slam = tum.read_tum(d / "slam.tum")
    # Make the error non-rigid so the aligned ATE is not zero: a 1 cm lateral zig-zag.
    slam[:, 1] += np.where(np.arange(len(t_s)) % 2 == 0, 0.01, -0.01)
    zig = tmp_path / "zigzag.tum"
    tum.write_tum(zig, t_s, slam)
    ours = mt.aligned_trajectory_error(t_s, slam, t_gt, gt).ate_m
    theirs = evo_ape(d / "ground_truth.tum", zig, tmp_path, "--align")["rmse"]
    assert ours > 1e-3
    assert abs(theirs - ours) < 1e-6
