"""The benchmark scripts import, and what they compare is the same computation (not timed).

* The dense EKF-SLAM baseline (tests/support/dense_ekf.py) and the core (agv_slam.ekf) give the
  same estimate on identical inputs — a timing comparison of two different
  computations would be meaningless.
* The live-latency analysis links scan → landmarks → map update → /cmd_vel as
  documented, on hand-made receive times.
"""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench import bench_common, bench_ekf, bench_live
from tests.support.dense_ekf import DenseEkfSlam

BENCH = Path(__file__).resolve().parents[1] / "bench"


def test_bench_modules_import() -> None:
    from bench import bench_detector, bench_offline, bench_rclpy

    for mod in (bench_detector, bench_ekf, bench_rclpy, bench_offline, bench_live):
        assert callable(mod.run)
    assert bench_offline.synthetic_bag_path(600.0, 0).name.startswith("synthetic_600s_seed0")


def test_run_all_help() -> None:
    out = subprocess.run([sys.executable, str(BENCH / "run_all.py"), "--help"],
                         check=False, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "--quick" in out.stdout and "--only" in out.stdout


@pytest.mark.parametrize("n", [1, 4])
def test_dense_baseline_matches_core(n: int) -> None:
    ekf0, scans = bench_ekf.build_scenario(n, n_scans=4, n_obs=min(n, 3))
    assert ekf0.n_landmarks == n
    core = copy.deepcopy(ekf0)
    dense = DenseEkfSlam(ekf0.x, ekf0.P, ekf0.config)
    for sc in scans:
        bench_ekf.apply_core(core, sc)
        bench_ekf.apply_dense(dense, sc)
    check = bench_ekf.compare(core, dense)
    assert check["allclose"], check
    # the scans did something: the estimate moved and P changed
    assert np.linalg.norm(core.x[:2] - ekf0.x[:2]) > 0.05
    assert not np.allclose(core.P, ekf0.P)


def test_dense_prediction_hand_values() -> None:
    from agv_slam.slam_config import SlamConfig

    cfg = SlamConfig()
    x = np.array([1.0, 2.0, 0.0, 5.0, 6.0])
    dense = DenseEkfSlam(x, np.zeros((5, 5)), cfg)
    d_phi = 0.3  # both wheels: straight ahead by r·Δφ
    dense.predict(d_phi, d_phi)
    assert dense.x == pytest.approx([1.0 + cfg.robot.wheel_radius_m * d_phi, 2.0, 0.0, 5.0, 6.0])
    var = cfg.noise.wheel_var_per_rad * d_phi + cfg.noise.wheel_floor_rad ** 2
    # straight motion: Var(x) = (r/2)²·2·var; the landmark block stays zero
    assert dense.P[0, 0] == pytest.approx(0.5 * cfg.robot.wheel_radius_m ** 2 * var)
    assert np.all(dense.P[3:, :] == 0.0)


def test_live_analysis_links_the_chain() -> None:
    rec = bench_live.Recorder()
    for topic in ("/scan", "/landmarks", "/slam/landmarks", "/joint_states", "/slam/odom",
                  "/cmd_vel"):
        rec.t[topic], rec.stamp[topic], rec.count[topic] = [], [], []
    period, js_period = 40_000_000, 20_000_000
    for k in range(10):
        t = 10.0 + 0.04 * k
        rec.t["/scan"].append(t)
        rec.stamp["/scan"].append(k * period)
        if k not in (3, 9):  # scan 3 lost; scan 9 still in flight at the window's end
            rec.t["/landmarks"].append(t + 0.002)
            rec.stamp["/landmarks"].append(k * period)
            rec.count["/landmarks"].append(2 if k == 0 else 0)  # only scan 0 saw rods
    # joint states every 20 ms, their /slam/odom 1 ms later — but the one at 0 ms: scan 0
    # (stamp 0, detections at 10.002) was expected, so the ekf held that /slam/odom and
    # publishes it corrected at 10.0025, its /slam/landmarks right after; the tracker
    # answers at 10.003
    for i in range(20):
        rec.t["/joint_states"].append(10.0 + 0.02 * i)
        rec.stamp["/joint_states"].append(i * js_period)
        rec.t["/slam/odom"].append(10.0025 if i == 0 else 10.001 + 0.02 * i)
        rec.stamp["/slam/odom"].append(i * js_period)
    rec.t["/slam/landmarks"], rec.stamp["/slam/landmarks"] = [10.0026], [0]
    rec.t["/cmd_vel"] = [10.0, 10.003, 10.025]
    res = bench_live.analyse(rec, period)
    assert res["end_to_end"]["n"] == 1
    assert res["end_to_end"]["median_ms"] == pytest.approx(3.0)
    assert res["detector_hop"]["median_ms"] == pytest.approx(2.0)
    assert res["ekf_hop_incl_policy_wait"]["median_ms"] == pytest.approx(0.5)
    assert res["tracker_hop"]["median_ms"] == pytest.approx(0.5)
    assert res["end_to_end_exact_link"]["median_ms"] == pytest.approx(3.0)
    assert res["joint_states_to_odom"]["median_ms"] == pytest.approx(1.0)
    assert res["odom_stamps_repeated"] == 0 and res["odom_received"] == 20
    assert res["scans_without_landmarks"] == 1  # scan 3; scan 9 is inside the last 0.2 s
    assert res["scan_stamp_gaps"] == 0


def test_table_and_percentiles() -> None:
    rows = [bench_common.Row("ekf", "n=100", "0.5 ms", "<= 1 ms", True),
            bench_common.Row("live", "cpu", "60%", "<= 50%", False, "note")]
    table = bench_common.format_table(rows)
    assert "PASS" in table and "MISS" in table and table.count("\n") == 3
    assert bench_common.percentile_us([1000, 2000, 3000], 50) == pytest.approx(2.0)
    assert "cores" in bench_common.machine_line(bench_common.machine_info())
