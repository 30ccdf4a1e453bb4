"""The algorithm cores import no rclpy and no message package (pure core, thin node)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
CORES = [
    "agv_msgs_py.geometry", "agv_msgs_py.diff_drive", "agv_msgs_py.config", "agv_msgs_py.robot", "agv_msgs_py.conventions",
    "agv_hw_sim.kinematics", "agv_hw_sim.world", "agv_hw_sim.lidar", "agv_hw_sim.encoders",
    "agv_hw_sim.drive", "agv_hw_sim.sim_core", "agv_hw_sim.play_core", "agv_hw_sim.record_core",
    "agv_slam.detector", "agv_slam.ekf", "agv_slam.association", "agv_slam.slam_config",
    "agv_slam.slam_pipeline",
    "agv_control.trajectories", "agv_control.waypoints", "agv_control.backstepping",
    "agv_control.limits", "agv_control.trigger", "agv_control.tracker_core",
]


def test_cores_do_not_import_rclpy_or_messages() -> None:
    code = (
        "import sys\n"
        f"sys.path[:0] = {[str(REPO / p) for p in ('agv_msgs_py', 'agv_hw_sim', 'agv_slam', 'agv_control')]!r}\n"
        f"for m in {CORES!r}: __import__(m)\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
        "('rclpy', 'sensor_msgs', 'geometry_msgs', 'nav_msgs', 'std_msgs', 'rosgraph_msgs'))\n"
        "print(','.join(bad))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "", f"cores pulled in: {res.stdout.strip()}"


def test_conventions_still_exports_qos_lazily() -> None:
    from agv_msgs_py import conventions

    assert conventions.qos_for_topic(conventions.TOPIC_SCAN) is conventions.SENSOR_QOS
    assert conventions.LATCHED_QOS.depth == 1
