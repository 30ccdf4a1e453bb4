"""The soak in CI form: the whole stack over capacity (15x) stays on its path or stops.

At a rate the machine keeps up with (1x), the whole stack's lap, its targets and its warnings
are tests/test_stack_closed_loop.py; the latency drift over minutes is ``make soak``
(docs/results/soak.md).

Design notes: ``docs/design.md`` (tests/test_soak_short.py).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[1]
#: Sim seconds per wall second beyond what the stack sustains on a 2-core machine: at 5x
#: (no recorder) it took 64 % of a core (agv_sim 20, ekf_slam 22, backstepping_tracker 10,
#: landmark_detector 8, robot_state 6; this test's log, after the compiled detector and EKF
#: kernels and the raw CDR I/O) and kept up; 15x asks for about two cores for the stack alone.
OVER_CAPACITY_RATE = 15


def run_soak(tmp_path: Path, ros_domain: int, *args: str, window_s: float = 20.0) -> dict:
    out = tmp_path / "soak"
    cmd = [sys.executable, str(REPO / "bench" / "soak.py"), "--out", str(out),
           "--domain-id", str(ros_domain), "--window", f"{window_s:g}", *args]
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300,
                          check=False)
    print(proc.stdout[-3000:])
    report = json.loads((out / "report.json").read_text())
    assert proc.returncode == 0, (proc.stdout[-2000:], proc.stderr[-2000:])
    return report


def test_over_capacity_the_agv_stays_on_its_path_or_stops(tmp_path: Path, ros_domain: int
                                                          ) -> None:
    report = run_soak(tmp_path, ros_domain, "--duration", "20", "--rate", str(OVER_CAPACITY_RATE),
                      "--expect", "safe", "--no-record", window_s=10.0)
    s = report["summary"]
    assert s["true_error_moving_max_m"] <= 0.3
    assert report["worst_map"]["duplicates"] == 0 and report["worst_map"]["spurious"] == 0
    assert s["overload_reported"]
    tracker_statuses = report["statuses"]["/tracker/status"]
    assert any("overload" in k or "stale" in k or "hold" in k for k in tracker_statuses)
    assert not report.get("died")
